"""The decoder worker: a thread that decodes the live EEG once per second during robot runs and
sends the decoded command to the robot, never on the GUI thread.

While a run is armed (:meth:`DecoderWorker.arm`) the worker waits on the ring buffer for the
last sample of the next window on the run's grid (:func:`decoder.online.grid_end`: one window
ending every 250 samples, anchored at the run's first cue onset), takes the window's 1750
high-passed samples, decodes them (:class:`decoder.online.OnlineDecoder`), maps the class to a
command (:class:`decoder.online.CommandPolicy`) and sends it through the sink *from this thread*
(so the GUI's painting adds nothing to the command's latency), with a ``hold`` that runs out
shortly after the next decision is due. Then it hands an :class:`OnlineResult` to
``on_result`` (called in this thread; the Qt side re-emits it as a queued signal).

Safety, in this thread (the controller adds the study-level checks on the GUI thread):

* a window with a gap, a flat or a wild electrode is no decision: stand (``"safety"``);
* the model raising is no decision: stand, and ``on_error`` is told (the decoder process
  late, starting or restarting: :class:`decoder.inference_process.InferenceError`);
* no new sample for ``stale_s`` (0.25 s), or a missing sample among the newest ones, while the
  robot is moving: stand at once, without waiting for the next window;
* this thread stalling (a model that hangs): the sink's ``hold`` runs out and the command
  streamer stands the robot by itself.

The run's last window ends with its last cue, i.e. with the run, so its decision comes when the
robot is to stand: it is decoded, stored and scored but its command is never sent (also when its
last sample happens to arrive a few ms before the run's end). :meth:`DecoderWorker.finish` lets
the worker decode the windows still due after the run ended (for up to ``drain_s``).

Falling behind (a machine too busy to decode in a second) skips to the newest grid point; the
skipped windows are counted, never decoded late.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from decoder.inference_process import InferenceError
from decoder.online import STEP, WINDOW, CommandPolicy, CueSpan, Decision, OnlineDecoder, grid_end, label_window
from drivers.eeg.unicorn import SFREQ
from protocols.commands import RobotCommand

log = logging.getLogger(__name__)

#: a decoded command holds this long after it was sent (the next one is due after 1 s)
HOLD_S = 1.25
#: stand when no sample arrived for this long
STALE_S = 0.25


@dataclass
class RunPlan:
    """One robot run as the worker sees it. ``anchor``: sample index of its first cue onset on
    the merged grid; ``n_windows``: decisions in the run; ``cues``: the cue spans (samples)."""

    anchor: int
    n_windows: int
    cues: list[CueSpan]
    context: dict = field(default_factory=dict)  #: passed back with every result (run key, ids)


@dataclass(frozen=True)
class OnlineResult:
    plan: RunPlan
    k: int  #: window number in the run
    decision: Decision
    command: RobotCommand
    followed: str | None  #: the class the command follows (None: no decision)
    cued: str | None
    scored: bool
    t_sent: float  #: time.monotonic() after the command went to the sink
    sent: bool = True  #: False for a window decoded after its run ended (the robot stood)

    @property
    def latency_s(self) -> float:
        """Last sample in the buffer -> command handed to the robot link."""
        return self.t_sent - self.decision.t_ready


class DecoderWorker:
    def __init__(
        self,
        buffer,
        sink,
        policy: CommandPolicy,
        *,
        cols=slice(None),
        channel_names=None,
        on_result=None,
        on_error=None,
        on_safety=None,
        hold_s: float = HOLD_S,
        stale_s: float = STALE_S,
    ):
        self.buffer = buffer
        self.cols = cols
        self.sink = sink
        self.policy = policy
        self.channel_names = channel_names
        self.on_result = on_result
        self.on_error = on_error
        self.on_safety = on_safety
        self.hold_s = hold_s
        self.stale_s = stale_s
        self.decoder: OnlineDecoder | None = None
        self._lock = threading.Lock()
        self._plan: RunPlan | None = None
        self._k = 0
        self._moving = False  # the last command sent was not stand
        self._draining = False
        self._drain_until = 0.0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.skipped = 0
        self.decisions = 0
        self.errors = 0
        self.safety_stands = 0
        self._thread = threading.Thread(target=self._run, name="decoder", daemon=True)
        self._thread.start()

    # ---- control (any thread) -------------------------------------------------------------
    def set_decoder(self, decoder: OnlineDecoder | None) -> None:
        with self._lock:
            self.decoder = decoder

    def arm(self, plan: RunPlan) -> None:
        """Decode ``plan``'s windows from its first on (the robot follows the decoder)."""
        with self._lock:
            if self.decoder is None:
                raise RuntimeError("no decoder model is loaded")
            self._plan, self._k = plan, 0
            self._draining = False
            self.policy.reset()
        self._wake.set()

    def disarm(self) -> None:
        """Stop decoding (the caller makes the robot stand)."""
        with self._lock:
            self._plan = None
            self._moving = False
            self._draining = False

    def finish(self, drain_s: float = 1.0) -> None:
        """The run is over: decode its remaining windows (within ``drain_s``) but send nothing."""
        with self._lock:
            if self._plan is None:
                return
            self._draining, self._drain_until = True, time.monotonic() + drain_s
            self._moving = False

    @property
    def armed(self) -> bool:
        return self._plan is not None

    def decision_due(self, before_s: float, late_s: float) -> bool:
        """True from ``before_s`` before the next window's last sample arrives until its command is
        sent, for at most ``late_s`` after that sample (a slow decoder never holds the views
        longer): the GUI holds its redraws meanwhile, so the decision does not wait for a paint."""
        with self._lock:
            plan, k, draining = self._plan, self._k, self._draining
        if plan is None or draining or k >= plan.n_windows:
            return False
        ahead = (grid_end(plan.anchor, k) - self.buffer.end) / SFREQ  # seconds until the window is whole
        return -late_s < ahead < before_s

    def close(self) -> None:
        self.disarm()
        self._stop.set()
        self._wake.set()
        self._thread.join(2.0)

    # ---- the thread -------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                plan, k, decoder = self._plan, self._k, self.decoder
            if plan is None or decoder is None:
                self._wake.wait(0.05)
                self._wake.clear()
                continue
            if k >= plan.n_windows or (self._draining and time.monotonic() > self._drain_until):
                with self._lock:
                    if self._plan is plan:
                        self._plan, self._draining = None, False
                continue
            end = grid_end(plan.anchor, k)
            if not self.buffer.wait_for(end - 1, 0.02):
                self._guard(plan)
                continue
            behind = (self.buffer.end - end) // STEP
            if behind >= 1:  # too late for this window: decide on the newest one instead
                k += int(behind)
                end = grid_end(plan.anchor, k)
                self.skipped += int(behind)
                if k >= plan.n_windows:
                    continue
            self._decide(plan, k, end, decoder)

    def _decide(self, plan: RunPlan, k: int, end: int, decoder: OnlineDecoder) -> None:
        t_ready = self.buffer.written_at(end - 1)
        try:
            window = self.buffer.get(end - WINDOW, end, self.cols)
        except IndexError as e:
            decision = Decision(end, None, None, f"window not in the buffer ({e})", t_ready, time.monotonic())
        else:
            try:
                decision = decoder.decide(window, end, t_ready)
            except Exception as e:  # the robot stands; the researcher is told
                if isinstance(e, InferenceError):  # the decoder process is slow, starting or restarting
                    log.warning("no decision for the window ending at %d: %s", end, e)
                else:
                    log.exception("decoder failed")
                self.errors += 1
                decision = Decision(
                    end, None, None, f"decoder error: {type(e).__name__}: {e}", t_ready, time.monotonic()
                )
                if self.on_error:
                    self.on_error(decision.reason)
        with self._lock:
            if self._plan is not plan:  # disarmed meanwhile: the run is over, send nothing
                return
            command, followed = self.policy(decision)
            sent = not self._draining and k + 1 < plan.n_windows
            if not sent:  # the run's last window, or after the run: stored, not sent
                command = RobotCommand.STAND
            else:
                self.sink.command(command, "decoder" if decision.cls is not None else "safety", hold=self.hold_s)
                self._moving = command is not RobotCommand.STAND
            t_sent = time.monotonic()
            self._k = k + 1
        self.decisions += 1
        cued, scored = label_window(end, plan.cues)
        if self.on_result:
            self.on_result(OnlineResult(plan, k, decision, command, followed, cued, scored, t_sent, sent))

    def _guard(self, plan: RunPlan) -> None:
        """Between windows: stand at once when the EEG stops or has a gap."""
        if not self._moving or self._draining:
            return
        now = time.monotonic()
        reason = None
        if now - self.buffer.last_write > self.stale_s:
            reason = f"no EEG for {now - self.buffer.last_write:.2f} s"
        else:
            tail, _ = self.buffer.latest(25, self.cols)
            if len(tail) and not np.isfinite(tail).all():
                reason = "a gap in the EEG"
        if reason is None:
            return
        with self._lock:
            if self._plan is not plan or not self._moving:
                return
            self.sink.command(RobotCommand.STAND, "safety")
            self._moving = False
        self.safety_stands += 1
        if self.on_safety:
            self.on_safety(reason)
