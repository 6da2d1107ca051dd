"""The two-headset merge on the 250 Hz grid (pure logic; LSL round trips are in test_acquisition)."""

import numpy as np
import pytest

from drivers.eeg import unicorn
from drivers.eeg.merge import PairAligner

FS = unicorn.SFREQ


def stream(device, n, counter0=1, t0=100.0, rate=FS, skip=()):
    """Unicorn rows whose EEG value encodes (device, counter, channel) so the merge can be checked."""
    counters = np.arange(counter0, counter0 + n)
    keep = ~np.isin(counters, list(skip))
    rows = np.zeros((n, 17), np.float32)
    rows[:, :8] = (device + 1) * 1000 + (counters[:, None] % 997) + np.arange(8)[None, :] / 10
    rows[:, 7] = counters  # the last EEG channel carries the counter itself (exact in float32)
    rows[:, unicorn.BATTERY_INDEX] = 90
    rows[:, unicorn.COUNTER_INDEX] = counters
    rows[:, unicorn.VALIDATION_INDEX] = 1
    ts = t0 + (counters - counter0) / rate
    return rows[keep], ts[keep]


def feed(aligner, streams, chunk=5):
    """Deliver chunks of both devices in timestamp order, as they would arrive; collect output."""
    chunks = []
    for d, (rows, ts) in enumerate(streams):
        for a in range(0, len(rows), chunk):
            chunks.append((ts[min(a + chunk, len(rows)) - 1], d, a, rows[a : a + chunk], ts[a : a + chunk]))
    chunks.sort(key=lambda c: (c[0], c[1], c[2]))
    blocks = []
    for _, d, _, rows, ts in chunks:
        aligner.push(d, rows, ts)
        b = aligner.pop()
        if b is not None:
            blocks.append(b)
    b = aligner.flush()
    if b is not None:
        blocks.append(b)
    eeg = np.concatenate([b.eeg for b in blocks])
    gaps = [g for b in blocks for g in b.gaps]
    starts = [b.start for b in blocks]
    assert starts == sorted(starts)
    return eeg, gaps


def test_channel_order_and_values_survive_the_merge():
    al = PairAligner()
    eeg, gaps = feed(al, [stream(0, 500), stream(1, 500)])
    assert eeg.shape == (500, 16)
    assert not gaps
    counters = np.arange(1, 501)
    # merged channel j < 8 is device 1's EEG j, channel 8 + j is device 2's EEG j
    np.testing.assert_array_equal(eeg[:, 3], (1000 + counters % 997 + 0.3).astype(np.float32))
    np.testing.assert_array_equal(eeg[:, 8 + 5], (2000 + counters % 997 + 0.5).astype(np.float32))
    assert unicorn.CHANNEL_NAMES[3] == "AF3" and unicorn.CHANNEL_NAMES[13] == "FC4"


def test_counter_gap_becomes_nan_of_exactly_that_length_and_is_recorded():
    al = PairAligner()
    eeg, gaps = feed(al, [stream(0, 1000), stream(1, 1000, skip=range(301, 321))])
    assert eeg.shape == (1000, 16)
    assert np.isnan(eeg[300:320, 8:]).all()
    assert not np.isnan(eeg[:300, 8:]).any() and not np.isnan(eeg[320:, 8:]).any()
    assert not np.isnan(eeg[:, :8]).any()
    assert [(g.device, g.start, g.length, g.reason) for g in gaps] == [(1, 300, 20, "dropout")]
    assert al.stats(1).dropped == 20
    # samples after the gap are the right ones, not shifted
    np.testing.assert_array_equal(eeg[320, 8], np.float32(2000 + 321))


def test_second_headset_is_placed_by_its_timestamps():
    al = PairAligner()
    # device 2 starts 40 ms (10 samples) later with its own counter base
    eeg, gaps = feed(al, [stream(0, 600, t0=50.0), stream(1, 590, counter0=7000, t0=50.04)])
    assert np.isnan(eeg[:10, 8:]).all()
    np.testing.assert_array_equal(eeg[10, 8], np.float32(2000 + 7000 % 997))
    assert [(g.start, g.length, g.reason) for g in gaps] == [(0, 10, "lost")]


def test_lost_headset_is_blanked_and_resumes_on_the_right_slot():
    al = PairAligner()
    d1 = stream(0, 2000)
    d2_rows, d2_ts = stream(1, 2000)
    # device 2 is silent for counters 801..1300 (2 s): nothing is pushed
    keep = (d2_rows[:, unicorn.COUNTER_INDEX] <= 800) | (d2_rows[:, unicorn.COUNTER_INDEX] > 1300)
    eeg, gaps = feed(al, [d1, (d2_rows[keep], d2_ts[keep])])
    assert eeg.shape == (2000, 16)
    assert np.isnan(eeg[800:1300, 8:]).all()
    assert not np.isnan(eeg[1300:, 8:]).any()
    assert sum(g.length for g in gaps) == 500
    assert all(g.device == 1 for g in gaps)
    np.testing.assert_array_equal(eeg[1300, 8], np.float32(2000 + 1301 % 997))


def test_restarted_headset_is_resynchronised_by_time_not_counter():
    al = PairAligner()
    d1 = stream(0, 1500)
    a_rows, a_ts = stream(1, 600)
    # the headset restarts: its counter begins at 1 again, 1 s after it stopped
    b_rows, b_ts = stream(1, 650, counter0=1, t0=100.0 + 850 / FS)
    d2 = (np.concatenate([a_rows, b_rows]), np.concatenate([a_ts, b_ts]))
    eeg, gaps = feed(al, [d1, d2])
    assert al.stats(1).resyncs == 1
    assert np.isnan(eeg[600:850, 8:]).all()
    np.testing.assert_array_equal(eeg[850, 8], np.float32(2000 + 1))
    assert not np.isnan(eeg[850:1500, 8:]).any()


def test_clock_drift_is_absorbed_by_rare_recorded_slips_never_duplicates():
    al = PairAligner()
    n = 250 * 120
    fast = FS * (1 + 100e-6)  # device 2's crystal is 100 ppm fast: 3 extra samples in 2 min
    eeg, gaps = feed(al, [stream(0, n), stream(1, n, rate=fast)], chunk=25)
    st = al.stats(1)
    assert 2 <= st.slips <= 4
    # device 2's samples come out once each, in counter order; only the slips lost any
    c = eeg[:, 15]
    c = c[~np.isnan(c)]
    assert np.all(np.diff(c) > 0)
    assert len(c) >= n - st.slips - 1
    # and device 1, the time reference, is complete
    np.testing.assert_array_equal(eeg[:, 7], np.arange(1, n + 1))


def test_marker_time_maps_to_the_sample_it_was_sent_at():
    al = PairAligner()
    rows, ts = stream(0, 300, t0=10.0)
    al.push(0, rows, ts)
    assert al.time_to_slot(10.0 + 123 / FS) == pytest.approx(123)
    assert al.slot_to_time(250) == pytest.approx(11.0)


def test_wrong_shape_names_the_device():
    with pytest.raises(ValueError, match="device 2"):
        PairAligner().push(1, np.zeros((4, 8)), np.zeros(4))


def test_bluetooth_jitter_and_dropouts_cause_no_slips_and_markers_stay_on_their_sample():
    rng = np.random.default_rng(7)
    n = 250 * 60
    streams, latency = [], []
    for d in range(2):
        rows, ts = stream(d, n, skip=range(3000 + 700 * d, 3015 + 700 * d))  # a 15-sample dropout each
        # chunks of 5 arrive with up to 30 ms of Bluetooth jitter; LSL dates a chunk by its arrival
        # and back-fills its samples at the nominal rate
        jitter = np.repeat(rng.uniform(0, 0.03, len(ts) // 5 + 1), 5)[: len(ts)]
        arrival = np.maximum.accumulate(ts + jitter)  # a stream arrives in order
        streams.append((rows, arrival))
        latency.append(np.mean((arrival - ts)[-2500:]))
    al = PairAligner()
    eeg, gaps = feed(al, streams)
    # device 1 is the time reference; device 2's offset, taken from one jittery first chunk, is
    # corrected at most once when its clock has settled, and never again
    assert al.stats(0).slips == 0 and al.stats(1).slips <= 1
    # (whichever chunk arrives first opens the grid and a slip shifts device 2 by a slot, so the
    # very first and last slots may lack a headset)
    inner = [g for g in gaps if g.reason != "slip" and 0 < g.start and g.stop < len(eeg)]
    assert sorted((g.device, g.length, g.reason) for g in inner) == [(0, 15, "dropout"), (1, 15, "dropout")]
    assert all(g.start < 5 * 250 + 100 for g in gaps if g.reason == "slip")
    # a marker stamped when device 1's sample with counter c arrived (on average) maps to the slot
    # that holds that sample, despite the jitter
    for c in (1000, 5000, 14000):
        slot = int(np.flatnonzero(eeg[:, 7] == c)[0])
        assert abs(al.time_to_slot(100.0 + (c - 1) / FS + latency[0]) - slot) < 0.5
