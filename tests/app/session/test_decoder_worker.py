"""The decoder worker driving a (fake) Go1 on 127.0.0.1: live EEG written into the ring buffer at
250 Hz in real time, one decision per second on the sample clock, the command on the socket; and
the faults that must make the robot stand within 0.5 s (a gap, the EEG stopping, the model
raising, the model hanging)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import torch

from app.session.decoder_worker import DecoderWorker, RunPlan
from decoder.online import CommandPolicy, CueSpan, OnlineDecoder, grid_end
from drivers.eeg import unicorn
from drivers.eeg.ringbuffer import RingBuffer
from drivers.robot.go1 import MODE_WALK, Go1Robot
from drivers.robot.streamer import CommandStreamer
from protocols.markers import CLASSES
from tests.fakes.go1 import FakeGo1

pytestmark = pytest.mark.timeout(60)

MAPPING = {"R": "yaw_left", "L": "yaw_right", "K": "forward", "N": "stand"}
LEVEL = {c: 20.0 * i for i, c in enumerate(CLASSES)}  # channel C3's offset while a class is "imagined"


class LevelModel(torch.nn.Module):
    """A real torch classifier of the test signal: the class whose level is nearest to the mean
    of C3 over the window's last second. ``fail`` makes it raise, ``hang`` makes it sleep."""

    def __init__(self):
        super().__init__()
        self.levels = torch.tensor([LEVEL[c] for c in CLASSES])
        self.fail = threading.Event()
        self.hang = threading.Event()

    def forward(self, x):
        if self.fail.is_set():
            raise RuntimeError("injected failure")
        if self.hang.is_set():
            time.sleep(3.0)
        m = x[:, 0, -250:].mean(dim=1, keepdim=True)
        return -((m - self.levels) ** 2) / 50.0


class LiveEEG:
    """Writes 16 channels into a ring buffer in real time (10 samples every 40 ms); C3 carries the
    level of the cue at each sample. ``gap()`` writes NaN, ``stop()`` stops writing."""

    def __init__(self, buffer: RingBuffer, cues: list[CueSpan]):
        self.buffer = buffer
        self.cues = cues
        self.rng = np.random.default_rng(0)
        self._stop = threading.Event()
        self._gap = 0
        self.t_gap = self.t_stop = None
        self._thread = threading.Thread(target=self._run, daemon=True)

    def level(self, i: int) -> float:
        for c in self.cues:
            if c.start <= i < c.stop:
                return LEVEL[c.cls]
        return LEVEL["N"]

    def start(self):
        self._thread.start()
        return self

    def _run(self):
        t0 = time.monotonic()
        n = 0
        while not self._stop.is_set():
            due = int((time.monotonic() - t0) * 250)
            if due - n >= 10:
                block = self.rng.normal(0, 5, (10, 16)).astype(np.float32)
                block[:, 0] += [self.level(i) for i in range(n, n + 10)]
                if self._gap > 0:
                    block[:] = np.nan
                    self._gap -= 10
                self.buffer.write(n, block)
                n += 10
            time.sleep(0.004)

    def gap(self, samples: int):
        self.t_gap = time.monotonic()
        self._gap = samples

    def stop(self):
        self.t_stop = time.monotonic()
        self._stop.set()
        self._thread.join(1.0)


@pytest.fixture
def rig():
    fake = FakeGo1()
    robot = Go1Robot("127.0.0.1", fake.port, local_host="127.0.0.1", local_port=0, standup_time=0.0)
    streamer = CommandStreamer(robot)
    beat = threading.Event()

    def heartbeat():  # the GUI thread's heartbeat, from a test thread
        while not beat.wait(0.05):
            streamer.heartbeat()

    threading.Thread(target=heartbeat, daemon=True).start()
    buffer = RingBuffer(250 * 60, 16)
    model = LevelModel()
    results, errors, safety = [], [], []
    worker = DecoderWorker(
        buffer,
        streamer,
        CommandPolicy(MAPPING, list(CLASSES)),
        channel_names=unicorn.CHANNEL_NAMES,
        on_result=results.append,
        on_error=errors.append,
        on_safety=safety.append,
    )
    worker.set_decoder(OnlineDecoder(model, CLASSES, unicorn.CHANNEL_NAMES))
    rig = type(
        "Rig",
        (),
        dict(
            fake=fake,
            robot=robot,
            streamer=streamer,
            buffer=buffer,
            model=model,
            results=results,
            errors=errors,
            safety=safety,
            worker=worker,
        ),
    )
    yield rig
    worker.close()
    beat.set()
    streamer.close()
    robot.close()
    fake.close()


def plan_of(classes, start=1750, cue=500):
    """Cues of ``cue`` samples each from sample ``start`` (the test's runs are short; a fault is
    injected well before the run's last window, whose command is never sent)."""
    cues = [CueSpan(start + i * cue, start + (i + 1) * cue, c) for i, c in enumerate(classes)]
    return RunPlan(anchor=start, n_windows=len(classes) * cue // 250, cues=cues), cues


def walking(packet) -> bool:
    return packet[1] == MODE_WALK and (abs(packet[3]) > 0 or abs(packet[5]) > 0)


def stood_after(fake, t0: float) -> float | None:
    """Seconds from ``t0`` to the first packet after it that is not a walking command."""
    for p in fake.since(t0):
        if not walking(p):
            return p[0] - t0
    return None


def arrived_after(fake, t0: float, timeout: float = 2.0) -> bool:
    """Wait until the fake Go1 has received a packet stamped after ``t0`` (so every packet sent
    before ``t0`` has been decoded: one socket, in order)."""
    return wait_until(lambda: bool(fake.since(t0)), timeout)


def wait_until(cond, timeout):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def test_one_decision_per_second_follows_the_eeg_and_reaches_the_robot(rig):
    plan, cues = plan_of(["K", "R", "N", "L"])
    eeg = LiveEEG(rig.buffer, cues).start()
    rig.worker.arm(plan)
    assert wait_until(lambda: len(rig.results) == plan.n_windows, 20), len(rig.results)
    eeg.stop()
    res = rig.results
    assert arrived_after(rig.fake, res[-1].t_sent)
    # one window per 250 samples on the run's grid, each decided once, in order
    assert [r.decision.end for r in res] == [grid_end(plan.anchor, k) for k in range(plan.n_windows)]
    # spaced by a second of wall-clock time (the sample clock in real time)
    gaps = np.diff([r.t_sent for r in res])
    assert np.all(np.abs(gaps - 1.0) < 0.25), gaps
    # every scored window is decoded as its cue (the signal is unambiguous), the first of each is not scored
    assert [r.scored for r in res] == [False, True] * 4
    assert all(r.decision.cls == r.cued for r in res if r.scored)

    # the Go1 got the mapped command: walking forward during K, turning left (+yaw) during R, ...
    def carries(p, want):
        if want == "forward":
            return p[1] == MODE_WALK and p[3] > 0.1 and p[5] == 0
        if want == "yaw_left":
            return p[1] == MODE_WALK and p[3] == 0 and p[5] > 0.1
        if want == "yaw_right":
            return p[1] == MODE_WALK and p[3] == 0 and p[5] < -0.1
        return not walking(p)

    for r, nxt in zip(res, res[1:]):
        want = MAPPING[r.decision.cls]
        # within 50 ms of the decision the Go1 has the command, and it keeps getting it until the next
        # window is ready (t_sent is stamped after the send, so on a loaded machine the next command's
        # first packet can arrive more than 10 ms before it; it is never sent before the window's t_ready)
        packets = [p for p in rig.fake.since(r.t_sent - 0.01) if p[0] < nxt.decision.t_ready]
        assert packets and packets[0][0] < r.t_sent + 0.05
        first = next(i for i, p in enumerate(packets) if carries(p, want))
        assert packets[first][0] < r.t_sent + 0.05
        assert all(carries(p, want) for p in packets[first:]), want
        assert len(packets) > 30  # the driver's 50 Hz
    latencies = [r.latency_s for r in res]
    assert (
        len(latencies) == plan.n_windows and max(latencies) < 0.2
    )  # loose here; benchmarks/online_latency.py measures


def test_a_gap_in_the_eeg_stands_the_robot_within_half_a_second(rig):
    plan, cues = plan_of(["K"] * 16, cue=250)
    eeg = LiveEEG(rig.buffer, cues).start()
    rig.worker.arm(plan)
    assert wait_until(
        lambda: (
            rig.results and rig.results[-1].decision.cls == "K" and rig.results[-1].decision.end > plan.anchor + 500
        ),
        20,
    )
    assert wait_until(lambda: walking(rig.fake.last()), 2)
    eeg.gap(250)
    assert wait_until(lambda: stood_after(rig.fake, eeg.t_gap) is not None, 2)
    assert stood_after(rig.fake, eeg.t_gap) < 0.5
    assert any("gap" in s for s in rig.safety)
    # the next window holds the gap: no decision, never a guess
    assert wait_until(lambda: any(r.decision.cls is None for r in rig.results), 3)
    nd = next(r for r in rig.results if r.decision.cls is None)
    assert "missing samples" in nd.decision.reason and nd.command == "stand"
    eeg.stop()


def test_the_eeg_stopping_stands_the_robot_within_half_a_second(rig):
    plan, cues = plan_of(["K"] * 16, cue=250)
    eeg = LiveEEG(rig.buffer, cues).start()
    rig.worker.arm(plan)
    assert wait_until(lambda: rig.results and rig.results[-1].decision.cls == "K", 20)
    time.sleep(0.3)
    eeg.stop()
    assert wait_until(lambda: stood_after(rig.fake, eeg.t_stop) is not None, 2)
    assert stood_after(rig.fake, eeg.t_stop) < 0.5
    assert any("no EEG" in s for s in rig.safety)


def test_a_decoder_exception_stands_the_robot_and_says_so(rig):
    plan, cues = plan_of(["K"] * 16, cue=250)
    eeg = LiveEEG(rig.buffer, cues).start()
    rig.worker.arm(plan)
    assert wait_until(lambda: rig.results and rig.results[-1].decision.cls == "K", 20)
    assert wait_until(lambda: walking(rig.fake.last()), 2)
    n = len(rig.results)
    rig.model.fail.set()
    t_fail = time.monotonic()
    assert wait_until(lambda: len(rig.results) > n and rig.results[-1].decision.cls is None, 3)
    bad = rig.results[-1]
    assert bad.command == "stand" and "injected failure" in bad.decision.reason
    assert rig.errors and "RuntimeError: injected failure" in rig.errors[0]
    # within 0.5 s of the failing window's decision time (at most 1 s after the failure); the
    # stand was handed to the streamer before the result: wait for it to reach the Go1
    assert wait_until(lambda: stood_after(rig.fake, t_fail) is not None, 2)
    t_stand = stood_after(rig.fake, t_fail)
    assert t_stand is not None and t_stand < bad.t_sent - t_fail + 0.5
    eeg.stop()


def test_a_hanging_decoder_stands_the_robot_within_half_a_second_of_its_missed_decision(rig):
    plan, cues = plan_of(["K"] * 12, cue=250)
    eeg = LiveEEG(rig.buffer, cues).start()
    rig.worker.arm(plan)
    assert wait_until(lambda: rig.results and rig.results[-1].decision.cls == "K", 20)
    rig.model.hang.set()  # the next decision hangs for 3 s
    last = rig.results[-1]
    due = last.t_sent + 1.0  # the next decision, which never comes in time
    assert wait_until(lambda: stood_after(rig.fake, due) is not None, 3)
    # the stand reaches the Go1 within 0.5 s of the missed decision
    first_stand = stood_after(rig.fake, last.t_sent + 0.05) + last.t_sent + 0.05
    assert first_stand - due < 0.5
    assert rig.streamer.expired >= 1
    rig.model.hang.clear()
    eeg.stop()


def test_disarmed_the_worker_sends_nothing():
    sent = []

    class Sink:
        def command(self, command, source, hold=None):
            sent.append((command, source))

    buffer = RingBuffer(250 * 30, 16)
    worker = DecoderWorker(buffer, Sink(), CommandPolicy(MAPPING, list(CLASSES)))
    worker.set_decoder(OnlineDecoder(LevelModel(), CLASSES, unicorn.CHANNEL_NAMES))
    plan, cues = plan_of(["K"], start=1750, cue=250)
    buffer.write(0, np.random.default_rng(1).normal(0, 5, (1750, 16)).astype(np.float32))
    worker.arm(plan)
    worker.disarm()
    buffer.write(1750, np.random.default_rng(2).normal(0, 5, (500, 16)).astype(np.float32))
    time.sleep(0.3)
    worker.close()
    assert sent == []


def test_the_views_are_held_from_just_before_each_window_until_its_command_is_sent(rig):
    """decision_due (the study window holds its redraws while it says so): from 30 ms before the
    window's last sample until the decision, never for more than 0.1 s after that sample."""
    plan, _ = plan_of(["K", "R"])
    written = [0]

    def write_to(end):
        n = end - written[0]
        rig.buffer.write(written[0], np.zeros((n, 16), np.float32))
        written[0] = end

    due = lambda: rig.worker.decision_due(0.03, 0.1)  # noqa: E731
    write_to(plan.anchor)
    assert not due()  # not armed
    rig.worker.arm(plan)
    first = grid_end(plan.anchor, 0)
    write_to(first - 20)  # 80 ms before the first window is whole
    assert not due()
    write_to(first - 5)  # 20 ms before
    assert due()
    write_to(first + 10)
    assert wait_until(lambda: len(rig.results) == 1, 5)
    assert not due()  # decided: the next window is a second away
    write_to(grid_end(plan.anchor, 1) - 5)
    assert due()
    rig.model.hang.set()  # the decoder is slow: the views are held 0.1 s after the sample at most
    write_to(grid_end(plan.anchor, 1) + 30)  # 120 ms after the window's last sample
    assert not due()
    rig.worker.disarm()
    assert not due()
