"""The study's training phase in the background: a :class:`TrainingJob` in a child process.

The job runs in its own process at a lower OS priority (:mod:`app.training.process`: a training
thread holding the app's GIL froze the GUI for seconds on a loaded machine). This object never
lets the child touch a widget: its progress, status lines and result reach the GUI thread through
queued Qt signals. Cancelling sets an event the training loop checks between batches; a cancelled
pre-training keeps its checkpoint and resumes next time.
"""

from __future__ import annotations

import logging

from PySide6 import QtCore

from app.training.job import TrainingJobError, TrainRequest
from app.training.process import TrainingProcess, training_threads

log = logging.getLogger(__name__)

#: seconds :meth:`BackgroundTrainer.stop` gives a cancelled job to stop before its process is ended
KILL_AFTER_S = 10.0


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
        self._proc: TrainingProcess | None = None
        self._done = None
        self.last_result = None
        self._finished.connect(self._on_finished)  # queued: emitted from the reader thread

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.running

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
        self.started.emit()
        who = " + ".join([req.participant, *req.partners])
        self.status.emit(
            f"{'pre-training on ' + who if req.mode == 'pretrain' else 'fine-tuning for ' + who} (day {req.day_index})"
            + (f" from {self.base_model_text}" if req.mode == "finetune" and self.base_model_text else "")
            + "…"
            + (f" {note}" if note else "")
        )
        try:
            self._proc = TrainingProcess(
                controller.live.db.path,
                controller.live.data_dir,
                req,
                on_done=self._finished.emit,  # queued: emitted from the reader thread
                on_progress=self.progress.emit,
                on_status=self.status.emit,
            )
        except OSError as e:  # no process could be started (out of memory, too many processes)
            self._proc = None
            self._finished.emit(False, f"training could not start a process: {e}", None)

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
        if self._proc is not None:
            self._proc.cancel()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the training to end; True if it has."""
        if self._proc is not None:
            self._proc.wait(timeout)
        return not self.running

    def stop(self, timeout: float = KILL_AFTER_S) -> None:
        """Cancel, wait up to ``timeout`` for the job to stop at a batch boundary (a pre-training
        keeps its checkpoint), then end the process (the app is closing)."""
        if self._proc is not None:
            self._proc.stop(timeout)

    def _on_finished(self, ok: bool, message: str, res) -> None:
        self.last_result = res
        self.status.emit(message)
        self.result.emit(res)
        done, self._done = self._done, None
        if done is not None:
            done(ok, message)
