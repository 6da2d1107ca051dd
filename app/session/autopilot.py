"""``--autopilot``: the researcher's confirmations taken automatically, from outside the controller.

:class:`Autopilot` watches a :class:`~app.session.controller.StudyController` (its
``state_changed`` signal and its public state) and calls its public methods, as the researcher's
clicks would: it starts the day, accepts the signal check once two seconds of EEG are in, begins
each run once both headsets and the marker stream are connected, skips a robot phase that no model
can drive (saying why), and waits for a robot run's decoder process. When the day is over it waits
for the last recordings and calls ``on_end`` (the CLI closes the window). Everything runs on the GUI
thread; an exception in a step is handled by the controller (:meth:`~StudyController.fault`: the
robot stands first) and never reaches Qt's event loop.
"""

from __future__ import annotations

from PySide6 import QtCore

from drivers.eeg import unicorn
from protocols.study import PAUSED, READY, SIGNAL_CHECK

#: after each state change the autopilot acts this much later (ms), as a researcher would
STEP_MS = 300
#: how often it looks again while it waits (for the signal, a connection, the decoder process)
RETRY_MS = 250
#: how soon it tries again when the controller refused a run (the database, the emergency stop)
REFUSED_MS = 1000
#: from the day's end until ``on_end`` (ms)
END_MS = 200


class Autopilot(QtCore.QObject):
    def __init__(self, controller, on_end=None, parent=None):
        super().__init__(parent or controller)
        self.controller = c = controller
        self.on_end = on_end
        self.outcome: str | None = None  #: the day's final state (done / ended) once it is over
        self._timer = QtCore.QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.timeout.connect(self._step)
        c.autopilot = self
        c.state_changed.connect(self._on_state)
        c.finished.connect(self._on_finished)
        c.closed.connect(self._timer.stop)

    def start(self) -> None:
        """Start the day from the event loop (as soon as it runs)."""
        QtCore.QTimer.singleShot(0, self.controller.start)

    def _on_state(self, _old: str, _new: str) -> None:
        self._timer.start(STEP_MS)

    def _on_finished(self, state: str) -> None:
        self.outcome = state
        self.controller.wait_for_recordings()
        if self.on_end is not None:
            QtCore.QTimer.singleShot(END_MS, self.on_end)

    def _step(self) -> None:
        try:
            self._act()
        except Exception as e:  # the controller stands the robot and says so
            self.controller.fault(f"autopilot step failed: {type(e).__name__}: {e}")

    def _act(self) -> None:
        c = self.controller
        state = c.study.state
        if state == SIGNAL_CHECK:
            if c.live.acq.end >= 2 * unicorn.SFREQ:
                c.signal_ok()
            else:
                self._timer.start(RETRY_MS)
        elif state in (READY, PAUSED):
            if not self._connected():
                self._timer.start(RETRY_MS)
                return
            pr = c.study.current
            if pr is not None and pr.phase_kind == "robot":
                problem = c.robot_control.load_model(c.model_id)
                if problem:  # nothing can drive the robot: the phase is skipped, saying why
                    c.skip_phase(f"autopilot: {problem}")
                    return
                if not c.robot_control.ready:  # its decoder process is starting
                    self._timer.start(RETRY_MS)
                    return
            if c.begin() is None and c.study.state in (READY, PAUSED):
                self._timer.start(REFUSED_MS)  # refused (the database, the e-stop): try again

    def _connected(self) -> bool:
        """Both headsets, a consumer of the cue markers and the acquisition's marker reader."""
        c = self.controller
        reader = c.live.acq.marker_reader
        return (
            all(s.state == "connected" for s in c.live.acq.status())
            and c.markers.have_consumers()
            and (reader is None or reader.connected)
        )
