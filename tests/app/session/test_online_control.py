"""Online control in the real application, offscreen: the study controller and window on a
simulated participant in a separate process (killed with SIGKILL in one test), a registered
ATCNet model, the command streamer and the Go1 driver talking to a fake Go1 on 127.0.0.1, all
built by :func:`app.session.builder.build_session` as ``mi-teleop study`` builds them.
Every decision is checked against the database rows and the packets the fake Go1 decoded."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from PySide6 import QtCore
from pytestqt.qtbot import QtBot

from app.session.builder import SessionSpec, build_session
from decoder.live_scores import live_accuracy
from drivers.robot.go1 import MODE_DAMPING, MODE_WALK
from protocols.markers import CLASSES
from protocols.schema import parse_protocol
from tests.fakes.go1 import FakeGo1
from tests.fakes.study_rig import SIM, fake_go1_spec, protocol_text, register_model, study_window, wait_connected

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]  # the real app with a decoder process and robot runs

MAPPING = {"R": "yaw_left", "L": "yaw_right", "K": "forward", "N": "stand"}
#: the first robot run begins once its decoder process has loaded the model (seconds; a minute on a loaded machine)
MODEL_START_MS = 90000


@pytest.fixture
def rig(qtbot: QtBot, tmp_path, serials, request):
    fake = FakeGo1()
    protocol = parse_protocol(protocol_text(), "online.yaml")
    spec = SessionSpec(
        protocol, "P09", 0, serials, data_dir=tmp_path / "data", seed=9, robot=fake_go1_spec(fake), sim=SIM, train=False
    )  # no trainer: a training phase is skipped at once
    session = build_session(spec, view=study_window(qtbot))
    live, win, c = session.live, session.view, session.controller
    model_id = register_model(live, "P09", bias_to=getattr(request, "param", None))
    win.show()
    win.participant.show()
    wait_connected(qtbot, live)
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
            sim=session.sim,
            model_id=model_id,
        ),
    )
    yield rig
    session.close()
    fake.close()


def to_phase(c, kind: str):
    c.start()
    c.signal_ok()
    while c.study.current is not None and c.study.current.phase_kind != kind:
        c.skip_phase(f"the test goes straight to the {kind} runs")
    assert c.study.state == "ready" and c.study.current.phase_kind == kind


def to_robot_phase(c):
    to_phase(c, "robot")


def walking(p) -> bool:
    return p[1] == MODE_WALK and (abs(p[3]) > 0 or abs(p[5]) > 0)


def carries(p, command: str) -> bool:
    if command == "forward":
        return p[1] == MODE_WALK and p[3] > 0.1 and p[5] == 0
    if command == "yaw_left":
        return p[1] == MODE_WALK and p[3] == 0 and p[5] > 0.1
    if command == "yaw_right":
        return p[1] == MODE_WALK and p[3] == 0 and p[5] < -0.1
    return not walking(p)


def test_a_robot_run_follows_the_decoder_and_stores_every_decision(qtbot, rig):
    c, fake, db = rig.c, rig.fake, rig.live.db
    to_robot_phase(c)
    sent = []
    c.robot_control.decided.connect(lambda r: sent.append(r))
    c.begin()
    qtbot.waitUntil(lambda: c.study.state == "running", timeout=MODEL_START_MS)
    qtbot.waitUntil(lambda: c.study.state != "running", timeout=30000)
    qtbot.wait(300)
    run = c.store.runs()[0]
    rows = db.decisions(run_id=run["id"])
    # a decision every second of the 12 s run, on the run's grid, from the registered model
    assert [r["k"] for r in rows] == list(range(12))
    assert np.all(np.diff([r["end_sample"] for r in rows]) == 250)
    assert {r["model_id"] for r in rows} == {rig.model_id}
    for r in rows:
        assert r["cls"] in CLASSES and len(r["probs"]) == 4 and abs(sum(r["probs"]) - 1) < 1e-4
        assert CLASSES[int(np.argmax(r["probs"]))] == r["cls"]
        if r["k"] < 11:
            assert r["command"] == MAPPING[r["cls"]] and r["source"] == "decoder"
        else:  # the last window ends with the run: decoded and scored, but the robot stands after the run
            assert r["command"] == "stand" and r["source"] == "after_run"
        assert (
            0 < r["latency_ms"] < 500
            and r["rec_end_sample"] == r["end_sample"] - rows[0]["end_sample"] + rows[0]["rec_end_sample"]
        )
    # the first window of each 2 s cue is not scored; the stored accuracy is the paper's metric of the rows
    assert [r["scored"] for r in rows] == [0, 1] * 6
    acc = live_accuracy((r["cued"], r["cls"], bool(r["scored"])) for r in rows)[0]
    assert run["robot_accuracy"] == pytest.approx(acc)
    # the Go1 got each decision's command within 50 ms, and nothing else until the next decision
    assert [d.sent for d in sent] == [True] * 11 + [False]
    for d, nxt in zip(sent[:10], sent[1:11]):
        # up to the next window's t_ready: its command can arrive before its t_sent is stamped
        packets = [p for p in fake.since(d.t_sent - 0.01) if p[0] < nxt.decision.t_ready]
        first = next(i for i, p in enumerate(packets) if carries(p, d.command.value))
        assert packets[first][0] - d.t_sent < 0.05
        assert all(carries(p, d.command.value) for p in packets[first:]), (
            d.k,
            d.command,
            [p for p in packets[first:] if not carries(p, d.command.value)][:3],
            c.robot_control.safety_events,
            rig.streamer.expired,
        )
    # after the run (rest, ready) the robot stands
    t_end = time.monotonic()
    qtbot.wait(600)
    assert fake.since(t_end + 0.2) and not any(walking(p) for p in fake.since(t_end + 0.2))
    # the views show it: decisions on the timeline, the run on the accuracy curve
    tl = rig.win.robot_panel.timeline
    assert sum(len(tl.points(k)[0]) for k in ("correct", "wrong", "unscored", "none")) == 12
    x, y = rig.win.robot_panel.curve.line("day 0")
    assert y[0] == pytest.approx(acc * 100)


def test_collection_runs_send_the_cued_command(qtbot, rig):
    c, fake = rig.c, rig.fake
    c.start()
    c.signal_ok()
    assert c.study.current.phase_kind == "practice"
    c.begin()
    qtbot.waitUntil(lambda: c.study.state == "running", timeout=10000)
    run = c.run
    onsets = [(t, payload.cls) for t, kind, payload in run.events if kind == "cue"]
    qtbot.waitUntil(lambda: c.study.state != "running", timeout=30000)
    import pylsl

    offset = time.monotonic() - pylsl.local_clock()
    for (t, cls), (t_next, _) in zip(onsets, onsets[1:] + [(onsets[-1][0] + 2.0, None)]):
        t0, t1 = t + offset, t_next + offset
        inside = [p for p in fake.since(t0 + 0.06) if p[0] < t1 - 0.01]
        assert inside and all(carries(p, MAPPING[cls]) for p in inside), cls


@pytest.mark.parametrize("rig", ["K"], indirect=True)
def test_space_on_the_participant_screen_is_an_emergency_stop_latched_until_rearmed(qtbot, rig):
    c, fake = rig.c, rig.fake
    to_robot_phase(c)
    c.begin()
    qtbot.waitUntil(lambda: c.study.state == "running", timeout=MODEL_START_MS)
    qtbot.waitUntil(lambda: walking(fake.last()), timeout=5000)  # the model always says K: forward
    t = time.monotonic()
    qtbot.keyClick(rig.win.participant, QtCore.Qt.Key.Key_Space)
    qtbot.waitUntil(lambda: any(p[1] == MODE_DAMPING for p in fake.since(t)), timeout=1000)
    damp = next(p for p in fake.since(t) if p[1] == MODE_DAMPING)
    assert damp[0] - t < 0.1
    assert c.study.state != "running" and c.store.runs()[0]["status"] == "incomplete"
    assert "emergency stop" in c.store.runs()[0]["note"]
    # latched: no run starts, the robot stays damped
    c.begin()
    assert c.study.state in ("ready", "paused")
    qtbot.wait(500)
    assert all(p[1] == MODE_DAMPING for p in fake.since(t + 0.2))
    assert rig.win.robot_panel.rearm.isEnabled()
    # the researcher re-arms: the robot stands up and waits; the next run drives again
    rig.win.robot_panel.rearm.click()
    t2 = time.monotonic()
    qtbot.waitUntil(lambda: any(p[1] != MODE_DAMPING for p in fake.since(t2)), timeout=1000)
    assert not any(walking(p) for p in fake.since(t2))
    c.begin()
    qtbot.waitUntil(lambda: c.study.state == "running", timeout=10000)
    qtbot.waitUntil(lambda: walking(fake.last()), timeout=5000)
    # and Space in the researcher window stops it too
    t3 = time.monotonic()
    qtbot.keyClick(rig.win, QtCore.Qt.Key.Key_Space)
    qtbot.waitUntil(lambda: any(p[1] == MODE_DAMPING for p in fake.since(t3)), timeout=1000)


@pytest.mark.parametrize("rig", ["K"], indirect=True)
def test_killing_the_eeg_process_stands_the_robot_within_half_a_second(qtbot, rig):
    c, fake = rig.c, rig.fake
    to_robot_phase(c)
    c.begin()
    qtbot.waitUntil(lambda: c.study.state == "running", timeout=MODEL_START_MS)
    qtbot.waitUntil(lambda: walking(fake.last()), timeout=5000)
    qtbot.wait(300)
    t = time.monotonic()
    os.kill(rig.sim.pid, signal.SIGKILL)
    qtbot.waitUntil(lambda: any(not walking(p) for p in fake.since(t)), timeout=2000)
    stood = next(p for p in fake.since(t) if not walking(p))
    assert stood[0] - t < 0.5
    qtbot.wait(300)
    assert not any(walking(p) for p in fake.since(stood[0]))
    # the study noticed: the run stops and is redone later
    qtbot.waitUntil(lambda: c.study.state != "running", timeout=3000)


def _silence_the_headsets(qtbot, rig, seconds: float) -> tuple[float, float]:
    """Start a cued calibration run, wait for a cued walk, then freeze the simulated headsets'
    process (SIGSTOP: a starved PC; the streams stay open) for ``seconds``. The freeze's start and end."""
    c, fake = rig.c, rig.fake
    to_phase(c, "calibration")
    c.begin()
    qtbot.waitUntil(lambda: c.study.state == "running", timeout=10000)
    qtbot.waitUntil(lambda: walking(fake.last()), timeout=15000)
    t = time.monotonic()
    os.kill(rig.sim.pid, signal.SIGSTOP)
    try:
        qtbot.waitUntil(lambda: any(not walking(p) for p in fake.since(t)), timeout=3000)
        qtbot.wait(int(seconds * 1000 - (time.monotonic() - t) * 1000))
    finally:
        os.kill(rig.sim.pid, signal.SIGCONT)
    return t, time.monotonic()


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="SIGSTOP freezes a process on POSIX only")
def test_a_headset_silent_for_a_moment_stands_the_robot_and_the_cued_run_goes_on_with_every_sample(qtbot, rig):
    c, fake = rig.c, rig.fake
    messages = []
    c.message.connect(messages.append)
    t, t_back = _silence_the_headsets(qtbot, rig, 0.8)
    stood = next(p for p in fake.since(t) if not walking(p))
    assert stood[0] - t < 0.6  # 0.3 s of silence, then the next tick
    # and stands while silent, a new cue's command included (2 s cues: one may start meanwhile)
    assert not any(walking(p) for p in fake.since(stood[0]) if p[0] < t_back)
    assert any("no samples for" in m and "the robot stands and the run goes on" in m for m in messages), messages
    # the samples arrive late, none is lost: the run completes with a whole recording
    qtbot.waitUntil(lambda: c.study.state != "running", timeout=30000)
    (run,) = c.store.runs()
    assert run["status"] == "complete", dict(run)
    c.wait_for_recordings(10.0)
    rec = rig.live.db.recording(run["recording_id"])
    assert rec["status"] == "complete" and rec["n_gaps"] == 0 and rec["gap_samples"] == 0, dict(rec)


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="SIGSTOP freezes a process on POSIX only")
def test_a_headset_silent_for_long_stops_the_cued_run_and_it_is_redone(qtbot, rig):
    c, fake = rig.c, rig.fake
    t, _ = _silence_the_headsets(qtbot, rig, 2.5)
    qtbot.waitUntil(lambda: c.study.state != "running", timeout=5000)
    (run,) = c.store.runs()
    assert run["status"] == "incomplete" and "EEG stream lost" in run["note"] and "silent" in run["note"], dict(run)
    stood = next(p for p in fake.since(t) if not walking(p))
    assert not any(walking(p) for p in fake.since(stood[0]))  # it stood and nothing walked it on


@pytest.mark.parametrize("rig", ["K"], indirect=True)
def test_closing_the_app_during_a_robot_run_stands_the_robot_and_the_commands_stop(qtbot, rig):
    c, fake = rig.c, rig.fake
    to_robot_phase(c)
    c.begin()
    qtbot.waitUntil(lambda: c.study.state == "running", timeout=MODEL_START_MS)
    qtbot.waitUntil(lambda: walking(fake.last()), timeout=5000)
    t = time.monotonic()
    rig.win.close()  # the researcher closes the window (the study controller closes with it)
    rig.streamer.close()
    rig.robot.close()
    after = fake.since(t)
    assert after and not walking(after[-1])
    first_stand = next(p for p in after if not walking(p))
    assert first_stand[0] - t < 0.1
    time.sleep(0.3)
    n = len(fake.since(t))
    time.sleep(0.3)
    assert len(fake.since(t)) == n  # no command stream left: the robot's own timeout holds it


def test_a_corrupted_model_file_is_refused_with_a_message_and_no_run_starts(qtbot, rig):
    c = rig.c
    path = rig.live.data_dir / rig.live.db.model(rig.model_id)["path"]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    to_robot_phase(c)
    messages = []
    c.message.connect(messages.append)
    c.begin()
    assert c.study.state == "ready"
    assert any(f"model {rig.model_id} cannot be used" in m and "robot run not started" in m for m in messages), messages
    assert not rig.c.robot_control.worker.armed
    assert not any(walking(p) for p in rig.fake.since(0))
