"""Faults during a study day, injected into the real application (offscreen study window and
controller, the simulated participant in this process, per-run recordings, SQLite, the command
streamer and the Go1 driver talking to a fake Go1 on 127.0.0.1). Each test asserts what the robot
did (the packets the fake Go1 decoded) and what the files and rows hold afterwards.

Every cue maps to ``forward`` here, so the robot is walking whenever a collection run is."""

from __future__ import annotations

import sqlite3
import subprocess
import time
from pathlib import Path

import pytest
from pytestqt.qtbot import QtBot

from app.session.builder import SessionSpec, build_session
from app.session.controller import CUE_HOLD_S
from drivers.robot.go1 import MODE_WALK
from protocols.schema import parse_protocol
from tests import REPO
from tests.fakes.go1 import FakeGo1
from tests.fakes.study_rig import SIM, fake_go1_spec, study_window, wait_connected

pytestmark = pytest.mark.timeout(180)
CUE_S = 2


def protocol_text():
    """demo.yaml with 2 s cues, 1 s rests, and every class driving the robot forward."""
    text = (REPO / "protocols" / "demo.yaml").read_text()
    for cmd in ("yaw_left,  ", "yaw_right, ", "stand, "):
        text = text.replace(f"command: {cmd}", "command: forward, ")
    text = text.replace("command: stand", "command: forward")
    return (
        text.replace("cue_seconds: 7", f"cue_seconds: {CUE_S}")
        .replace("get_ready_seconds: 3", "get_ready_seconds: 1")
        .replace("_s: 5", "_s: 1")
        .replace("name: demo", "name: faults")
    )


def walking(p) -> bool:
    return p[1] == MODE_WALK and abs(p[3]) > 0.05


@pytest.fixture
def rig(qtbot: QtBot, tmp_path, serials, request):
    out_dir = getattr(request, "param", None)
    out_dir = out_dir(tmp_path) if out_dir else None
    fake = FakeGo1()
    protocol = parse_protocol(protocol_text(), "faults.yaml")
    assert set(protocol.mapping.values()) == {"forward"}
    # the participant in its own process, like a real headset pair; no trainer
    spec = SessionSpec(
        protocol,
        "P11",
        0,
        serials,
        data_dir=tmp_path / "data",
        seed=11,
        robot=fake_go1_spec(fake),
        sim=SIM,
        out_dir=out_dir,
        train=False,
    )
    session = build_session(spec, view=study_window(qtbot))
    live, win, c = session.live, session.view, session.controller
    win.show()
    win.participant.show()
    wait_connected(qtbot, live)
    messages: list[str] = []
    c.message.connect(messages.append)
    rig = type(
        "Rig",
        (),
        dict(
            win=win,
            c=c,
            fake=fake,
            robot=session.robot,
            streamer=session.sink,
            live=live,
            sid=session.session_id,
            messages=messages,
            db_path=live.db.path,
            out_dir=out_dir,
        ),
    )
    yield rig
    session.close()
    fake.close()


def start_practice_run(qtbot, c):
    c.start()
    c.signal_ok()
    assert c.study.current.phase_kind == "practice"
    c.begin()
    qtbot.waitUntil(lambda: c.study.state == "running", timeout=15000)


def wait_walking(qtbot, fake):
    qtbot.waitUntil(lambda: any(walking(p) for p in fake.since(time.monotonic() - 0.2)), timeout=10000)


def stood_after(fake, t_fault: float, settle: float) -> tuple[float | None, list]:
    """The time from ``t_fault`` until the fake Go1 last received a walking packet, and every
    packet received from ``t_fault + settle`` on (all must be stands)."""
    after = fake.since(t_fault)
    walks = [p[0] for p in after if walking(p)]
    return (max(walks) - t_fault if walks else 0.0), [p for p in after if p[0] >= t_fault + settle]


def run_rows(db_path, sid):
    with sqlite3.connect(db_path) as conn:
        conn.row_factory = sqlite3.Row
        return [dict(r) for r in conn.execute("select * from runs where session_id = ? order by id", [sid])]


def test_a_write_locked_database_at_a_runs_end_stands_the_robot_and_loses_no_row(qtbot, rig):
    """Another process holds the database's write lock across the run's end: the robot stands
    (the GUI thread waits on the database meanwhile, so its command stream stops and the Go1
    link stands it), the study pauses instead of starting the next run, no run begins while a
    change waits, and once the lock is gone the run's row is stored as complete."""
    c, fake = rig.c, rig.fake
    start_practice_run(qtbot, c)
    wait_walking(qtbot, fake)
    t_end = time.monotonic() + c.run.time_left()
    locker = sqlite3.connect(rig.db_path, timeout=30, isolation_level=None)
    qtbot.waitUntil(lambda: time.monotonic() > t_end - 1.0, timeout=60000)
    locker.execute("begin immediate")  # the write lock, held across the run's end
    qtbot.waitUntil(lambda: c.study.state != "running", timeout=60000)
    qtbot.waitUntil(lambda: c.unsaved > 0 or time.monotonic() > t_end + 15, timeout=30000)
    qtbot.waitUntil(lambda: time.monotonic() > t_end + 2.5, timeout=10000)
    last_walk, later = stood_after(fake, t_end, 1.5)
    print(f"FAULT database write-locked at a run's end: last walking packet {last_walk:.3f} s after the run's end")
    assert later and not any(walking(p) for p in later)
    assert c.unsaved > 0 and any("database refused" in m for m in rig.messages)
    assert c.begin() is None and c.study.state in ("rest", "paused")
    assert any("wait for the database" in m for m in rig.messages)
    qtbot.wait(1500)
    assert c.study.state == "paused"  # the rest ended in a pause, not in the next run
    assert not any(walking(p) for p in fake.since(t_end + 1.5))
    locker.execute("rollback")
    locker.close()
    qtbot.waitUntil(lambda: c.unsaved == 0, timeout=15000)
    rows = run_rows(rig.db_path, rig.sid)
    assert [r["status"] for r in rows] == ["complete"] and rows[0]["phase_kind"] == "practice"
    assert any("writable again" in m for m in rig.messages)
    c.begin()  # the study goes on where it was
    qtbot.waitUntil(lambda: c.study.state == "running", timeout=15000)


def test_an_exception_in_a_transition_stands_the_robot_first_and_keeps_the_run(qtbot, rig, monkeypatch):
    c, fake = rig.c, rig.fake
    start_practice_run(qtbot, c)
    wait_walking(qtbot, fake)

    raised = []

    def broken(*a, **k):
        raised.append(time.monotonic())
        raise RuntimeError("injected fault in a cue")

    monkeypatch.setattr(c.screen, "set_cue", broken)  # the next cue onset raises in the cue timer
    qtbot.waitUntil(lambda: c.study.state != "running", timeout=30000)
    assert c.study.state == "paused"
    assert any("injected fault in a cue" in m and "the robot stands" in m for m in rig.messages)
    qtbot.wait(1000)
    last_walk, later = stood_after(fake, raised[0], 0.3)
    print(f"FAULT exception in a cue: last walking packet {last_walk:.3f} s after the raise")
    assert later and not any(walking(p) for p in later)
    monkeypatch.undo()
    qtbot.waitUntil(lambda: run_rows(rig.db_path, rig.sid)[-1]["status"] == "incomplete", timeout=10000)
    assert "injected fault" in run_rows(rig.db_path, rig.sid)[-1]["note"]


def test_a_cued_command_holds_only_its_cue_and_half_a_second(qtbot, rig):
    """The GUI stays alive (its heartbeat goes on) but the run's cue timer stops: the robot stands
    by itself once the last cue's command runs out (its cue plus CUE_HOLD_S)."""
    c, fake, streamer = rig.c, rig.fake, rig.streamer
    start_practice_run(qtbot, c)
    qtbot.waitUntil(lambda: c.run.cue_index >= 1, timeout=15000)
    wait_walking(qtbot, fake)
    c._cue_timer.stop()  # the next cue never comes
    import pylsl

    onset = [t for t, kind, _ in c.run.events if kind == "cue"][c.run.cue_index]
    expiry = time.monotonic() + (onset - pylsl.local_clock()) + CUE_S + CUE_HOLD_S
    qtbot.waitUntil(lambda: streamer.expired >= 1, timeout=15000)
    qtbot.wait(700)
    last_walk, later = stood_after(fake, expiry - CUE_HOLD_S, 0.3 + CUE_HOLD_S)
    print(f"FAULT cue timer stops: last walking packet {last_walk:.3f} s after the cue's end")
    assert later and not any(walking(p) for p in later)
    assert c.study.state == "running", rig.messages  # nothing else stopped it


def _small_tmpfs(tmp_path) -> Path:
    """A 96 kB filesystem for the recordings: a run's recording (12 kB/s) fills it in ~7 s."""
    d = tmp_path / "small-disk"
    d.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(d)], capture_output=True, text=True)
    if res.returncode != 0:
        pytest.fail(f"this test mounts a tmpfs (as root, as CI runs): {res.stderr.strip()}")
    _MOUNTS.append(d)
    return d


_MOUNTS: list[Path] = []


@pytest.fixture
def unmount():
    yield
    while _MOUNTS:
        subprocess.run(["umount", "-l", str(_MOUNTS.pop())], capture_output=True)


@pytest.mark.parametrize("rig", [_small_tmpfs], indirect=True)
def test_a_full_disk_during_a_run_stands_the_robot_and_the_run_is_redone(unmount, qtbot, rig):
    import mne

    c, fake = rig.c, rig.fake
    start_practice_run(qtbot, c)
    wait_walking(qtbot, fake)
    qtbot.waitUntil(lambda: any("failed" in m for m in rig.messages), timeout=60000)
    t_fault = time.monotonic()
    assert c.study.state == "paused"
    msg = next(m for m in rig.messages if "failed" in m)
    assert "full" in msg.lower() and "the robot stands" in msg, msg
    qtbot.wait(1000)
    last_walk, later = stood_after(fake, t_fault, 0.3)
    print(f"FAULT full disk: last walking packet {last_walk:.3f} s after the GUI learnt of it")
    assert later and not any(walking(p) for p in later)
    rows = run_rows(rig.db_path, rig.sid)
    assert rows[-1]["status"] == "incomplete" and "full" in rows[-1]["note"].lower()
    with sqlite3.connect(rig.db_path) as conn:
        status, path, n = conn.execute(
            "select status, path, n_samples from recordings where id = ?", [rows[-1]["recording_id"]]
        ).fetchone()
    assert status == "failed"
    raw = mne.io.read_raw_bdf(path if Path(path).is_absolute() else rig.db_path.parent / path, verbose="error")
    assert raw.n_times == n and n >= 250  # what reached the disk is readable, in whole records
    assert c.study.current.phase_kind == "practice"  # the run is redone next
