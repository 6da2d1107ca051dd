"""The study's training phase in the background: a :class:`TrainingJob` on a worker thread.

The worker thread runs at a lower OS priority than the GUI thread (:func:`lower_thread_priority`) and
never touches a widget: progress, status lines and the result reach the
GUI thread through queued Qt signals. Cancelling sets an event the training loop checks
between batches; a cancelled pre-training keeps its checkpoint and resumes next time.
"""

from __future__ import annotations

import logging
import os
import sys
import threading

from PySide6 import QtCore

from app.training.job import TrainingJob, TrainingJobError, TrainRequest

log = logging.getLogger(__name__)


def training_threads() -> int:
    """Torch threads for training beside a live session: all cores but one, which stays for the
    GUI, acquisition and cue timing. On this shared 2-core machine torch's 2 threads slowed a
    training step up to 10x when another process was busy (benchmarks/decoder_speed.py)."""
    return max(1, (os.cpu_count() or 2) - 1)


#: how much lower than the GUI's the training thread runs (POSIX nice; on Windows BELOW_NORMAL)
TRAINING_NICE = 10


def lower_thread_priority(nice: int = TRAINING_NICE) -> bool:
    """Lower the calling thread's OS priority (only this thread and the threads it starts later, such
    as torch's worker pool, not the GUI thread): on Linux ``setpriority`` on the thread's id, on
    Windows ``SetThreadPriority(BELOW_NORMAL)``; elsewhere (macOS: per process only) nothing. Returns
    whether it was lowered; never raises (a training that cannot be lowered still runs)."""
    try:
        if sys.platform == "win32":
            import ctypes

            kernel32 = ctypes.windll.kernel32
            return bool(kernel32.SetThreadPriority(kernel32.GetCurrentThread(), -1))  # THREAD_PRIORITY_BELOW_NORMAL
        if sys.platform.startswith("linux"):
            tid = threading.get_native_id()
            os.setpriority(os.PRIO_PROCESS, tid, max(os.getpriority(os.PRIO_PROCESS, tid), nice))
            return True
    except (OSError, AttributeError):
        log.debug("could not lower the training thread's priority", exc_info=True)
    return False


class BackgroundTrainer(QtCore.QObject):
    started = QtCore.Signal()
    progress = QtCore.Signal(object)  # decoder.training.Progress
    status = QtCore.Signal(str)
    result = QtCore.Signal(object)  # JobResult (or None on failure)
    _finished = QtCore.Signal(bool, str, object)

    def __init__(self, partners=(), device: str | None = None, base_model_id: int | None = None, parent=None):
        super().__init__(parent)
        self.partners = list(partners)
        self.device = device
        #: a fine-tuning's base model chosen when the day started (``--base-model``; checked by the caller)
        self.base_model_id = base_model_id
        #: how the window names the base model of this day's fine-tuning ("" before one is known)
        self.base_model_text = ""
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None
        self._done = None
        self.last_result = None
        self._finished.connect(self._on_finished)  # queued: emitted from the worker thread

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, controller, done) -> None:
        """Called by the controller when the study enters a training phase."""
        phase = controller.protocol.phases[controller.study.progress().phase_index]
        mode, epochs, base_id, note = self._base(controller, phase)
        req = TrainRequest(
            mode=mode,
            participant=controller.code,
            day_index=controller.day_index,
            partners=self.partners if mode == "pretrain" else [],
            base_model_id=base_id,
            epochs=epochs,
            seed=controller.study.plan.seed,
            session_id=controller.live.session_id,
            device=self.device,
            num_threads=training_threads(),
            decoder=phase.decoder,
        )
        self._done = done
        self._cancel.clear()
        job = TrainingJob(
            controller.live.db,
            controller.live.data_dir,
            req,
            progress=self.progress.emit,
            cancel=self._cancel,
            status=self.status.emit,
        )
        self.started.emit()
        who = " + ".join([req.participant, *req.partners])
        self.status.emit(
            f"{'pre-training on ' + who if req.mode == 'pretrain' else 'fine-tuning for ' + who} (day {req.day_index})"
            + (f" from {self.base_model_text}" if req.mode == "finetune" and self.base_model_text else "")
            + "…"
            + (f" {note}" if note else "")
        )

        def work():
            lower_thread_priority()  # the GUI thread's cues and the acquisition come first
            try:
                res = job.run()
                self._finished.emit(not res.cancelled, res.message, res)
            except TrainingJobError as e:
                self._finished.emit(False, str(e), None)
            except Exception as e:  # noqa: BLE001 - a failed training must not kill the study
                log.exception("training failed")
                self._finished.emit(False, f"training failed: {type(e).__name__}: {e}", None)

        self._thread = threading.Thread(target=work, name="training", daemon=True)
        self._thread.start()

    def _base(self, controller, phase) -> tuple[str, int, int | None, str]:
        """(mode, epochs, base model id, note) of a training phase: the base model chosen with
        ``--base-model`` for any fine-tuning, the shipped demo group model for ``base_model: demo``
        (registered in this data folder; when it cannot be used, the old demo pre-training from
        scratch, saying why), otherwise the phase's own (the participant's pre-trained model)."""
        from app.training import group

        db, data_dir = controller.live.db, controller.live.data_dir
        if phase.mode != "finetune":
            return phase.mode, phase.epochs, None, ""
        base_id, note = self.base_model_id, ""
        if base_id is None and phase.base_model == "demo":
            try:
                base_id = group.register_demo_model(db, data_dir)["id"]
            except (TrainingJobError, OSError, ValueError) as e:
                log.warning("%s", e)
                self.base_model_text = ""
                return (
                    "pretrain",
                    group.DEMO_FALLBACK_EPOCHS,
                    None,
                    f"({e}; pre-training from scratch instead, {group.DEMO_FALLBACK_EPOCHS} epochs)",
                )
        if base_id is not None:
            try:
                self.base_model_text = group.describe(db.model(base_id))
            except KeyError:
                self.base_model_text = f"model {base_id}"
        return phase.mode, phase.epochs, base_id, note

    def cancel(self) -> None:
        self._cancel.set()

    def wait(self, timeout: float | None = None) -> bool:
        if self._thread is not None:
            self._thread.join(timeout)
        return not self.running

    def _on_finished(self, ok: bool, message: str, res) -> None:
        self.last_result = res
        self.status.emit(message)
        self.result.emit(res)
        done, self._done = self._done, None
        if done is not None:
            done(ok, message)
