"""The simulated participant (drivers/eeg/simulator/): what a user of the simulator notices."""

from __future__ import annotations

import time
import uuid

import numpy as np
import pytest
from scipy import signal as sps
from scipy.stats import f_oneway

from drivers.eeg import unicorn
from drivers.eeg.simulator import SimSettings, SimulatedHeadsets, SimulatedParticipant
from drivers.eeg.simulator.cli import add_arguments, build_parser, main, settings_from_args
from protocols import markers

FS = 250
CH = unicorn.CHANNEL_NAMES
CUE = 7 * FS  # the paper's 7 s cue


def ch(name: str) -> int:
    return CH.index(name)


def eeg_of(rows: np.ndarray) -> np.ndarray:
    """(n, 16) float64 EEG in the merged montage order (device 1 then device 2)."""
    return np.concatenate([rows[:, 0, unicorn.EEG_SLICE], rows[:, 1, unicorn.EEG_SLICE]], axis=1).astype(float)


def highpass(x: np.ndarray, cutoff: float = 1.64) -> np.ndarray:
    """The paper's 1.64 Hz high-pass (here causal Butterworth), first second dropped."""
    sos = sps.butter(4 if cutoff > 1 else 2, cutoff, "highpass", fs=FS, output="sos")
    return sps.sosfilt(sos, x - x[0], axis=0)[FS:]


def mu_power(x: np.ndarray) -> np.ndarray:
    """Instantaneous 8-12 Hz power per channel."""
    sos = sps.butter(4, [8, 12], "bandpass", fs=FS, output="sos")
    return sps.sosfiltfilt(sos, x - x.mean(axis=0), axis=0) ** 2


def run_cues(settings: SimSettings, sequence: list[str | None], cue: int = CUE):
    """Cue ``sequence`` back to back; returns (eeg, per-cue onsets)."""
    p = SimulatedParticipant(settings)
    onsets = [i * cue for i in range(len(sequence))]
    for cls, at in zip(sequence, onsets):
        p.set_class(cls, at)
    rows, _ = p.generate(len(sequence) * cue)
    return eeg_of(rows), onsets, p


def paper_sequence(n_per_class: int, seed: int = 5) -> list[str]:
    """N followed by one of R, L, K, as in the paper's runs."""
    seq: list[str] = []
    for cls in np.random.default_rng(seed).permutation(list("RLK") * n_per_class):
        seq += ["N", str(cls)]
    return seq


def trial_mu_power_matrix(eeg, onsets, start_s=1.0, end_s=7.0) -> np.ndarray:
    """(n_cues, 16) mean 8-12 Hz power over [start_s, end_s) after each cue onset."""
    p = mu_power(eeg)
    return np.array([p[o + int(start_s * FS) : o + int(end_s * FS)].mean(axis=0) for o in onsets])


def trial_mu_power(eeg, sequence, onsets, start_s=1.0, end_s=7.0):
    out = trial_mu_power_matrix(eeg, onsets, start_s, end_s)
    return {c: out[[s == c for s in sequence]] for c in "RLKN"}


def class_separation(features: np.ndarray, labels: np.ndarray) -> float:
    """Sum over features of the one-way ANOVA F statistic across the classes."""
    return float(sum(f_oneway(*[features[labels == c, j] for c in "RLKN"]).statistic for j in range(features.shape[1])))


# ------------------------------------------------------------------------- determinism
def busy_settings(**kw) -> SimSettings:
    base = dict(seed=7, dropout_rate_per_min=30.0, blink_rate_per_min=30.0, bad_electrode="FC3", fatigue_per_run=0.3)
    base.update(kw)
    return SimSettings(**base)


def scheduled(settings: SimSettings) -> SimulatedParticipant:
    p = SimulatedParticipant(settings)
    for at, cls in [(0, "N"), (400, "R"), (1111, None), (1500, "K"), (2600, "L")]:
        p.set_class(cls, at)
    p.note_rest(3100)
    return p


def test_same_seed_identical_and_any_chunk_split_gives_the_same_signal():
    total = 4000
    rows_a, deliv_a = scheduled(busy_settings()).generate(total)
    p = scheduled(busy_settings())
    parts, delivs, done = [], [], 0
    for n in [1, 2, 47, 50, 51, 0, 333, 5, 5, 5, 1000, 1]:
        r, d = p.generate(n)
        parts.append(r)
        delivs.append(d)
        done += n
    r, d = p.generate(total - done)
    rows_b, deliv_b = np.concatenate(parts + [r]), np.concatenate(delivs + [d])
    assert rows_a.shape == rows_b.shape == (total, 2, 17)
    assert np.array_equal(rows_a, rows_b)
    assert np.array_equal(deliv_a, deliv_b)
    # a second participant with the same settings is the same person on the same day
    rows_c, deliv_c = scheduled(busy_settings()).generate(total)
    assert np.array_equal(rows_a, rows_c) and np.array_equal(deliv_a, deliv_c)
    assert p.n_generated == total


def test_different_seeds_and_days_differ_but_the_person_stays():
    def eeg(**kw):
        rows, _ = SimulatedParticipant(SimSettings(**kw)).generate(5000)
        return highpass(eeg_of(rows))

    day0 = eeg(seed=1, day=0)
    assert np.array_equal(day0, eeg(seed=1, day=0))
    for other in (eeg(seed=2, day=0), eeg(seed=1, day=1)):
        # not just different: uncorrelated noise
        assert abs(np.corrcoef(day0[:, 0], other[:, 0])[0, 1]) < 0.2
    a = SimulatedParticipant(SimSettings(seed=1, day=0))
    b = SimulatedParticipant(SimSettings(seed=1, day=1))
    c = SimulatedParticipant(SimSettings(seed=2, day=0))
    # a new day re-gels the electrodes and changes the ERD, the person's rhythms stay
    assert not np.allclose(a.dc_offset_uv, b.dc_offset_uv)
    assert not np.allclose(a.erd_depth, b.erd_depth)
    assert (a.mu_peak_hz, a.alpha_peak_hz) == (b.mu_peak_hz, b.alpha_peak_hz)
    assert a.mu_peak_hz != c.mu_peak_hz
    assert 10.5 <= a.mu_peak_hz <= 11.5 and 9.5 <= a.alpha_peak_hz <= 10.5


# ------------------------------------------------------------------------- stream layout
def test_rows_look_like_two_unicorns():
    p = SimulatedParticipant(SimSettings(seed=3))
    rows, delivered = p.generate(10 * FS)
    assert rows.dtype == np.float32 and rows.shape == (10 * FS, 2, unicorn.N_STREAM_CHANNELS)
    assert delivered.dtype == bool and delivered.all()  # no dropouts by default
    for k in range(2):
        acc = rows[:, k, unicorn.ACC_SLICE]
        assert np.allclose(acc.mean(axis=0), [0, 1, 0], atol=0.05) and acc.std(axis=0).max() < 0.01
        assert np.abs(rows[:, k, unicorn.GYRO_SLICE]).max() < 3.0
        battery = rows[:, k, unicorn.BATTERY_INDEX]
        assert 99.0 < battery[-1] < battery[0] <= 100.0 and np.all(np.diff(battery) <= 0)
        assert np.array_equal(rows[:, k, unicorn.COUNTER_INDEX], np.arange(1, 10 * FS + 1))
        assert np.all(rows[:, k, unicorn.VALIDATION_INDEX] == 1.0)
    # device 2 carries the second half of the montage in order: its 3rd channel is CP3
    bad = SimulatedParticipant(SimSettings(seed=3, bad_electrode="CP3")).generate(10 * FS)[0]
    rms = highpass(bad[:, :, unicorn.EEG_SLICE].reshape(len(bad), 16).astype(float)).std(axis=0)
    assert np.argmax(rms) == 8 + 2 and CH[8 + 2] == "CP3"


def test_dropouts_are_bursts_and_the_counter_jumps_over_them():
    p = SimulatedParticipant(SimSettings(seed=4, dropout_rate_per_min=20.0))
    rows, delivered = p.generate(180 * FS)
    assert not np.array_equal(delivered[:, 0], delivered[:, 1])  # each headset drops on its own
    for k in range(2):
        counter = rows[:, k, unicorn.COUNTER_INDEX]
        assert np.array_equal(counter, np.arange(1, len(counter) + 1))  # counts dropped samples too
        edges = np.diff(np.concatenate([[0], (~delivered[:, k]).astype(int), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        lengths = ends - starts
        assert 30 <= len(starts) <= 90  # ~60 bursts in 3 min (a few merge)
        assert lengths.min() >= 5 and np.mean(lengths <= 60) > 0.9  # bursts of 5-60 samples
        inner = (starts > 0) & (ends < len(counter))  # bursts a receiver sees as a jump
        # what a receiver sees: counters of delivered samples jump by burst length + 1
        seen = counter[delivered[:, k]]
        jumps = np.diff(seen)
        assert set(np.unique(jumps)) - {1} and jumps.min() == 1
        assert np.array_equal(np.sort(jumps[jumps > 1] - 1), np.sort(lengths[inner]))


# ------------------------------------------------------------------------- imagery
@pytest.fixture(scope="module")
def skilled():
    """The paper's N/R, N/L, N/K cues for a skilled participant, and the same participant with
    skill 0 (same noise: the ratio of the two isolates the ERD)."""
    seq = paper_sequence(15)
    eeg, onsets, _ = run_cues(SimSettings(seed=3, skill=1.0, fatigue_per_run=0.0), seq)
    unskilled, _, _ = run_cues(SimSettings(seed=3, skill=0.0, fatigue_per_run=0.0), seq)
    return eeg, seq, onsets, unskilled


NEIGHBOURS = {"C3": ("C5", "FC3", "CP3", "C1"), "C4": ("C6", "FC4", "CP4", "C2")}


def test_imagery_desynchronises_the_contralateral_mu_rhythm(skilled):
    eeg, seq, onsets, unskilled = skilled
    pw = trial_mu_power(eeg, seq, onsets, start_s=1.5)
    mean = {c: v.mean(axis=0) for c, v in pw.items()}
    ratio = {c: mean[c] / mean["N"] for c in "RLK"}  # mu power during imagery / no movement
    # right hand -> the left hemisphere (C3) desynchronises, the right one does not
    assert ratio["R"][ch("C3")] < 0.7 and ratio["R"][ch("C4")] > 0.75
    assert ratio["R"][ch("C3")] < 0.75 * ratio["R"][ch("C4")]
    # left hand -> the right hemisphere
    assert ratio["L"][ch("C4")] < 0.7 and ratio["L"][ch("C3")] > 0.75
    assert ratio["L"][ch("C4")] < 0.75 * ratio["L"][ch("C3")]
    # feet -> the vertex, not the hand areas
    assert ratio["K"][ch("Cz")] < 0.7
    assert ratio["K"][ch("C3")] > 0.75 and ratio["K"][ch("C4")] > 0.75

    # the spread: against the same participant without skill (same noise), the ERD of a hand
    # reaches the neighbours of its hand area and nothing on the other hemisphere
    base = trial_mu_power(unskilled, seq, onsets, start_s=1.5)
    erd = {c: pw[c].mean(axis=0) / base[c].mean(axis=0) for c in "RLK"}
    for cls, site, other in (("R", "C3", "C4"), ("L", "C4", "C3")):
        assert erd[cls][ch(site)] < 0.65
        around = [erd[cls][ch(n)] for n in NEIGHBOURS[site]]
        assert max(around) < 0.99 and np.mean(around) < 0.9, (cls, around)
        assert all(erd[cls][ch(n)] > 0.97 for n in (other,) + NEIGHBOURS[other]), (cls, erd[cls])
        assert erd[cls][ch("POz")] > 0.97  # alpha is not involved
    assert erd["K"][ch("Cz")] < 0.65 and (erd["K"][ch("C1")] + erd["K"][ch("C2")]) / 2 < 0.97
    assert erd["K"][ch("C5")] > 0.97 and erd["K"][ch("C6")] > 0.97


def test_erd_sets_in_after_the_onset_delay(skilled):
    eeg, seq, onsets, unskilled = skilled
    r_onsets = [o for o, c in zip(onsets, seq) if c == "R"]
    skilled_c3 = np.mean([mu_power(eeg)[o - FS : o + 3 * FS, ch("C3")] for o in r_onsets], axis=0)
    baseline_c3 = np.mean([mu_power(unskilled)[o - FS : o + 3 * FS, ch("C3")] for o in r_onsets], axis=0)
    # smooth over 0.2 s and find when the ERD is half developed
    kernel = np.ones(FS // 5) / (FS // 5)
    ratio = np.convolve(skilled_c3, kernel, "same") / np.convolve(baseline_c3, kernel, "same")
    t = np.arange(-FS, 3 * FS) / FS
    assert np.all(ratio[(t > -0.8) & (t < 0.3)] > 0.9)  # nothing before the onset delay
    assert np.all(ratio[(t > 1.4) & (t < 2.8)] < 0.75)  # full ERD after onset + ramp
    level = (ratio[(t > -0.8) & (t < 0.3)].mean() + ratio[(t > 1.4) & (t < 2.8)].mean()) / 2
    half = t[np.argmax((t > 0) & (ratio < level))]
    assert 0.6 <= half <= 1.15  # onset 0.6 s + ramp 0.5 s: halfway at ~0.85 s


def decode_accuracy(eeg, seq, onsets) -> float:
    """Mean per-class recall of a nearest-class-mean classifier on log mu power (5-fold CV)."""
    power = mu_power(eeg)
    feats = np.log(np.array([power[o + FS : o + CUE].mean(axis=0) for o in onsets]))
    labels = np.array(seq)
    folds = np.arange(len(seq)) % 5
    correct = {c: [] for c in "RLKN"}
    for f in range(5):
        tr, te = folds != f, folds == f
        mu, sd = feats[tr].mean(axis=0), feats[tr].std(axis=0)
        z = (feats - mu) / sd
        centroids = np.array([z[tr & (labels == c)].mean(axis=0) for c in "RLKN"])
        pred = np.array(list("RLKN"))[np.argmin(((z[te, None, :] - centroids[None]) ** 2).sum(-1), axis=1)]
        for truth, guess in zip(labels[te], pred):
            correct[truth].append(truth == guess)
    return float(np.mean([np.mean(v) for v in correct.values()]))


def test_skill_zero_carries_no_class_information():
    seq = paper_sequence(12)
    eeg0, onsets, _ = run_cues(SimSettings(seed=3, skill=0.0), seq)
    # bit for bit: the EEG does not depend on which class is cued at all
    no_move, _, _ = run_cues(SimSettings(seed=3, skill=0.0), ["N"] * len(seq))
    assert np.array_equal(eeg0, no_move)
    # and statistically: the classes' mu power on C3, C4, Cz differs no more than it does
    # between random relabellings of the same trials (N first, then R, L, K shuffled)
    logp = np.log(trial_mu_power_matrix(eeg0, onsets)[:, [ch("C3"), ch("C4"), ch("Cz")]])
    labels = np.array(seq)
    rng = np.random.default_rng(0)
    cued = labels != "N"
    null = []
    for _ in range(400):
        shuffled = labels.copy()
        shuffled[cued] = rng.permutation(labels[cued])
        null.append(class_separation(logp, shuffled))
    assert class_separation(logp, labels) < np.quantile(null, 0.995)
    eeg1, onsets1, _ = run_cues(SimSettings(seed=3, skill=1.0, fatigue_per_run=0.0), seq)
    logp1 = np.log(trial_mu_power_matrix(eeg1, onsets1)[:, [ch("C3"), ch("C4"), ch("Cz")]])
    assert class_separation(logp1, labels) > 3 * max(null)  # the same statistic sees skill 1
    # a simple decoder is at chance with skill 0 and far above it with skill 1
    assert decode_accuracy(eeg0, seq, onsets) < 0.45
    assert decode_accuracy(eeg1, seq, onsets1) > 0.6


def test_fatigue_weakens_the_erd_and_rest_restores_it():
    def c3_mu_power(fatigue):
        p = SimulatedParticipant(SimSettings(seed=6, skill=1.0, fatigue_per_run=fatigue))
        p.set_class("R", 0)  # two runs (252 s) of continuous right-hand cueing
        p.note_rest(252 * FS)  # then 5 min of rest
        p.set_class("R", 552 * FS)  # then right hand again
        rows, _ = p.generate(600 * FS)
        return mu_power(eeg_of(rows))[:, ch("C3")], p

    power, p = c3_mu_power(0.6)

    def mean(a, b, x=power):
        return x[int(a * FS) : int(b * FS)].mean()

    baseline = mean(460, 550)  # resting mu
    fresh, tired, rested = mean(2, 40) / baseline, mean(212, 250) / baseline, mean(554, 592) / baseline
    assert fresh < 0.7
    assert tired > fresh + 0.1  # a weaker ERD after two runs of cueing
    assert rested < tired - 0.1  # strong again after the rest
    assert p.rests == [252 * FS] and p.effective_skill < 0.8  # tiring again
    # against the same participant without fatigue (same noise): the ERD fades with cueing
    # time and is fully back after the rest
    rested_power, _ = c3_mu_power(0.0)
    weaker = [mean(a, a + 30) / mean(a, a + 30, rested_power) for a in (2, 80, 160, 220)]
    assert weaker[0] < 1.3 and min(weaker[2:]) > weaker[0] + 0.3
    again = mean(554, 584) / mean(554, 584, rested_power)  # the same 30 s after the rest
    assert abs(again - weaker[0]) < 0.1


# ------------------------------------------------------------------------- artefacts
def test_blinks_are_frontal():
    rows, _ = SimulatedParticipant(SimSettings(seed=8, blink_rate_per_min=30)).generate(90 * FS)
    x = highpass(eeg_of(rows), 0.3)  # only the drift removed: the 1.64 Hz filter shrinks blinks
    frontal = x[:, [ch("AF3"), ch("AF4")]].mean(axis=1)
    peaks, _ = sps.find_peaks(frontal, height=70, distance=FS // 2)
    assert 25 <= len(peaks) <= 70  # ~45 blinks in 90 s
    # blink-locked average: 100-200 uV on AF3/AF4, weak at the back of the head
    locked = x[peaks].mean(axis=0)
    assert 80 < locked[ch("AF3")] < 250 and 80 < locked[ch("AF4")] < 250
    assert locked[ch("P3")] < 20 and locked[ch("P4")] < 20 and locked[ch("POz")] < 20
    assert locked[ch("FC3")] < 0.4 * locked[ch("AF3")]
    # a blink lasts 200-400 ms: its half-height width is about 100-200 ms
    widths = sps.peak_widths(frontal, peaks, rel_height=0.5)[0] / FS
    assert 0.07 < np.median(widths) < 0.22


def test_dc_offsets_drift_and_the_50uv_check():
    rows, _ = SimulatedParticipant(SimSettings(seed=9, blink_rate_per_min=0)).generate(120 * FS)
    raw = eeg_of(rows)
    dc = raw.mean(axis=0)
    assert np.all((np.abs(dc) > 4900) & (np.abs(dc) < 40500))  # 5-40 mV
    assert (dc > 0).any() and (dc < 0).any()
    drift = np.abs(raw[-FS:].mean(axis=0) - raw[:FS].mean(axis=0))
    assert drift.max() < 300  # a few uV/s of random walk, not mV
    x = highpass(raw)
    assert np.all((6 < x.std(axis=0)) & (x.std(axis=0) < 12))  # ~8-12 uV rms
    windows = x[: len(x) // 500 * 500].reshape(-1, 500, 16)
    within = (np.abs(windows).max(axis=1) < 50).mean(axis=0)
    # a good electrode passes the +-50 uV check nearly always (strong alpha may burst out)
    assert within.min() >= 0.9 and np.median(within) >= 0.98
    # neighbours correlate (volume conduction), distant electrodes hardly
    c = np.corrcoef(x.T)
    assert c[ch("C3"), ch("C5")] > 0.4 and abs(c[ch("C3"), ch("C4")]) < 0.25


def line_ratio(x: np.ndarray, freq: float) -> np.ndarray:
    f, p = sps.welch(x, fs=FS, nperseg=1000, axis=0)
    at = np.argmin(abs(f - freq))
    near = (abs(f - freq) > 3) & (abs(f - freq) < 8)
    return p[at] / p[near].mean(axis=0)


def line_power(x: np.ndarray, freq: float) -> np.ndarray:
    f, p = sps.welch(x, fs=FS, nperseg=1000, axis=0)
    return p[np.argmin(abs(f - freq))]


def test_line_noise_at_the_mains_frequency():
    for freq in (50.0, 60.0):
        rows, _ = SimulatedParticipant(SimSettings(seed=10, line_freq=freq)).generate(30 * FS)
        x = highpass(eeg_of(rows))
        assert np.all(line_ratio(x, freq) > 5)
        assert np.all(line_ratio(x, 110.0 - freq) < 3)  # nothing at the other mains frequency


@pytest.mark.parametrize("kind", ["noisy", "flat", "line"])
def test_bad_electrode(kind):
    rows, _ = SimulatedParticipant(
        SimSettings(seed=11, bad_electrode="C4", bad_kind=kind, blink_rate_per_min=0)
    ).generate(30 * FS)
    x = highpass(eeg_of(rows))
    bad = ch("C4")
    good = np.delete(np.arange(16), bad)
    rms = x.std(axis=0)
    if kind == "noisy":
        assert 100 < rms[bad] < 250 and rms[bad] > 10 * np.median(rms[good])
        mains = line_power(x, 50.0)
        assert mains[bad] > 100 * np.median(mains[good])  # strong 50 Hz
    elif kind == "flat":
        assert rms[bad] < 0.5 and rms[good].min() > 5
    else:
        mains = line_power(x, 50.0)
        assert mains[bad] > 1000 * np.median(mains[good])
        assert rms[bad] > 5 * np.median(rms[good])
    assert np.all(rms[good] < 15)  # the others stay good


def test_settings_are_validated():
    with pytest.raises(ValueError, match="not one of the 16 electrodes"):
        SimSettings(bad_electrode="Fp1")
    with pytest.raises(ValueError, match="skill"):
        SimSettings(skill=1.5)
    with pytest.raises(ValueError, match="bad_kind"):
        SimSettings(bad_kind="loose")
    with pytest.raises(ValueError):
        SimulatedParticipant().set_class("X", 0)


def test_class_changes_in_the_past_apply_from_the_next_sample():
    p = SimulatedParticipant(SimSettings(seed=12))
    p.set_class("L", 100)
    p.generate(500)
    assert p.class_at(99) is None and p.class_at(100) == "L" and p.current_class == "L"
    applied = p.set_class("R", 10)  # a late marker: the samples handed out stay as they were
    assert applied == 500 and p.class_at(499) == "L" and p.class_at(500) == "R"
    p.generate(1)
    assert p.current_class == "R"
    assert p.set_class("K", 10_000) == 10_000 and p.class_at(9_999) == "R"


def test_realtime_generation_is_cheap():
    p = SimulatedParticipant(SimSettings(seed=13, dropout_rate_per_min=5, bad_electrode="Cz"))
    p.generate(5)
    start = time.thread_time()
    for _ in range(60 * FS // 5):  # 60 s of two headsets in the pusher's 20 ms steps
        p.generate(5)
    cpu = time.thread_time() - start
    # a simulated participant must leave the machine to the app: well under a core's 5 % (about
    # 0.6 % on a quiet machine, 1.1 % beside a busy loop; the exact cost is a benchmark's)
    assert cpu < 0.05 * 60, f"{cpu / 60:.2%} of a core"


# ------------------------------------------------------------------------- command line
def test_cli_rejects_an_unknown_electrode(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--bad-electrode", "Fp1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Fp1" in err and "C3" in err and "POz" in err
    with pytest.raises(SystemExit) as exc:
        main(["--headsets", "only-one"])
    assert exc.value.code == 2


def test_cli_options_reach_the_settings_and_work_as_a_subparser():
    import argparse

    top = argparse.ArgumentParser(prog="mi-teleop")
    add_arguments(top.add_subparsers(dest="cmd").add_parser("sim-eeg"))
    args = top.parse_args(
        [
            "sim-eeg",
            "--headsets",
            "A1,A2",
            "--seed",
            "4",
            "--skill",
            "0.3",
            "--day",
            "2",
            "--fatigue",
            "0.2",
            "--bad-electrode",
            "cp3",
            "--bad-kind",
            "flat",
            "--dropouts",
            "2",
            "--line-freq",
            "60",
        ]
    )
    s = settings_from_args(args)
    assert (s.serials, s.seed, s.skill, s.day, s.fatigue_per_run) == (("A1", "A2"), 4, 0.3, 2, 0.2)
    assert (s.bad_electrode, s.bad_kind, s.dropout_rate_per_min, s.line_freq) == ("CP3", "flat", 2.0, 60.0)
    assert settings_from_args(build_parser().parse_args([])) == SimSettings()


# ------------------------------------------------------------------------- LSL
import pylsl  # noqa: E402  (a hard dependency: never skipped)


def resolve(prop: str, value: str, timeout: float = 5.0):
    found = pylsl.resolve_byprop(prop, value, minimum=1, timeout=timeout)
    assert found, f"no LSL stream with {prop} {value!r}"
    return found[0]


def wait_for(predicate, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_lsl_streams_and_marker_following(serials):  # serials: unique per test (conftest)
    marker_id = "markers-" + uuid.uuid4().hex
    info = pylsl.StreamInfo(markers.MARKER_STREAM_NAME, markers.MARKER_STREAM_TYPE, 1, 0, pylsl.cf_string, marker_id)
    outlet = pylsl.StreamOutlet(info)
    with SimulatedHeadsets(SimSettings(serials=serials, seed=14), marker_source_id=marker_id) as sim:
        infos = [resolve("source_id", s) for s in serials]
        for i in infos:
            assert (i.type(), i.channel_count(), i.nominal_srate()) == ("Data", 17, 250.0)
            unicorn.check_unicorn_stream(
                unicorn.StreamDescription(i.name(), i.type(), i.channel_count(), i.nominal_srate(), i.source_id())
            )
        inlet = pylsl.StreamInlet(infos[0], processing_flags=pylsl.proc_clocksync)
        inlet.open_stream(timeout=5)
        data, stamps = [], []
        end = time.monotonic() + 3
        while len(data) < 100 and time.monotonic() < end:
            chunk, ts = inlet.pull_chunk(timeout=0.2)
            data += chunk
            stamps += ts
        data = np.array(data)
        assert len(data) >= 100
        counter = data[:, unicorn.COUNTER_INDEX]
        assert np.all(np.diff(counter) == 1)
        assert np.all(np.abs(data[:, :8]).mean(axis=0) > 4000)  # tens of mV of DC offset
        # each sample's timestamp is t0 + (counter - 1) / 250: what the marker mapping relies on
        assert np.allclose(np.array(stamps), sim.pusher.t0 + (counter - 1) / FS, atol=0.005)

        assert sim.marker_connected.wait(10), "the simulator did not find the marker stream"
        assert sim.participant.current_class is None
        pushed_at = pylsl.local_clock()
        outlet.push_sample(["cue/R"], pushed_at)
        assert wait_for(lambda: sim.participant.current_class == "R", 5)
        ((marker, ts, at),) = sim.markers_received
        assert marker == "cue/R" and abs(ts - pushed_at) < 0.005
        assert abs(at - (pushed_at - sim.pusher.t0) * FS) <= 2
        outlet.push_sample(["run/start"])  # not a cue: ignored
        outlet.push_sample([markers.CUE_END])
        assert wait_for(lambda: sim.participant.current_class is None, 5)
        outlet.push_sample([markers.cue_marker("K")])
        assert wait_for(lambda: sim.participant.current_class == "K", 5)
        outlet.push_sample([markers.REST])
        assert wait_for(lambda: sim.participant.rests and sim.participant.current_class is None, 5)
        assert [m for m, _, _ in sim.markers_received] == ["cue/R", "cue/end", "cue/K", "rest"]
    del outlet
    assert not pylsl.resolve_byprop("source_id", serials[0], minimum=1, timeout=0.5)


def test_cli_publishes_for_its_duration(capsys, serials):
    start = time.monotonic()
    assert main(["--headsets", ",".join(serials), "--duration", "1.0", "--seed", "3"]) == 0
    assert 0.9 < time.monotonic() - start < 10
    out = capsys.readouterr().out
    assert serials[0] in out and serials[1] in out and "C3 Cz C4" in out
