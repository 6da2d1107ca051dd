"""Stream look-ups run only while a reader searches: with every headset connected nothing
queries the network, and a lost headset is found again."""

import time

import numpy as np

from drivers.eeg.acquisition import Acquisition
from drivers.eeg.discovery import StreamFinder
from drivers.markers import MarkerOutlet
from tests.fakes.lsl import FakeHeadset, Pump


def wait_until(pred, timeout=10.0, step=0.02):
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        if pred():
            return True
        time.sleep(step)
    return False


def test_the_resolver_stops_when_every_searcher_has_found_and_starts_for_a_new_search(serials):
    outlet = FakeHeadset(serials[0], 0)
    finder = StreamFinder()
    try:
        assert finder.resolving
        assert wait_until(lambda: finder.find(source_id=serials[0], searcher="a") != [])
        finder.find(source_id=serials[0], searcher="b")
        finder.found("a")
        assert finder.resolving  # "b" still searches
        finder.found("b")
        assert not finder.resolving
        finder.find(source_id=serials[0])  # a look without a key runs the resolver, searches for no one
        assert finder.resolving
        finder.found("nobody")
        assert not finder.resolving
        # a new search starts the resolver again and finds the stream
        assert wait_until(lambda: finder.find(source_id=serials[0], searcher="c") != [], 5)
        assert finder.resolving
    finally:
        finder.close()
        outlet.outlet = None
    assert not finder.resolving and finder.find(source_id=serials[0], searcher="d") == []


def test_nothing_resolves_while_connected_and_a_lost_headset_is_found_again(serials):
    headsets = [FakeHeadset(serials[0], 0), FakeHeadset(serials[1], 1)]
    markers = MarkerOutlet()
    try:
        with (
            Pump(headsets) as pump,
            Acquisition(serials, markers=True, marker_source_id=markers.source_id) as acq,
        ):
            assert wait_until(lambda: all(s.state == "connected" for s in acq.status()) and acq.marker_reader.connected)
            assert wait_until(lambda: not acq.finder.resolving, 5)
            with pump.lock:
                headsets[1].outlet = None  # headset 2's stream disappears
            assert wait_until(lambda: acq.status()[1].state == "lost", 5)
            assert wait_until(lambda: acq.finder.resolving, 5)  # searching for it again
            with pump.lock:
                headsets[1].outlet = FakeHeadset(serials[1], 1).outlet  # it comes back
            assert wait_until(lambda: acq.status()[1].state == "connected", 10)
            assert wait_until(lambda: not acq.finder.resolving, 5)
            e = acq.end
            assert wait_until(lambda: acq.end > e + 250)
            raw, _ = acq.latest(100, raw=True)
            st = acq.status()[1]
    finally:
        markers.close()
    assert not np.isnan(raw).any()  # both headsets' samples again
    assert st.reconnects == 1
