"""The benchmarks' wait: it runs the event loop the way the app's exec() does, without spinning.

The old ``while not cond(): app.processEvents(..., 20)`` returned at once whenever no event was
pending and took a whole core (and the GIL) from the app it measured."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest
from PySide6 import QtCore

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import _common  # noqa: E402


def test_waiting_runs_timers_and_leaves_the_cpu_idle(qapp):
    fired = []
    QtCore.QTimer.singleShot(50, lambda: fired.append(time.monotonic()))
    t_end = time.monotonic() + 0.6
    cpu0, t0 = time.process_time(), time.monotonic()
    _common.wait_in_event_loop(lambda: time.monotonic() >= t_end, 10, "the end")
    cpu, wall = time.process_time() - cpu0, time.monotonic() - t0
    assert fired, "the event loop did not run while waiting"
    assert wall >= 0.55
    assert cpu < 0.5 * wall, f"waiting {wall:.2f} s took {cpu:.2f} s of CPU: the wait spins"


def test_a_wait_that_never_ends_names_what_it_waited_for(qapp):
    with pytest.raises(RuntimeError, match="timed out waiting for the headsets"):
        _common.wait_in_event_loop(lambda: False, 0.2, "the headsets")


def test_an_error_in_the_condition_reaches_the_caller(qapp):
    def cond():
        raise ValueError("no such stream")

    with pytest.raises(ValueError, match="no such stream"):
        _common.wait_in_event_loop(cond, 5, "a stream")
