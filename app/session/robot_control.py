"""Online control on the GUI thread's side: the day's model, the decoder worker, every decision
stored, the run's live accuracy, the emergency stop.

:class:`RobotControl` is owned by the :class:`~app.session.controller.StudyController`. It loads
the model robot runs use (:func:`app.training.job.choose_model`; checked here, then served by a
:class:`decoder.inference_process.InferenceProcess` that starts in the background, :attr:`RobotControl.ready`
once it is; nothing here ever waits on that process for more than a moment), arms the
:class:`~app.session.decoder_worker.DecoderWorker` for each robot run with the run's decision grid
(anchored at its first cue onset on the merged sample grid) and disarms it when the run ends.
The worker's results arrive here as queued Qt signals: each decision becomes a ``decisions`` row
(time, window end sample, probabilities, class, cued class, command, latency), updates the run's
live accuracy and is re-emitted for the views. A finished run's robot-control accuracy (the
paper's metric over its scored decisions) is stored on its ``runs`` row.

Emergency stop: :meth:`emergency_stop` goes straight to the robot (not through the command
streamer's queue), latches until :meth:`rearm`, and makes the controller abort a running run.
"""

from __future__ import annotations

import logging
import time

from PySide6 import QtCore

from app.session.decoder_worker import DecoderWorker, OnlineResult, RunPlan
from app.storage.db import now_iso
from decoder.live_scores import LiveScore
from decoder.online import STEP, CommandPolicy, CueSpan, OnlineDecoder
from drivers.eeg import unicorn
from drivers.eeg.acquisition import FILTERED
from protocols.commands import RobotCommand
from protocols.markers import CLASSES

log = logging.getLogger(__name__)


class RobotControl(QtCore.QObject):
    decided = QtCore.Signal(object)  #: an OnlineResult (GUI thread)
    run_started = QtCore.Signal(str, float, object)  #: title, duration (s), [(onset s, offset s, cls)]
    run_scored = QtCore.Signal(object)  #: {"label", "accuracy", "run_id", ...} when a robot run ends
    message = QtCore.Signal(str)
    _result = QtCore.Signal(object)
    _error = QtCore.Signal(str)
    _safety = QtCore.Signal(str)

    def __init__(
        self,
        live,
        sink,
        store,
        protocol,
        participant: str,
        day_index: int,
        robot=None,
        max_abs_uv: float | None = None,
        smoothing: float = 0.0,
        parent=None,
    ):
        super().__init__(parent)
        self.live = live
        self.sink = sink
        self.store = store
        self.protocol = protocol
        self.code = participant
        self.day_index = day_index
        self.robot = robot
        self.max_abs_uv = max_abs_uv
        self.classes = list(CLASSES)  # the model files' class order (load_model checks it)
        self.policy = CommandPolicy(dict(protocol.mapping), self.classes, smoothing=smoothing)
        self.model_row: dict | None = None
        self.run_context: dict | None = None
        self.estopped = False
        self._backend = None  # the decoder process
        self.safety_events: list[str] = []  #: why the worker stood the robot between windows
        self._pending: list[dict] = []  # completed runs whose last window is still being decoded
        self.latencies: list[float] = []
        self.last_result_t = None
        self._errors_this_run = 0
        self.worker = DecoderWorker(
            live.acq.buffer,
            sink,
            self.policy,
            cols=FILTERED,
            channel_names=unicorn.CHANNEL_NAMES,
            on_result=self._result.emit,
            on_error=self._error.emit,
            on_safety=self._safety.emit,
        )
        self._result.connect(self._on_result)
        self._error.connect(self._on_error)
        self._safety.connect(self._on_safety)

    # ---- the model ----------------------------------------------------------------------
    def load_model(self, session_model_id: int | None = None) -> str | None:
        """Choose and check the model robot runs use and start its decoder process; returns an
        error message, or None. Never waits for the process: it starts in the background
        (importing torch takes seconds) and every window is no decision until it is
        :attr:`ready`; the controller begins a robot run only once it is. A process that could
        not load the model makes the next call return why (and the one after start afresh)."""
        from app.training.job import choose_model, load_registered
        from decoder.model_files import ModelFileError

        db = self.live.db
        row = (
            db.model(session_model_id)
            if session_model_id is not None
            else choose_model(db, self.code, self.day_index, self.store.session_id)
        )
        if row is None:
            return (
                f"no decoder model for {self.code}: train one (the training phase, or mi-teleop train) "
                "before robot runs"
            )
        if self.model_row is not None and self.model_row["id"] == row["id"]:
            if self._backend is not None and self._backend.error:  # the decoder process could not load it
                self.model_row = None
                return f"model {row['id']} cannot be used: {self._backend.error}"
            return None
        from app.paths import stored_path
        from decoder.inference_process import InferenceProcess

        try:  # every check in this process first (hash, montage, rate, classes), for a clear message at once
            load_registered(db, self.live.data_dir, row)
        except (ModelFileError, OSError) as e:
            return f"model {row['id']} cannot be used: {e}"
        # the model runs in its own process: no Python thread here can delay its inference
        backend = InferenceProcess(
            stored_path(self.live.data_dir, row["path"]),
            expected_sha256=row["sha256"],
            channel_names=unicorn.CHANNEL_NAMES,
        )
        old, self._backend = self._backend, backend
        decoder = OnlineDecoder(
            backend, self.classes, unicorn.CHANNEL_NAMES, **({"max_abs_uv": self.max_abs_uv} if self.max_abs_uv else {})
        )
        self.worker.set_decoder(decoder)
        if old is not None:
            old.close()  # kills it at once, also when it hangs
        self.model_row = row
        self.message.emit(f"robot runs use model {row['id']} ({row['kind']}, {', '.join(row['participants'])})")
        return None

    @property
    def ready(self) -> bool:
        """The model of :meth:`load_model` is loaded in a running decoder process (never waits)."""
        return self.model_row is not None and self._backend is not None and self._backend.ready

    # ---- runs ---------------------------------------------------------------------------
    def start_run(self, planned, run_row: dict | None, recording, t0: float) -> None:
        """Arm the decoder for a robot run whose schedule starts at LSL time ``t0``."""
        acq = self.live.acq
        cues = planned.schedule.cues
        anchor = acq.slot_at(t0 + cues[0].onset)
        sf = acq.sfreq
        spans = [
            CueSpan(
                anchor + int(round((c.onset - cues[0].onset) * sf)),
                anchor + int(round((c.onset - cues[0].onset + c.duration) * sf)),
                c.cls,
            )
            for c in cues
        ]
        n_windows = (spans[-1].stop - anchor) // STEP
        self.run_context = {
            "run_id": run_row["id"] if run_row else None,
            "recording_id": getattr(recording, "recording_id", None),
            "first_slot": None,
            "recording": recording,
            "label": f"session {planned.block + 1} run {planned.run + 1}",
            "ordinal": planned.ordinal,
            "block": planned.block,
            "t_first_cue": float(cues[0].onset),
            "score": LiveScore(),
        }
        self._errors_this_run = 0
        self.last_result_t = time.monotonic()
        self.worker.arm(RunPlan(anchor, n_windows, spans, context=self.run_context))
        self.run_started.emit(
            f"robot run {planned.ordinal + 1} (session {planned.block + 1}, run {planned.run + 1})",
            float(planned.schedule.duration),
            [(c.onset, c.onset + c.duration, c.cls) for c in cues],
        )

    def end_run(self, completed: bool) -> None:
        """The run is over: the robot stands. A completed run's last window (its last sample
        arrives just after the run ends) is still decoded and stored, then the run is scored
        (:meth:`_score_run`); an aborted run's decoding stops at once."""
        ctx = self.run_context
        if ctx is None:
            self.worker.disarm()
            return
        if completed:
            ctx["completed"] = True
            self._pending.append(ctx)
            self.worker.finish()
            QtCore.QTimer.singleShot(1500, lambda: self._score_run(ctx))  # if the last window never came
        else:
            self.worker.disarm()
            self._score_run(ctx)

    def _score_run(self, ctx: dict) -> dict | None:
        if ctx.get("scored_done"):
            return None
        ctx["scored_done"] = True
        if ctx in self._pending:
            self._pending.remove(ctx)
        if self.run_context is ctx:
            self.run_context = None
        completed = bool(ctx.get("completed"))
        acc, n_scored, n_correct, n_none = ctx["score"].result()
        out = {
            **{k: v for k, v in ctx.items() if k not in ("recording", "score")},
            "accuracy": acc,
            "n_scored": n_scored,
            "n_correct": n_correct,
            "n_none": n_none,
            "completed": completed,
        }
        if ctx["run_id"] is not None:
            self.live.db.update_run(
                ctx["run_id"], robot_accuracy=acc, model_id=self.model_row["id"] if self.model_row else None
            )
        if completed:
            self.run_scored.emit(out)
        return out

    def _on_result(self, r: OnlineResult) -> None:
        ctx = r.plan.context
        rec = ctx.get("recording")
        first = getattr(rec, "first_slot", None)
        d = r.decision
        row = {
            "session_id": self.store.session_id,
            "run_id": ctx.get("run_id"),
            "recording_id": ctx.get("recording_id"),
            "model_id": self.model_row["id"] if self.model_row else None,
            "k": r.k,
            "end_sample": d.end,
            "rec_end_sample": d.end - first if first is not None else None,
            "wall_time": now_iso(),
            "cued": r.cued,
            "scored": int(r.scored),
            "cls": d.cls,
            "probs": list(d.probs) if d.probs else None,
            "command": r.command.value,
            "source": ("decoder" if d.cls is not None else "safety") if r.sent else "after_run",
            "reason": d.reason,
            "latency_ms": r.latency_s * 1e3,
            "compute_ms": d.compute_s * 1e3,
        }
        try:
            self.live.db.add_decisions([row])
        except Exception as e:  # a full disk must not stop the robot standing: say so, go on
            log.exception("storing a decision failed")
            self.message.emit(f"a decision could not be stored: {e}")
        if r.cued is not None and not ctx.get("scored_done"):
            ctx["score"].add(r.cued, d.cls, r.scored)
        if ctx is self.run_context:
            if r.sent:
                self.latencies.append(r.latency_s)
            self.last_result_t = time.monotonic()
        self.decided.emit(r)
        if ctx.get("completed") and r.k + 1 >= r.plan.n_windows:  # the run's last window: score it now
            self._score_run(ctx)

    def _on_error(self, text: str) -> None:
        self._errors_this_run += 1
        if self._errors_this_run == 1:
            self.message.emit(f"{text}; the robot stands (further errors in this run are only logged)")

    def _on_safety(self, reason: str) -> None:
        self.safety_events.append(reason)
        self.message.emit(f"robot stopped: {reason}")

    def stalled(self, after_s: float = 2.0) -> bool:
        """A robot run is armed and no decision arrived for ``after_s``."""
        return self.worker.armed and self.last_result_t is not None and time.monotonic() - self.last_result_t > after_s

    # ---- emergency stop -----------------------------------------------------------------
    def emergency_stop(self) -> None:
        self.estopped = True
        self.worker.disarm()
        if self.robot is not None:
            self.robot.emergency_stop()
        self.sink.command(RobotCommand.STAND, "safety")

    def rearm(self) -> None:
        if self.robot is not None:
            self.robot.rearm()
        self.estopped = False

    def close(self) -> None:
        """Stop decoding; a finished run still waiting for its last window gets it (<= 1.5 s, the
        event loop running); the decoder process is killed at once, also when it hangs."""
        t_end = time.monotonic() + 1.5
        while self._pending and time.monotonic() < t_end:
            QtCore.QCoreApplication.processEvents(QtCore.QEventLoop.ProcessEventsFlag.AllEvents, 20)
            time.sleep(0.01)
        for ctx in list(self._pending):
            self._score_run(ctx)
        self.worker.disarm()
        if self._backend is not None:  # first: a window waiting for its answer ends at once
            self._backend.close()
            self._backend = None
        self.worker.close()
