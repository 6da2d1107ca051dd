"""The one place that builds a study session (:func:`app.session.builder.build_session`): what it
refuses before any row is written, the order :meth:`StudySession.close` shuts the parts down in
(the robot stands first), and the autopilot driving a built controller from outside."""

from __future__ import annotations

import socket
import time

import pytest

from app.session.autopilot import Autopilot
from app.session.builder import RobotSpec, SessionSpec, build_session
from app.windows.study_window import StudyWindow
from drivers.eeg.simulator import SimSettings, SimulatedHeadsets
from drivers.robot.go1 import MODE_WALK
from protocols.commands import RobotCommand
from protocols.schema import load_named
from tests.fakes.go1 import FakeGo1

pytestmark = pytest.mark.timeout(120)


def study_window(qtbot):
    def window(parts):
        win = StudyWindow(parts.live, robot=parts.robot)
        qtbot.addWidget(win)
        return win

    return window


def walking(p) -> bool:
    return p[1] == MODE_WALK and abs(p[3]) > 0.05


def test_a_robot_port_in_use_is_refused_before_the_data_folder_is_touched(qtbot, tmp_path, serials):
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    made = []
    try:
        spec = SessionSpec(
            load_named("demo"),
            "P01",
            0,
            serials,
            data_dir=tmp_path / "data",
            train=False,
            robot=RobotSpec(
                "go1", address=("127.0.0.1", 9), options=dict(local_host="127.0.0.1", local_port=busy.getsockname()[1])
            ),
        )
        with pytest.raises(OSError, match="address already in use"):
            build_session(spec, view=lambda parts: made.append(parts))
    finally:
        busy.close()
    assert not made  # no window
    assert not (tmp_path / "data").exists()  # no lock, no database, no session row


def test_closing_a_session_stands_the_robot_first_and_then_nothing_is_sent(qtbot, tmp_path, serials):
    fake = FakeGo1()
    try:
        spec = SessionSpec(
            load_named("demo"),
            "P01",
            0,
            serials,
            data_dir=tmp_path / "data",
            seed=1,
            train=False,
            robot=RobotSpec(
                "go1",
                address=("127.0.0.1", fake.port),
                options=dict(local_host="127.0.0.1", local_port=0, standup_time=0.0),
            ),
        )
        session = build_session(spec, view=study_window(qtbot))
        assert session.controller.trainer is None and not session.resumed
        assert [r["id"] for r in session.live.db.db["sessions"].rows] == [session.session_id]
        session.sink.command(RobotCommand.FORWARD, "cue", hold=30.0)
        qtbot.waitUntil(lambda: any(walking(p) for p in fake.since(time.monotonic() - 0.2)), timeout=10000)
        t = time.monotonic()
        session.close()
        after = fake.since(t)
        assert after and not walking(after[-1])
        first_stand = next(p for p in after if not walking(p))
        assert first_stand[0] - t < 0.1
        n = len(fake.since(t))
        time.sleep(0.3)
        assert len(fake.since(t)) == n  # the command stream and the robot link are closed
        session.close()  # twice: nothing happens
    finally:
        fake.close()


def test_an_exception_in_an_autopilot_step_stands_the_robot_and_is_reported(qtbot, tmp_path, serials, monkeypatch):
    sim = SimulatedHeadsets(SimSettings(serials=serials, seed=2), follow_markers=False).start()
    spec = SessionSpec(load_named("demo"), "P01", 0, serials, data_dir=tmp_path / "data", seed=1, train=False)
    session = build_session(spec, view=study_window(qtbot))
    try:
        c = session.controller
        messages = []
        c.message.connect(messages.append)
        pilot = Autopilot(c)
        assert c.autopilot is pilot

        def broken():
            raise RuntimeError("injected fault in the signal check")

        monkeypatch.setattr(c, "signal_ok", broken)
        pilot.start()
        qtbot.waitUntil(lambda: any("autopilot step failed" in m for m in messages), timeout=30000)
        assert any("injected fault in the signal check" in m and "the robot stands" in m for m in messages)
        assert session.sink.commands[-1][0] == RobotCommand.STAND
        assert c.study.state == "signal_check"  # nothing went on without the researcher's confirmation
    finally:
        session.close()
        sim.stop()
