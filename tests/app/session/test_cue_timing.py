"""Cue onset timing in the real study controller: each cue's onset error (its marker's LSL time -
its scheduled onset) is measured, and a run's errors are stored with its ``runs`` row when the run
ends (complete or aborted), once, not one write per cue. Offscreen study window, the simulated
participant in this process, markers over LSL, a real SQLite file."""

from __future__ import annotations

import json
import sqlite3
import threading

import pylsl
import pytest

import app.session.controller as sc
from app.session.builder import SessionSpec, build_session
from drivers.eeg.simulator import SimSettings, SimulatedHeadsets
from protocols.schema import parse_protocol
from tests.fakes.study_rig import protocol_text, study_window, wait_connected

pytestmark = pytest.mark.timeout(180)


@pytest.fixture
def rig(qtbot, tmp_path, serials):
    sim = SimulatedHeadsets(SimSettings(serials=serials, seed=3), follow_markers=False).start()
    protocol = parse_protocol(protocol_text(), "online.yaml")  # 2 s cues: 6 a run
    spec = SessionSpec(protocol, "P06", 0, serials, data_dir=tmp_path / "data", seed=6, train=False)
    session = build_session(spec, view=study_window(qtbot))
    session.view.show()
    session.view.participant.show()
    wait_connected(qtbot, session.live)
    yield session
    session.close()
    sim.stop()


def rows(db_path, phase_kind):
    conn = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
    conn.row_factory = sqlite3.Row
    try:
        return [
            dict(r) for r in conn.execute("select * from runs where phase_kind = ? order by attempt, id", [phase_kind])
        ]
    finally:
        conn.close()


def test_a_runs_cue_onset_errors_are_stored_with_its_row_when_it_ends_complete_or_aborted(qtbot, rig):
    c, db_path = rig.controller, rig.live.db.path
    c.start()
    c.signal_ok()
    c.begin()
    qtbot.waitUntil(lambda: c.study.state == "running", timeout=10000)
    qtbot.waitUntil(lambda: len(c.cue_jitter) >= 1, timeout=10000)
    # while the run goes on its row holds no timing: it is written once, at the run's end
    assert [r["cue_onset_errors_ms"] for r in rows(db_path, "practice")] == [None]
    msgs = []
    c.message.connect(msgs.append)
    qtbot.waitUntil(lambda: c.study.current.phase_kind == "calibration" or c.study.state == "paused", timeout=60000)
    assert c.study.state != "paused", msgs
    (practice,) = rows(db_path, "practice")
    schedule = json.loads(practice["schedule"])
    stored = json.loads(practice["cue_onset_errors_ms"])
    assert practice["status"] == "complete" and len(stored) == len(schedule) == 6
    # the stored values are the controller's own measurements, in ms, in cue order
    assert stored == pytest.approx([e * 1000 for e in c.cue_jitter[:6]], abs=1e-3)
    # never early (how late is a figure for benchmarks/day_timing.py, not for a test on a loaded machine)
    assert min(stored) >= 0

    # an aborted run keeps the errors of the cues it showed
    qtbot.waitUntil(lambda: c.study.state == "ready", timeout=10000)
    c.begin()
    qtbot.waitUntil(lambda: c.study.state == "running", timeout=20000)
    qtbot.waitUntil(lambda: len(c.cue_jitter) >= 8, timeout=20000)
    c.abort_run("test: stopped after two cues")
    shown = len(c.cue_jitter) - 6
    (aborted,) = rows(db_path, "calibration")
    stored = json.loads(aborted["cue_onset_errors_ms"])
    assert aborted["status"] == "incomplete" and 2 <= len(stored) == shown < 6
    assert stored == pytest.approx([e * 1000 for e in c.cue_jitter[6:]], abs=1e-3)


def test_no_scope_or_status_redraw_starts_just_before_a_cue_and_they_go_on_between_cues(qtbot, rig):
    """The event loop is kept free for the cue: from QUIET_BEFORE_S before each onset until the cue
    is drawn the scope and the headset status are not redrawn; between cues they are."""
    c, view = rig.controller, rig.view
    redraws = []  # (LSL time, what) of each redraw that went ahead
    scope_set, status_set = view.scope.set_data, view.status_panel.set_status

    def scope(*a, **k):
        redraws.append((pylsl.local_clock(), "scope"))
        return scope_set(*a, **k)

    def status(*a, **k):
        redraws.append((pylsl.local_clock(), "status"))
        return status_set(*a, **k)

    view.scope.set_data, view.status_panel.set_status = scope, status
    c.start()
    c.signal_ok()
    c.begin()
    qtbot.waitUntil(lambda: c.study.state == "running" and c.run is not None, timeout=10000)
    onsets = [t for t, kind, _ in c.run.events if kind == "cue"]
    qtbot.waitUntil(lambda: len(c.cue_jitter) >= len(onsets), timeout=60000)
    drawn = [t + e for t, e in zip(onsets, c.cue_jitter[: len(onsets)])]
    during = [(t, what) for t, what in redraws if onsets[0] - 1.0 < t < drawn[-1]]
    for onset, shown in zip(onsets, drawn):
        inside = [(round(onset - t, 4), what) for t, what in during if onset - sc.QUIET_BEFORE_S + 0.02 < t < shown]
        assert inside == [], f"redraws started {inside} s before the cue at {onset}"
    # the views are not frozen: between the cues (2 s apart) the scope kept drawing
    between = [t for t, what in during if what == "scope" and onsets[0] < t < onsets[-1]]
    assert len(between) >= 10 * (len(onsets) - 1)


@pytest.mark.parametrize("clock", ["perf", "lsl"])
def test_the_spin_never_ends_before_the_onset_and_returns_its_lsl_time(monkeypatch, clock):
    monkeypatch.setattr(sc, "SPIN_CLOCK", clock)
    stop = threading.Event()

    def busy():  # another thread of the app that wants the GIL all the time
        n = 0
        while not stop.is_set():
            n += 1

    t = threading.Thread(target=busy, daemon=True)
    t.start()
    try:
        for _ in range(20):
            target = pylsl.local_clock() + 0.01
            got = sc.spin_until(target)
            after = pylsl.local_clock()
            assert target <= got <= after
    finally:
        stop.set()
        t.join(5)
