"""One place that wires a study day: :func:`build_session` builds its parts from a
:class:`SessionSpec` and :meth:`StudySession.close` shuts them down, the robot standing first.

The CLI (``mi-teleop study``), the tests and the benchmarks all build a session here. The order
is the safe one: the cue marker outlet and the simulated participant (if any), then the robot
link and its camera (a UDP port in use, a camera that cannot open: refused before any row is
written), then the live session (the data folder's lock, the database, the acquisition), the
session row (new or resumed) with the study and its store, the trainer, the window (made by the
caller's ``view``: this package never imports the windows) and the controller on its participant
screen, which is attached to the window. A failure on the way closes what was opened, in the
same order as :meth:`StudySession.close`, and is raised.

Arguments are checked by the caller before this is called (``mi-teleop study`` refuses a bad
protocol, participant, robot address or camera before anything here runs)."""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass

from app.session.controller import SessionParts, StudyController
from app.session.live import LiveSession
from app.session.simulated import SimulatedParticipantProcess, start_simulated_participant
from app.session.spec import RobotSpec, SessionSpec, SimSpec
from app.storage.study_store import StudyStore, open_session
from drivers.markers import MarkerOutlet
from protocols.commands import RecordingSink
from protocols.schedule import build_day
from protocols.study import Study


#: while a study session runs, a Python thread that waits for the GIL gets it within this (Python's
#: default is 5 ms): the decoder worker waits for it twice per decision (the window's last sample
#: written, the decoder process's answer) and the cue spin and the emergency stop once, while the GUI
#: thread draws the scope in Python. ``MI_TELEOP_GIL_SWITCH_MS`` overrides it (benchmarks' baselines).
def _gil_switch_s(default_ms: float = 1.0) -> float:
    try:
        ms = float(os.environ.get("MI_TELEOP_GIL_SWITCH_MS", default_ms))
    except ValueError:
        ms = default_ms
    return (ms if 0.05 <= ms <= 100 else default_ms) / 1000.0


GIL_SWITCH_S = _gil_switch_s()

__all__ = ["RobotSpec", "SessionSpec", "SimSpec", "StudySession", "build_session", "open_robot_and_camera"]

log = logging.getLogger(__name__)


def open_robot_and_camera(spec: RobotSpec):
    """The robot, its camera (started) and the command sink in front of the robot (a
    :class:`~drivers.robot.streamer.CommandStreamer`, or a :class:`RecordingSink` without a robot).
    Raises OSError/ValueError with a clear message, having closed what it opened."""
    from drivers.robot.streamer import CommandStreamer

    kind, limits = spec.kind, spec.limits
    if kind == "sim":
        from drivers.robot.sim import SimulatedRobot

        robot = SimulatedRobot(limits=limits, **spec.options)
    elif kind == "go1":
        from drivers.robot.go1 import Go1Robot

        if spec.address is None:
            raise ValueError("--robot go1 needs the robot's address")
        robot = Go1Robot(*spec.address, limits=limits, **spec.options)
    elif kind == "none":
        robot = None
    else:
        raise ValueError(f"--robot {kind!r}: use sim, go1 or none")
    camera = None
    if spec.camera != "none":
        from drivers.video.network import open_camera

        try:
            camera = open_camera(spec.camera, robot=robot)
        except Exception:
            if robot is not None:
                robot.close()
            raise
        camera.start()
    sink = CommandStreamer(robot) if robot is not None else RecordingSink()
    return robot, camera, sink


@dataclass
class StudySession:
    """A study day's parts, its controller and its window, built by :func:`build_session`."""

    parts: SessionParts
    controller: StudyController | None = None
    view: object | None = None
    session_id: int | None = None
    seed: int | None = None
    resumed: bool = False
    sim: SimulatedParticipantProcess | None = None
    _closed: bool = False

    @property
    def live(self):
        """The live session (acquisition, recordings, database)."""
        return self.parts.live

    @property
    def store(self):
        """The study's rows."""
        return self.parts.store

    @property
    def study(self):
        """The day's state machine."""
        return self.parts.study

    @property
    def markers(self):
        """The cue marker outlet."""
        return self.parts.markers

    @property
    def sink(self):
        """The command sink (the streamer in front of the robot, or a recording sink)."""
        return self.parts.sink

    @property
    def robot(self):
        """The robot (None: commands are only logged)."""
        return self.parts.robot

    @property
    def camera(self):
        """The participant screen's video."""
        return self.parts.camera

    @property
    def trainer(self):
        """The training phases' trainer (or None)."""
        return self.parts.trainer

    def close(self) -> None:
        """Shut everything down, each step tried on its own: the controller first (the robot
        stands, the decoder process ends, a running recording stops), the recordings finish, the
        window closes, the command stream ends (a last stand), the camera, the robot link, the
        marker outlet, the live session (acquisition, database, the folder's lock), the simulated
        participant. Closing twice does nothing."""
        if self._closed:
            return
        self._closed = True
        p = self.parts
        c = self.controller
        steps = [
            c and c.close,
            c and c.wait_for_recordings,
            self.view is not None and getattr(self.view, "close", None),
            getattr(p.sink, "close", None),
            p.camera is not None and p.camera.stop,
            p.robot is not None and p.robot.close,
            # the acquisition first: its marker reader may be opening an inlet to our outlet, and liblsl
            # crashes (SIGSEGV, seen in a test run) when an outlet is destroyed under open_stream
            p.live is not None and p.live.close,
            p.markers.close,
            self.sim is not None and self.sim.stop,
        ]
        for step in steps:
            if not step:
                continue
            try:
                step()
            except Exception:  # the next part is still closed
                log.exception("closing the study session: %s", getattr(step, "__qualname__", step))


def build_session(spec: SessionSpec, view: Callable[[SessionParts], object]) -> StudySession:
    """Build a study day from ``spec``; ``view(parts)`` makes the window (it has ``participant``, the
    participant screen, and ``attach(controller)``). Raises what a part raised (OSError/ValueError
    from the robot or camera, DatabaseError/DataDirError from the data folder, ProtocolChangedError
    from a resumed session) after closing what was opened."""
    sys.setswitchinterval(GIL_SWITCH_S)
    markers = MarkerOutlet()
    # filled in as they are built: a failure half-way closes what is there
    parts = SessionParts(
        live=None, store=None, study=None, participant=spec.participant, day_index=spec.day, markers=markers, sink=None
    )
    session = StudySession(parts)
    try:
        if spec.sim is not None:
            s = spec.sim
            session.sim = start_simulated_participant(
                spec.headsets,
                seed=s.seed,
                skill=s.skill,
                day=spec.day,
                dropouts=s.dropouts,
                bad_electrode=s.bad_electrode,
                marker_source_id=markers.source_id,
            )
        # the robot link and the camera open before any row is written (a port in use is refused cleanly)
        parts.robot, parts.camera, parts.sink = open_robot_and_camera(spec.robot)
        parts.live = LiveSession(
            spec.headsets,
            spec.data_dir,
            markers=True,
            marker_source_id=markers.source_id,
            lock=spec.lock,
            out_dir=spec.out_dir,
        ).start()
        _open_study(session, spec)
        if spec.train:
            from app.session.trainer import BackgroundTrainer

            parts.trainer = BackgroundTrainer(
                partners=spec.partners, device=spec.device, base_model_id=spec.base_model_id
            )
        session.view = view(parts)
        session.controller = StudyController(parts, session.view.participant)
        session.view.attach(session.controller)
    except BaseException:
        session.close()
        raise
    return session


def _open_study(session: StudySession, spec: SessionSpec) -> None:
    """The session row (new or resumed), its store and the day's study at its stored progress."""
    parts = session.parts
    live = parts.live
    session.session_id, session.seed, session.resumed = open_session(
        live.db, spec.participant, spec.day, spec.protocol, spec.headsets, seed=spec.seed, new=spec.new_session
    )
    live.session_id = session.session_id
    parts.store = StudyStore(live.db, session.session_id)
    runs, phases = parts.store.load()
    parts.study = Study(build_day(spec.protocol, session.seed), runs, phases)
