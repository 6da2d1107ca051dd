"""The simulated participant's signal model: the EEG of a person doing motor imagery.

:class:`SimulatedParticipant` (numpy/scipy only, no LSL) generates the two headsets' sample
rows in the Unicorn stream layout (:mod:`drivers.eeg.unicorn`) and is told what the participant
is doing with :meth:`~SimulatedParticipant.set_class` / :meth:`~SimulatedParticipant.note_rest`.
:class:`SimSettings` says who the participant is and what the hardware does. The LSL side is
:mod:`drivers.eeg.simulator.publisher`, the ``mi-teleop sim-eeg`` command
:mod:`drivers.eeg.simulator.cli`.

Physiology and signal model
---------------------------
All amplitudes are in uV at the electrode, against the headset's (mastoid) reference.

Geometry
    Approximate 10-05 positions (cm, MNE's standard_1005 head) of the 16 electrodes. Each
    simulated day re-mounts the headsets: every electrode moves by ~0.4 cm (day-seeded).

Background
    24 independent pink (1/f power) noise sources, one under each electrode plus eight
    elsewhere on the scalp (Fz, Pz, F3, F4, T7, T8, O1, O2), mixed into the electrodes by a
    volume-conduction matrix ``exp(-distance / 3 cm)`` (rows normalised), so neighbouring
    electrodes are correlated. ``SimSettings.background_uv`` (7.5 uV) is the rms per channel
    above 1.64 Hz; with the rhythms below a channel has ~8-11 uV rms after the paper's
    1.64 Hz high-pass and stays within +-50 uV over 2 s windows unless the participant blinks.

Posterior alpha
    Three band-limited (+-1.2 Hz) sources at the individual alpha frequency (9.5-10.5 Hz,
    seed-dependent) under P3, P4 and POz (Gaussian spread, sigma 3.5 cm), 3.5-5.5 uV rms,
    waxing and waning through a slow (< 0.4 Hz) log-normal envelope. Day-dependent amplitude
    (x0.75-1.3) and peak (+-0.25 Hz).

Sensorimotor rhythms
    Three motor sources: left-hemisphere hand area under C3, right-hemisphere hand area
    under C4, and the feet area under Cz. Each carries a mu rhythm (individual peak
    10.5-11.5 Hz, +-1.2 Hz, 4-5.5 uV rms) and a beta rhythm (individual peak 19-24 Hz,
    +-2.5 Hz, 1.5-2.5 uV rms) and spreads with a Gaussian of sigma ~3 cm: the C3 source
    reaches C5, C1, FC3 and CP3 (at roughly 0.3-0.7 of its amplitude, depending on the day's
    placement), the C4 source C2, C6, FC4 and CP4, the feet source C1 and C2.

Motor imagery (event-related desynchronisation)
    ``R`` (right hand) attenuates the LEFT hand source (C3 side), ``L`` the right one (C4
    side), ``K`` (kicking, feet) the feet source (Cz); ``N`` (no movement) and ``None``
    (no cue) attenuate nothing. The ERD starts ``erd_onset_s`` (0.6 s) after the cue and
    ramps linearly to full depth over ``erd_ramp_s`` (0.5 s); it releases the same way after
    the cue changes. The amplitude of mu and beta of the attenuated source is multiplied by
    ``1 - depth * skill_effective`` with ``depth = erd_depth`` (0.6) times a day-dependent
    factor (0.85-1.15, per source). With ``skill = 0`` the gain is exactly 1 for every class,
    so the EEG carries no class information at all (it is bit-identical whatever the cue).
    No post-imagery beta rebound is modelled.

Fatigue
    ``skill_effective = skill * retention``. While any cue (N included) is shown the
    retention decays so that ``fatigue_per_run`` of it is lost per 126 s (one run) of
    continuous cueing; while no cue is shown (after ``cue/end`` or a ``rest`` marker) it
    recovers towards 1 with the time constant ``fatigue_recovery_s`` (60 s). The retention is
    updated every 0.2 s.

Day-to-day change
    ``day`` seeds electrode positions, source positions and spreads, ERD depth, alpha
    amplitude and peak, DC offsets, line-noise phases and all noise: day 1 differs from day 0
    while the same ``seed`` and ``day`` give identical output. The individual frequencies and
    amplitudes belong to the participant (``seed`` only).

Artefacts and hardware
    Blinks: Poisson (``blink_rate_per_min``), monophasic (fast rise, slower fall) 200-400 ms,
    100-200 uV on AF3/AF4, falling off with the cube of the distance from the eyes (FC3/FC4
    ~14 %, C3/C4 ~7 %, P3/P4 ~4 %, +-10 % per channel and day). Line noise at ``line_freq`` (``line_noise_uv`` rms,
    nearly common-mode). DC offsets 5-40 mV (either sign) per channel plus a random-walk drift
    (~3 uV after 1 s). The EEG is quantised to the Unicorn's 24-bit step (0.089 uV).
    ``bad_electrode`` makes one channel ``"noisy"`` (~150 uV rms broadband plus ~60 uV rms at
    the line frequency), ``"flat"`` (DC offset and 0.1 uV of noise only) or ``"line"``
    (normal EEG plus ~80 uV rms line noise and its 2nd harmonic). Accelerometer ~(0, 1, 0) g,
    gyroscope ~0 deg/s, both with tiny noise; battery falls from 100 % over ~6 h; counter =
    sample index + 1 per headset (it also counts dropped samples); validation indicator 1.
    Bluetooth dropouts: Poisson bursts of 5-60 missing samples per headset
    (``dropout_rate_per_min``); the rows are still generated, ``delivered`` marks them False.

Streaming and determinism
    Every random stream has its own generator and every filter carries its state, so any split
    of :meth:`SimulatedParticipant.generate` calls gives exactly the same samples as one call,
    and the same settings give the same output. Internally samples are synthesised in blocks
    of 50 (0.2 s) ahead of what :meth:`~SimulatedParticipant.generate` has returned; a class
    change that arrives late (for a sample already returned) applies from the next sample
    returned, and its ERD from the requested sample plus the onset delay, which the look-ahead
    never reaches as long as ``erd_onset_s`` >= 0.2 s. Narrow-band rhythms
    are quadrature low-pass noise on a carrier, so one filter call serves many sources. Cost:
    about 0.2 % of a core for two headsets in real time.
"""

from __future__ import annotations

import bisect
import math
import threading
from dataclasses import dataclass

import numpy as np
from scipy import signal as sps

from protocols import markers

from .. import unicorn

__all__ = ["SimSettings", "SimulatedParticipant", "BAD_KINDS"]

FS = unicorn.SFREQ
BAD_KINDS = ("noisy", "flat", "line")
#: samples synthesised at once (0.2 s); the unit of the look-ahead and of the fatigue update
BLOCK = 50
RUN_SECONDS = 126.0
#: Unicorn quantisation step: +-750 mV over 24 bit
ADC_STEP_UV = 2 * unicorn.INPUT_RANGE_UV / 2**24

#: Approximate 10-05 positions in cm (MNE standard_1005 head; x right, y front, z up).
POSITIONS_CM = {
    "C3": (-6.5, -1.2, 6.4),
    "Cz": (0.0, -0.9, 10.0),
    "C4": (6.7, -1.1, 6.4),
    "AF3": (-3.4, 7.7, 2.1),
    "AF4": (3.6, 7.8, 2.2),
    "P3": (-5.3, -7.9, 5.6),
    "P4": (5.6, -7.9, 5.7),
    "POz": (0.0, -10.2, 5.1),
    "C5": (-8.0, -1.4, 2.9),
    "FC3": (-6.0, 2.3, 5.6),
    "CP3": (-6.4, -4.7, 6.6),
    "C1": (-3.6, -1.0, 9.0),
    "C2": (3.8, -1.0, 8.8),
    "FC4": (6.2, 2.4, 5.6),
    "CP4": (6.7, -4.7, 6.6),
    "C6": (8.3, -1.3, 2.9),
    # further background sources
    "Fz": (0.0, 5.9, 6.6),
    "Pz": (0.0, -8.1, 8.3),
    "F3": (-5.0, 5.3, 4.2),
    "F4": (5.2, 5.4, 4.1),
    "T7": (-8.4, -1.6, -0.9),
    "T8": (8.5, -1.5, -0.9),
    "O1": (-2.9, -11.2, 0.9),
    "O2": (3.0, -11.2, 0.9),
}
#: eyes (blink generators), just below Fp1/Fp2
EYES_CM = ((-3.2, 8.5, -3.5), (3.2, 8.5, -3.5))
BACKGROUND_SOURCES = unicorn.CHANNEL_NAMES + ("Fz", "Pz", "F3", "F4", "T7", "T8", "O1", "O2")
ALPHA_SITES = ("P3", "P4", "POz")
#: motor sources, in the order of the classes that desynchronise them (R, L, K)
MOTOR_SITES = ("C3", "C4", "Cz")
MOTOR_NAMES = ("left hand (C3)", "right hand (C4)", "feet (Cz)")
#: class code: 0 = no cue, then the classes; ERD_TARGET[code] = motor source or -1
_CODES = {None: 0, "R": 1, "L": 2, "K": 3, "N": 4}
_CLASS_OF_CODE = {v: k for k, v in _CODES.items()}
_ERD_SOURCE_OF_CODE = np.array([-1, 0, 1, 2, -1])

_PINK_B = np.array([0.049922035, -0.095993537, 0.050612699, -0.004408786])
_PINK_A = np.array([1.0, -2.494956002, 2.017265875, -0.522189400])


@dataclass(frozen=True)
class SimSettings:
    """Who the simulated participant is and what the hardware does (see the module doc)."""

    seed: int = 0
    #: ERD effect size in [0, 1]; 0 = no class information in the EEG at all
    skill: float = 1.0
    #: recording day (0 = first); seeds the day-to-day changes
    day: int = 0
    #: fraction of the skill lost per 126 s of continuous cueing
    fatigue_per_run: float = 0.15
    fatigue_recovery_s: float = 60.0
    #: one of unicorn.CHANNEL_NAMES, or None
    bad_electrode: str | None = None
    bad_kind: str = "noisy"
    #: Bluetooth dropout bursts (5-60 samples) per minute and headset
    dropout_rate_per_min: float = 0.0
    line_freq: float = 50.0
    line_noise_uv: float = 1.5
    blink_rate_per_min: float = 12.0
    #: ERD onset after the cue, then a linear ramp of erd_ramp_s to full depth
    erd_onset_s: float = 0.6
    erd_ramp_s: float = 0.5
    #: amplitude reduction of mu and beta at skill 1 (before the day factor)
    erd_depth: float = 0.6
    #: rms of the pink background per channel above 1.64 Hz
    background_uv: float = 7.5
    serials: tuple[str, str] = unicorn.DEFAULT_SIM_SERIALS

    def __post_init__(self):
        problems = []
        if int(self.seed) != self.seed or self.seed < 0:
            problems.append(f"seed must be a non-negative integer (got {self.seed!r})")
        if int(self.day) != self.day or self.day < 0:
            problems.append(f"day must be a non-negative integer (got {self.day!r})")
        if not 0.0 <= self.skill <= 1.0:
            problems.append(f"skill must lie in [0, 1] (got {self.skill!r})")
        if not 0.0 <= self.fatigue_per_run < 1.0:
            problems.append(f"fatigue_per_run must lie in [0, 1) (got {self.fatigue_per_run!r})")
        if self.fatigue_recovery_s <= 0:
            problems.append("fatigue_recovery_s must be positive")
        if self.bad_electrode is not None and self.bad_electrode not in unicorn.CHANNEL_NAMES:
            problems.append(
                f"bad_electrode {self.bad_electrode!r} is not one of the 16 electrodes "
                f"({', '.join(unicorn.CHANNEL_NAMES)})"
            )
        if self.bad_kind not in BAD_KINDS:
            problems.append(f"bad_kind must be one of {', '.join(BAD_KINDS)} (got {self.bad_kind!r})")
        if self.dropout_rate_per_min < 0 or self.blink_rate_per_min < 0:
            problems.append("dropout and blink rates must not be negative")
        if not 0 < self.line_freq < FS / 2:
            problems.append(f"line_freq must lie in (0, {FS / 2:g}) Hz (got {self.line_freq!r})")
        if self.line_noise_uv < 0 or self.background_uv < 0:
            problems.append("noise amplitudes must not be negative")
        if self.erd_onset_s < 0 or self.erd_ramp_s < 0 or not 0 <= self.erd_depth <= 1:
            problems.append("erd_onset_s and erd_ramp_s must be >= 0, erd_depth in [0, 1]")
        if len(self.serials) != 2 or self.serials[0] == self.serials[1] or not all(self.serials):
            problems.append(f"serials must be two different serials (got {self.serials!r})")
        if problems:
            raise ValueError("invalid simulator settings: " + "; ".join(problems))
        object.__setattr__(self, "serials", tuple(self.serials))


class _Timeline:
    """Piecewise-constant class codes over absolute sample indices."""

    def __init__(self):
        self._samples: list[int] = []
        self._codes: list[int] = []

    def add(self, sample: int, code: int) -> None:
        i = bisect.bisect_right(self._samples, sample)  # a later call wins on the same sample
        self._samples.insert(i, sample)
        self._codes.insert(i, code)

    def code_at(self, sample: int) -> int:
        i = bisect.bisect_right(self._samples, sample) - 1
        return self._codes[i] if i >= 0 else 0

    def fill(self, s0: int, n: int) -> np.ndarray:
        out = np.full(n, self.code_at(s0), dtype=np.int8)
        lo = bisect.bisect_right(self._samples, s0)
        hi = bisect.bisect_left(self._samples, s0 + n)
        for i in range(lo, hi):
            out[self._samples[i] - s0 :] = self._codes[i]
        return out


def _rng(seed: int, *tags: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), *[int(t) for t in tags]])


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)


def _power_above(b, a, f_lo: float = 1.64) -> float:
    """Variance above f_lo of unit white noise filtered by b/a (an ideal high-pass)."""
    w, h = sps.freqz(b, a, worN=16384, fs=FS)
    return float(np.mean(np.abs(h) ** 2 * (w >= f_lo)))


def _line_table(freq: float, amp: np.ndarray, phase: np.ndarray):
    """(period, table) with table[i % period] = amp * sin(2 pi f i / fs + phase), or None."""
    for period in range(1, 2001):
        cycles = freq * period / FS
        if abs(cycles - round(cycles)) < 1e-9:
            i = np.arange(period)[:, None]
            return period, amp[None, :] * np.sin(2 * np.pi * freq * i / FS + phase[None, :])
    return None


def _line(freq: float, amp: np.ndarray, phase: np.ndarray, table, idx: np.ndarray) -> np.ndarray:
    if table is not None:
        period, values = table
        return values[idx % period]
    frac = np.mod(freq * idx.astype(np.float64) / FS, 1.0)
    return amp[None, :] * np.sin(2 * np.pi * frac[:, None] + phase[None, :])


class SimulatedParticipant:
    """Generates the two headsets' Unicorn rows for a participant doing motor imagery.

    Thread-safe: :meth:`set_class`, :meth:`note_rest` and :meth:`generate` may be called from
    different threads.
    """

    def __init__(self, settings: SimSettings | None = None):
        self.settings = s = settings if settings is not None else SimSettings()
        self._lock = threading.RLock()
        # The steps draw from the person's and the day's generators in this order; reordering
        # them would change every simulated participant.
        d_rng = _rng(s.seed, 22, s.day)  # the day
        freq, amp = self._draw_person(_rng(s.seed, 11))
        elec, src_shift, spread = self._draw_day(d_rng, freq, amp)
        self._setup_background(elec)
        self._setup_rhythms(elec, src_shift, spread, freq, amp)
        self._setup_blinks(d_rng)
        line_phase = self._setup_line_and_dc(d_rng)
        self._setup_bad_electrode(line_phase)
        self._setup_hardware(d_rng)
        self._setup_noise_streams()
        self._setup_behaviour()

        self._gen_end = 0  # next sample to synthesise
        self._served = 0  # samples handed out by generate()
        self._buf_rows = np.zeros((0, 2, unicorn.N_STREAM_CHANNELS), np.float32)
        self._buf_deliv = np.zeros((0, 2), bool)

    # ------------------------------------------------------------------ construction
    def _draw_person(self, p_rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The individual frequencies and amplitudes (``seed`` only). Returns the frequency (Hz)
        and rms amplitude (uV) of the 9 rhythm sources: alpha under P3, P4, POz, then mu and
        beta under C3, C4, Cz."""
        self.alpha_peak_hz = float(p_rng.uniform(9.5, 10.5))
        self.mu_peak_hz = float(p_rng.uniform(10.5, 11.5))
        self.beta_peak_hz = float(p_rng.uniform(19.0, 24.0))
        alpha_amp = p_rng.uniform(3.5, 5.5) * p_rng.uniform(0.9, 1.1, 3)
        mu_amp = p_rng.uniform(4.0, 5.5) * p_rng.uniform(0.9, 1.1, 3)
        beta_amp = p_rng.uniform(1.5, 2.5) * p_rng.uniform(0.9, 1.1, 3)
        alpha_f = self.alpha_peak_hz + p_rng.normal(0, 0.2, 3)
        mu_f = self.mu_peak_hz + p_rng.normal(0, 0.15, 3)
        beta_f = self.beta_peak_hz + p_rng.normal(0, 0.7, 3)
        return np.concatenate([alpha_f, mu_f, beta_f]), np.concatenate([alpha_amp, mu_amp, beta_amp])

    def _draw_day(self, d_rng: np.random.Generator, freq: np.ndarray, amp: np.ndarray):
        """The day: headset placement, source changes, ERD depth, alpha (``freq`` and ``amp`` of
        :meth:`_draw_person` change in place). Returns the electrode positions (16, 3) cm, the
        shifts of the 6 source sites (6, 3) cm and their spreads (6,)."""
        pos = np.array([POSITIONS_CM[c] for c in unicorn.CHANNEL_NAMES])
        elec = pos + d_rng.normal(0, 0.4, pos.shape)
        freq[:3] += d_rng.normal(0, 0.25)
        amp[:3] *= d_rng.uniform(0.75, 1.3)
        amp[3:6] *= d_rng.uniform(0.85, 1.15, 3)
        self.erd_depth = np.minimum(0.95, self.settings.erd_depth * d_rng.uniform(0.85, 1.15, 3))
        src_shift = d_rng.normal(0, 0.5, (6, 3))
        spread = d_rng.uniform(0.85, 1.15, 6)
        return elec, src_shift, spread

    def _setup_background(self, elec: np.ndarray) -> None:
        """Background mixing (volume conduction) of the pink sources into the electrodes."""
        bg_pos = np.array([POSITIONS_CM[c] for c in BACKGROUND_SOURCES])
        mix = np.exp(-_distances(elec, bg_pos) / 3.0)
        self._bg_mix = mix / np.linalg.norm(mix, axis=1, keepdims=True)  # (16, n_bg)
        self._bg_scale = self.settings.background_uv / math.sqrt(_power_above(_PINK_B, _PINK_A))
        self._pink_zi = np.zeros((3, len(BACKGROUND_SOURCES)))

    def _setup_rhythms(self, elec, src_shift, spread, freq: np.ndarray, amp: np.ndarray) -> None:
        """Oscillatory sources: 3 alpha, 3 mu, 3 beta (mu/beta share the motor site), their
        spatial patterns, narrow-band filters and slow envelopes."""
        sites = np.array([POSITIONS_CM[c] for c in ALPHA_SITES + MOTOR_SITES]) + src_shift
        sigma = np.concatenate([np.full(3, 3.5), np.full(3, 3.0)]) * spread
        pat = np.exp(-(_distances(elec, sites) ** 2) / (2 * sigma[None, :] ** 2))  # (16, 6)
        self._osc_pattern = np.concatenate([pat, pat[:, 3:]], axis=1)  # (16, 9)
        # narrow-band noise = quadrature low-pass noise on a carrier: a cos(wt) - b sin(wt)
        self._osc_freq = freq
        self._osc_lp = []  # (b, a, columns, zi) per bandwidth group
        for cols, half_bw in ((np.arange(6), 1.2), (np.arange(6, 9), 2.5)):
            b, a = sps.butter(2, half_bw, "lowpass", fs=FS)
            self._osc_lp.append((b, a, cols, np.zeros((2, 2 * len(cols)))))
        lp_power = [_power_above(b, a, 0.0) for b, a, _, _ in self._osc_lp]
        self._osc_scale = amp / np.sqrt(np.repeat(lp_power, [6, 3]))
        # slow log-normal envelopes (waxing and waning)
        self._env_b, self._env_a = sps.butter(2, 0.4, "lowpass", fs=FS)
        self._env_norm = 1.0 / math.sqrt(_power_above(self._env_b, self._env_a, 0.0))
        self._env_sigma = np.array([0.4] * 3 + [0.3] * 6)
        self._env_zi = np.zeros((2, 9))

    def _setup_blinks(self, d_rng: np.random.Generator) -> None:
        """Blinks: cubic fall-off from the eyes, 1 on AF3/AF4 (nominal positions: so close to the
        eyes the cube law would turn 4 mm of placement into 20 %)."""
        pos = np.array([POSITIONS_CM[c] for c in unicorn.CHANNEL_NAMES])
        w = (1.0 / _distances(pos, np.array(EYES_CM)) ** 3).sum(axis=1)
        af = [unicorn.CHANNEL_NAMES.index("AF3"), unicorn.CHANNEL_NAMES.index("AF4")]
        self._blink_pattern = w / w[af].mean() * d_rng.uniform(0.9, 1.1, unicorn.N_CHANNELS)
        self._blink_tail = np.zeros(0)

    def _setup_line_and_dc(self, d_rng: np.random.Generator) -> np.ndarray:
        """Line noise, DC offsets and drift; returns the line phase per channel."""
        s, n_ch = self.settings, unicorn.N_CHANNELS
        line_amp = s.line_noise_uv * math.sqrt(2) * d_rng.uniform(0.6, 1.4, n_ch)
        line_phase = d_rng.uniform(0, 2 * np.pi) + d_rng.normal(0, 0.3, n_ch)
        self._line_args = (s.line_freq, line_amp, line_phase)
        self._line_table = _line_table(*self._line_args)
        self.dc_offset_uv = d_rng.uniform(5000, 40000, n_ch) * d_rng.choice([-1.0, 1.0], n_ch)
        self._drift = np.zeros(n_ch)
        self._drift_step = 3.0 / math.sqrt(FS)
        return line_phase

    def _setup_bad_electrode(self, line_phase: np.ndarray) -> None:
        """The bad electrode's extra noise and line components (``bad_electrode``, ``bad_kind``)."""
        s = self.settings
        self._bad = unicorn.CHANNEL_NAMES.index(s.bad_electrode) if s.bad_electrode else None
        if self._bad is None:
            return
        self._bad_white = 120.0
        self._bad_pink_scale = 90.0 / math.sqrt(_power_above(_PINK_B, _PINK_A))
        self._bad_pink_zi = np.zeros(3)
        one = np.ones(1)
        ph = line_phase[self._bad : self._bad + 1]
        if s.bad_kind == "noisy":
            self._bad_lines = [(s.line_freq, 60.0 * math.sqrt(2) * one, ph)]
        elif s.bad_kind == "line":
            self._bad_lines = [(s.line_freq, 80.0 * math.sqrt(2) * one, ph)]
            if 2 * s.line_freq < FS / 2:
                self._bad_lines.append((2 * s.line_freq, 15.0 * math.sqrt(2) * one, 2 * ph))
        else:
            self._bad_lines = []
        self._bad_tables = [_line_table(*args) for args in self._bad_lines]

    def _setup_hardware(self, d_rng: np.random.Generator) -> None:
        """Hardware extras per headset: accelerometer, gyroscope, battery, dropouts."""
        self._acc_mean = np.array([0.0, 1.0, 0.0]) + d_rng.normal(0, 0.01, (2, 3))
        self._gyro_bias = d_rng.normal(0, 0.2, (2, 3))
        self._battery_rate = 100.0 / (6 * 3600 * FS) * d_rng.uniform(0.9, 1.1, 2)  # % per sample
        self._drop_until = [0, 0]

    def _setup_noise_streams(self) -> None:
        """One generator per noise stream (split invariance)."""
        s = self.settings
        names = ("bg", "osc", "env", "blink", "drift", "imu", "drop", "bad")
        self._noise = {nm: _rng(s.seed, 33, s.day, i) for i, nm in enumerate(names)}

    def _setup_behaviour(self) -> None:
        """What the participant is cued to do, the ERD ramp and fatigue."""
        s = self.settings
        self._classes = _Timeline()  # what the participant is cued to do
        self._erd = _Timeline()  # when the ERD sets in (cue + onset)
        self._onset = int(round(s.erd_onset_s * FS))
        ramp = max(1, int(round(s.erd_ramp_s * FS)))
        self._ramp_b = np.full(ramp, 1.0 / ramp)
        self._ramp_zi = np.zeros((ramp - 1, 3))
        k = -math.log(1.0 - s.fatigue_per_run) / RUN_SECONDS
        self._fatigue_per_sample = math.exp(-k / FS)
        self._recovery_per_sample = math.exp(-1.0 / (s.fatigue_recovery_s * FS))
        self._retention = 1.0
        self.class_changes: list[tuple[int, str | None]] = []
        self.rests: list[int] = []

    # ------------------------------------------------------------------ behaviour
    def set_class(self, cls: str | None, at_sample: int) -> int:
        """From sample ``at_sample`` on, imagine class ``cls`` (R, L, K, N) or rest (None).

        ``at_sample`` may lie in the future, or in the past: samples already returned by
        :meth:`generate` are not changed, the class then applies from the next sample returned.
        The ERD follows from ``at_sample`` + ``erd_onset_s`` (never earlier than the internal
        look-ahead of at most 49 samples). Returns the sample from which the class applies.
        """
        if cls not in _CODES:
            raise ValueError(f"unknown class {cls!r}; use one of {', '.join(markers.CLASSES)} or None")
        code = _CODES[cls]
        at = int(at_sample)
        with self._lock:
            eff = max(at, self._served)
            self._classes.add(eff, code)
            self._erd.add(max(at + self._onset, self._gen_end), code)
            self.class_changes.append((eff, cls))
            return eff

    def note_rest(self, at_sample: int) -> int:
        """A ``rest`` marker: no cue from ``at_sample`` on, fatigue recovers."""
        with self._lock:
            eff = self.set_class(None, at_sample)
            self.rests.append(eff)
            return eff

    def class_at(self, sample: int) -> str | None:
        """The class the participant performs at absolute sample ``sample``."""
        with self._lock:
            return _CLASS_OF_CODE[self._classes.code_at(int(sample))]

    @property
    def current_class(self) -> str | None:
        """The class at the most recent sample returned by :meth:`generate`."""
        with self._lock:
            return _CLASS_OF_CODE[self._classes.code_at(max(self._served - 1, 0))]

    @property
    def n_generated(self) -> int:
        """Samples returned by :meth:`generate` so far (the next one has this index)."""
        return self._served

    @property
    def effective_skill(self) -> float:
        """skill x fatigue retention at the synthesis front."""
        with self._lock:
            return self.settings.skill * self._retention

    # ------------------------------------------------------------------ generation
    def generate(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next ``n`` samples: rows ``(n, 2, 17)`` float32 and delivered ``(n, 2)`` bool."""
        n = int(n)
        if n < 0:
            raise ValueError("n must not be negative")
        with self._lock:
            missing = n - len(self._buf_rows)
            if missing > 0:
                rows, deliv = self._synthesise(-(-missing // BLOCK) * BLOCK)
                self._buf_rows = np.concatenate([self._buf_rows, rows])
                self._buf_deliv = np.concatenate([self._buf_deliv, deliv])
            rows, self._buf_rows = self._buf_rows[:n], self._buf_rows[n:]
            deliv, self._buf_deliv = self._buf_deliv[:n], self._buf_deliv[n:]
            self._served += n
            return rows, deliv

    def _synthesise(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next ``n`` samples (a multiple of :data:`BLOCK`) from the synthesis front."""
        s0 = self._gen_end
        idx = s0 + np.arange(n, dtype=np.int64)
        gain = self._erd_gain(s0, n)
        eeg = self._background(n)
        self._add_rhythms(eeg, idx, gain)
        eeg += self._blinks(n)[:, None] * self._blink_pattern[None, :]
        eeg += _line(*self._line_args, self._line_table, idx)
        if self._bad is not None:
            self._add_bad_electrode(eeg, idx)
        eeg = self._offsets_and_adc(eeg)
        rows = self._unicorn_rows(eeg, idx)
        delivered = self._dropouts(idx)
        self._gen_end = s0 + n
        return rows, delivered

    def _erd_gain(self, s0: int, n: int) -> np.ndarray:
        """Behaviour: fatigue per block, ERD ramps per motor source. Returns the amplitude gain
        of the 3 motor sources' mu and beta, ``(n, 3)``."""
        cue_on = (self._classes.fill(s0, n) != 0).reshape(-1, BLOCK).sum(axis=1)
        retention = np.empty(len(cue_on))
        r = self._retention
        for b, n_cue in enumerate(cue_on.tolist()):
            retention[b] = r
            r = r * self._fatigue_per_sample**n_cue
            r = 1.0 - (1.0 - r) * self._recovery_per_sample ** (BLOCK - n_cue)
        self._retention = r
        skill = self.settings.skill * np.repeat(retention, BLOCK)
        target = (_ERD_SOURCE_OF_CODE[self._erd.fill(s0, n)][:, None] == np.arange(3)[None, :]).astype(float)
        ramp, self._ramp_zi = sps.lfilter(self._ramp_b, [1.0], target, axis=0, zi=self._ramp_zi)
        return 1.0 - self.erd_depth[None, :] * (skill[:, None] * ramp)  # (n, 3)

    def _background(self, n: int) -> np.ndarray:
        """Spatially mixed pink noise, ``(n, 16)`` uV."""
        pink, self._pink_zi = sps.lfilter(
            _PINK_B, _PINK_A, self._noise["bg"].standard_normal((n, len(BACKGROUND_SOURCES))), axis=0, zi=self._pink_zi
        )
        pink *= self._bg_scale
        eeg = np.zeros((n, unicorn.N_CHANNELS))
        for j in range(pink.shape[1]):
            eeg += pink[:, j, None] * self._bg_mix[None, :, j]
        return eeg

    def _add_rhythms(self, eeg: np.ndarray, idx: np.ndarray, gain: np.ndarray) -> None:
        """Alpha, mu and beta with slow envelopes, into ``eeg`` ``(n, 16)`` in place; mu and beta
        carry the ERD ``gain`` of :meth:`_erd_gain`."""
        n = len(idx)
        white = self._noise["osc"].standard_normal((n, 18))  # columns: a of source k at 2k, b at 2k + 1
        quad = np.empty((n, 18))
        for i, (b, a, cols, zi) in enumerate(self._osc_lp):
            c = np.concatenate([2 * cols, 2 * cols + 1])
            quad[:, c], zf = sps.lfilter(b, a, white[:, c], axis=0, zi=zi)
            self._osc_lp[i] = (b, a, cols, zf)
        phase = 2 * np.pi * np.mod(idx[:, None] * (self._osc_freq[None, :] / FS), 1.0)
        osc = quad[:, 0::2] * np.cos(phase) - quad[:, 1::2] * np.sin(phase)
        env_z, self._env_zi = sps.lfilter(
            self._env_b, self._env_a, self._noise["env"].standard_normal((n, 9)), axis=0, zi=self._env_zi
        )
        osc *= self._osc_scale[None, :] * np.exp(
            self._env_sigma[None, :] * (env_z * self._env_norm) - self._env_sigma[None, :] ** 2
        )
        osc[:, 3:6] *= gain
        osc[:, 6:9] *= gain
        for k in range(9):
            eeg += osc[:, k, None] * self._osc_pattern[None, :, k]

    def _add_bad_electrode(self, eeg: np.ndarray, idx: np.ndarray) -> None:
        """The bad electrode's noise, flat line or line noise, into ``eeg`` in place."""
        kind, b = self.settings.bad_kind, self._bad
        noise = self._noise["bad"].standard_normal((len(idx), 2))
        if kind == "noisy":
            pk, self._bad_pink_zi = sps.lfilter(_PINK_B, _PINK_A, noise[:, 1], zi=self._bad_pink_zi)
            eeg[:, b] += self._bad_white * noise[:, 0] + self._bad_pink_scale * pk
        elif kind == "flat":
            eeg[:, b] = 0.1 * noise[:, 0]
        for args, table in zip(self._bad_lines, self._bad_tables):
            eeg[:, b] += _line(*args, table, idx)[:, 0]

    def _offsets_and_adc(self, eeg: np.ndarray) -> np.ndarray:
        """DC offsets with random-walk drift, then the 24-bit quantisation."""
        steps = self._noise["drift"].standard_normal(eeg.shape) * self._drift_step
        drift = np.cumsum(np.concatenate([self._drift[None, :], steps]), axis=0)[1:]
        self._drift = drift[-1]
        if self._bad is not None and self.settings.bad_kind == "flat":
            drift[:, self._bad] = 0.0
        eeg += self.dc_offset_uv[None, :] + drift
        return np.round(eeg / ADC_STEP_UV) * ADC_STEP_UV

    def _unicorn_rows(self, eeg: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """The two headsets' Unicorn rows ``(n, 2, 17)`` float32: EEG, IMU, battery, counter."""
        n = len(idx)
        rows = np.empty((n, 2, unicorn.N_STREAM_CHANNELS), np.float32)
        rows[:, 0, unicorn.EEG_SLICE] = eeg[:, :8]
        rows[:, 1, unicorn.EEG_SLICE] = eeg[:, 8:]
        imu = self._noise["imu"].standard_normal((n, 2, 6))
        rows[:, :, unicorn.ACC_SLICE] = self._acc_mean[None] + 0.002 * imu[:, :, :3]
        rows[:, :, unicorn.GYRO_SLICE] = self._gyro_bias[None] + 0.15 * imu[:, :, 3:]
        rows[:, :, unicorn.BATTERY_INDEX] = np.clip(100.0 - idx[:, None] * self._battery_rate[None, :], 0, 100)
        rows[:, :, unicorn.COUNTER_INDEX] = (idx + 1)[:, None]
        rows[:, :, unicorn.VALIDATION_INDEX] = 1.0
        return rows

    def _blinks(self, n: int) -> np.ndarray:
        u = self._noise["blink"].random((n, 3))
        out = np.zeros(n + int(0.4 * FS) + 1)
        tail = self._blink_tail
        out[: len(tail)] += tail
        p = self.settings.blink_rate_per_min / 60.0 / FS
        for i in np.flatnonzero(u[:, 0] < p):
            amp = 100.0 + 100.0 * u[i, 1]
            length = int(round((0.2 + 0.2 * u[i, 2]) * FS))
            x = np.arange(length) / length
            wave = x**2 * (1 - x) ** 3 / (0.4**2 * 0.6**3)  # peak 1 at 40 % of the blink
            out[i : i + length] += amp * wave
        self._blink_tail = np.trim_zeros(out[n:], "b")
        return out[:n]

    def _dropouts(self, idx: np.ndarray) -> np.ndarray:
        n = len(idx)
        s0 = int(idx[0])
        u = self._noise["drop"].random((n, 2, 2))
        p = self.settings.dropout_rate_per_min / 60.0 / FS
        delivered = np.ones((n, 2), bool)
        for k in range(2):
            until = self._drop_until[k]
            if until > s0:
                delivered[: min(n, until - s0), k] = False
            for i in np.flatnonzero(u[:, k, 0] < p):
                until = max(until, s0 + int(i) + 5 + int(u[i, k, 1] * 56))
                delivered[i : min(n, until - s0), k] = False
            self._drop_until[k] = until
        return delivered
