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

    def __init__(self, partners=(), device: str | None = None, parent=None):
        super().__init__(parent)
        self.partners = list(partners)
        self.device = device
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
        req = TrainRequest(
            mode=phase.mode,
            participant=controller.code,
            day_index=controller.day_index,
            partners=self.partners if phase.mode == "pretrain" else [],
            epochs=phase.epochs,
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
            f"{'pre-training on ' + who if req.mode == 'pretrain' else 'fine-tuning for ' + who} (day {req.day_index})…"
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
