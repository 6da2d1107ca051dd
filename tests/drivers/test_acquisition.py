"""Acquisition over real LSL outlets and inlets on this machine."""

import time

import numpy as np
import pylsl
import pytest

from drivers.eeg import unicorn
from drivers.eeg.acquisition import Acquisition
from protocols.markers import MARKER_STREAM_NAME, MARKER_STREAM_TYPE
from tests.fakes.lsl import FakeHeadset, Pump


def wait_until(pred, timeout=10.0, step=0.02):
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        if pred():
            return True
        time.sleep(step)
    return False


@pytest.fixture
def headsets(serials):
    hs = [FakeHeadset(serials[0], 0), FakeHeadset(serials[1], 1)]
    yield hs
    for h in hs:
        h.outlet = None


def test_two_headsets_merge_into_sixteen_channels_in_montage_order(serials, headsets):
    with Pump(headsets), Acquisition(serials, markers=False) as acq:
        assert wait_until(lambda: acq.end > 750)
        raw, end = acq.latest(500, raw=True)
        st = acq.status()
    assert [s.state for s in st] == ["connected", "connected"]
    assert all(240 < s.rate_hz < 260 for s in st)
    assert st[0].battery == 87
    assert not np.isnan(raw).any()
    # channel j of the merge is device 1's EEG j (j < 8) then device 2's EEG j - 8
    for j in range(16):
        dev, ch = divmod(j, 8)
        assert (raw[:, j] // 1000 == (dev + 1) * 10 + ch).all(), unicorn.CHANNEL_NAMES[j]
    # both headsets' samples of one row carry the same counter (they were pushed together)
    np.testing.assert_array_equal(raw[:, 0] % 1000, raw[:, 8] % 1000)
    # consecutive rows are consecutive samples: nothing duplicated or reordered
    assert set(np.diff(raw[:, 0] % 1000)) <= {1.0, -999.0}


def test_counter_gap_is_filled_with_nan_and_recorded(serials, headsets):
    with Pump(headsets) as pump, Acquisition(serials, markers=False) as acq:
        assert wait_until(lambda: acq.end > 250)
        with pump.lock:
            pump.skip_next[1] = 3  # device 2 drops 3 samples (a Bluetooth dropout)
        assert wait_until(lambda: any(g.reason == "dropout" for g in acq.stats.gaps), 5)
        assert wait_until(lambda: acq.end > 750)
        raw = acq.get(0, acq.end, raw=True)
    gaps = [g for g in acq.stats.gaps if g.reason == "dropout"]
    assert [(g.device, g.length) for g in gaps] == [(1, 3)]
    g = gaps[0]
    assert np.isnan(raw[g.start : g.stop, 8:]).all()
    assert not np.isnan(raw[g.start : g.stop, :8]).any()
    assert acq.status()[1].dropped == 3
    assert acq.status()[1].slips == 0  # the dropout does not shift the clock
    # the samples on either side of the gap are 3 counters apart
    assert (raw[g.stop, 8] - raw[g.start - 1, 8]) % 1000 == 4


def test_lost_stream_is_shown_within_half_a_second_and_reconnects(serials, headsets):
    with Pump(headsets) as pump, Acquisition(serials, markers=False) as acq:
        assert wait_until(lambda: acq.status()[1].state == "connected" and acq.end > 250)
        with pump.lock:
            headsets[1].outlet = None  # the headset's stream disappears
        t_lost = time.monotonic()
        assert wait_until(lambda: acq.status()[1].state != "connected", 2)
        assert time.monotonic() - t_lost < 0.5  # shown at once (silent, or lost if liblsl noticed)
        assert wait_until(lambda: acq.status()[1].state == "lost", 5)  # and then lost
        assert acq.status()[0].state == "connected"
        # device 1 goes on; device 2's channels are NaN meanwhile
        e = acq.end
        assert wait_until(lambda: acq.end > e + 250)
        raw, _ = acq.latest(100, raw=True)
        assert np.isnan(raw[:, 8:]).all() and not np.isnan(raw[:, :8]).any()
        with pump.lock:
            headsets[1].outlet = FakeHeadset(serials[1], 1).outlet  # it comes back
        assert wait_until(lambda: acq.status()[1].state == "connected", 5)
        e = acq.end
        assert wait_until(lambda: acq.end > e + 250)
        raw, _ = acq.latest(100, raw=True)
        assert not np.isnan(raw).any()
        st = acq.status()[1]
    assert st.reconnects == 1
    assert any(g.device == 1 and g.reason in ("lost", "dropout") for g in acq.stats.gaps)


def test_wrong_stream_gets_an_error_naming_it(serials):
    wrong = FakeHeadset(serials[1], 1, channels=8)
    good = FakeHeadset(serials[0], 0)
    with Pump([good]), Acquisition(serials, markers=False) as acq:
        assert wait_until(lambda: acq.status()[1].state == "error", 5)
        msg = acq.status()[1].message
    assert serials[1] in msg and "8 channels" in msg and "17" in msg
    del wrong


def test_marker_maps_to_the_sample_it_was_sent_with(serials, headsets):
    got = []

    class L:
        def on_block(self, block, filtered):
            pass

        def on_marker(self, index, text, t):
            got.append((index, text))

    info = pylsl.StreamInfo(MARKER_STREAM_NAME, MARKER_STREAM_TYPE, 1, 0, pylsl.cf_string, f"m-{serials[0]}")
    mo = pylsl.StreamOutlet(info)
    acq = Acquisition(serials, markers=True, marker_source_id=f"m-{serials[0]}")  # not another test's markers
    acq.add_listener(L())
    with Pump(headsets), acq:
        assert wait_until(lambda: acq.end > 500 and acq.marker_reader.connected)
        time.sleep(0.2)
        t_mark = pylsl.local_clock()
        mo.push_sample(["cue/R"], t_mark)
        assert wait_until(lambda: got, 3)
        expected = acq.aligner.time_to_slot(t_mark)
        anchored = acq.slot_at(t_mark)  # what a robot run anchors its cues with
    index, text = got[0]
    assert text == "cue/R"
    assert abs(index - expected) <= 1
    assert isinstance(anchored, int) and abs(anchored - index) <= 1
    # and that slot holds the sample pushed at t_mark (within the 4 ms grid)
    assert abs(acq.aligner.slot_to_time(index) - t_mark) < 0.006


def test_slot_at_refuses_a_time_before_the_first_sample(serials):
    """No sample yet, no clock to place a time on: an error, never a made-up index."""
    acq = Acquisition(serials)
    with pytest.raises(ValueError):
        acq.slot_at(pylsl.local_clock())
