"""``mi-teleop study``: a study day in the real application (optionally on the simulated
participant, optionally with the researcher's confirmations taken automatically).

Every argument is checked first (:func:`check_robot_and_camera` parses the robot and camera
choices without opening anything): a bad value is refused with exit status 2 before the
simulated participant, the database session row, the robot link or the camera exist."""
from __future__ import annotations

import ipaddress
import os
import re
import signal
import socket
import sys
from dataclasses import dataclass
from pathlib import Path

from drivers.robot.base import RobotLimits
from protocols.argtypes import finite_float, shown
from protocols.commands import RecordingSink

#: the Go1's high-level UDP endpoint on its wired network
DEFAULT_ROBOT_ADDRESS = "192.168.123.161:8082"


def cmd_study(args) -> int:
    from protocols.schema import ProtocolError, load_named

    from app.paths import DataDirError
    from app.storage.db import validate_code
    from app.storage.lock import lock_data_dir

    from app.cli.decoder_cmds import check_torch_device

    try:
        protocol = load_named(args.protocol)
        code = validate_code(args.participant)
        partners = [validate_code(p) for p in (getattr(args, "partner", None) or [])]
        spec = check_robot_and_camera(args)
        check_torch_device(getattr(args, "device", None))
    except (ProtocolError, ValueError, OSError) as e:
        print(f"study: {e}", file=sys.stderr)
        return 2
    if args.day < 0:
        print("study: --day must be 0 or more", file=sys.stderr)
        return 2
    if (protocol.day_kind == "first") != (args.day == 0):
        print(f"study: protocol {protocol.name!r} is for {'day 0' if protocol.day_kind == 'first' else 'days after day 0'}"
              f", not day {args.day}", file=sys.stderr)
        return 2
    try:  # one writer per data folder, taken before anything is started or written
        lock = lock_data_dir(args.data_dir, f"mi-teleop {getattr(args, 'command', None) or 'study'}")
    except DataDirError as e:
        print(f"study: {e}", file=sys.stderr)
        return 2
    try:
        return _run_study(args, protocol, code, partners, spec, lock)
    finally:
        lock.release()


def _run_study(args, protocol, code, partners, spec, lock) -> int:
    from PySide6 import QtCore, QtWidgets

    from drivers.markers import MarkerOutlet
    from protocols.schedule import build_day
    from protocols.study import Study

    from app.session.simulated import start_simulated_participant
    from app.session.live import LiveSession
    from app.storage.db import DatabaseError
    from app.storage.study_store import ProtocolChangedError, StudyStore, open_session
    from app.session.controller import StudyController
    from app.windows.study_window import StudyWindow

    markers = MarkerOutlet()
    stop_sim = (start_simulated_participant(args.headsets, seed=args.seed or 0, skill=args.skill, day=args.day,
                                            dropouts=getattr(args, "dropouts", 0.0),
                                            bad_electrode=getattr(args, "bad_electrode", None),
                                            marker_source_id=markers.source_id)
                if args.sim else (lambda: None))
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    app.setApplicationName("mi-teleop")
    live = None
    cleanups = []
    try:
        try:  # the robot link and the camera open before any row is written (a port in use is refused cleanly)
            robot, camera, sink = open_robot_and_camera(spec)
        except (OSError, ValueError) as e:
            print(f"study: {e}", file=sys.stderr)
            return 2
        # closed in this order: the command stream (it sends a last stand), the camera, the robot link
        cleanups.extend(c for c in (getattr(sink, "close", None), camera and camera.stop,
                                    robot and robot.close) if c)
        try:
            live = LiveSession(args.headsets, lock.data_dir, markers=True,
                               marker_source_id=markers.source_id, lock=lock).start()
            session_id, seed, resumed = open_session(live.db, code, args.day, protocol, args.headsets,
                                                     seed=args.seed, new=args.new_session)
        except (DatabaseError, ProtocolChangedError) as e:
            print(f"study: {e}", file=sys.stderr)
            return 2
        live.session_id = session_id
        store = StudyStore(live.db, session_id)
        runs, phases = store.load()
        study = Study(build_day(protocol, seed), runs, phases)
        print(f"study: {code} day {args.day}, protocol {protocol.name} (seed {seed}), session {session_id}"
              + (" resumed" if resumed else ""), flush=True)
        win = StudyWindow(live, participant_screen=args.participant_screen, video=camera, robot=robot)
        from app.session.trainer import BackgroundTrainer

        trainer = BackgroundTrainer(partners=partners, device=getattr(args, "device", None))
        controller = StudyController(live, study, store, code, args.day, win.participant, markers, sink,
                                     trainer=trainer, autopilot=args.autopilot, robot=robot)
        win.attach(controller)
        if robot is None:
            win.statusBar().showMessage("--robot none: the intended commands are logged, not sent")
        win.show()
        win.show_participant_action.setChecked(True)
        outcome = {"state": None}

        def finished(state):
            outcome["state"] = state
            if args.autopilot:
                controller.wait_for_recordings()
                QtCore.QTimer.singleShot(200, win.close)

        controller.finished.connect(finished)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: win.close())
        tick = QtCore.QTimer()
        tick.timeout.connect(lambda: None)
        tick.start(200)
        if args.autopilot:
            QtCore.QTimer.singleShot(0, controller.start)
        if args.quit_after:
            QtCore.QTimer.singleShot(int(args.quit_after * 1000), lambda: _screenshot_and_close(win, args.screenshot))
        app.exec()
        controller.wait_for_recordings()
        print(summary(store, study))
        return 0 if outcome["state"] == "done" or not args.autopilot else 1
    finally:
        for fn in cleanups:
            fn()
        markers.close()
        if live is not None:
            live.close()
        stop_sim()


@dataclass(frozen=True)
class RobotSpec:
    """The robot and camera a study will open, parsed and checked (nothing opened yet)."""

    kind: str                   # sim | go1 | none
    limits: RobotLimits
    address: tuple[str, int]    # the Go1's (resolved IPv4 host, port); used for go1 only
    camera: str                 # sim | go1[:PORT] | URL | file | webcam | none


def check_robot_and_camera(args) -> RobotSpec:
    """Parse ``--robot``, ``--forward-speed``/``--yaw-rate``, ``--robot-address`` and
    ``--camera`` without opening anything. Raises ValueError/OSError naming the value."""
    kind = getattr(args, "robot", None) or ("sim" if getattr(args, "sim", False) else "go1")
    if kind not in ("sim", "go1", "none"):
        raise ValueError(f"--robot {kind!r}: use sim, go1 or none")
    limits = RobotLimits(forward=getattr(args, "forward_speed", 0.3), yaw_rate=getattr(args, "yaw_rate", 0.6))
    host, port = parse_robot_address(getattr(args, "robot_address", None) or DEFAULT_ROBOT_ADDRESS)
    if kind == "go1":
        try:
            host = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
        except (socket.gaierror, UnicodeError) as e:
            raise ValueError(f"--robot-address {host}:{port}: cannot resolve {host!r} ({e})") from None
    camera = getattr(args, "camera", None) or ("sim" if kind == "sim" else "go1" if kind == "go1" else "none")
    _check_camera(camera, kind)
    return RobotSpec(kind, limits, (host, port), camera)


def _check_camera(spec: str, robot_kind: str) -> None:
    """What :func:`drivers.video.network.open_camera` would refuse, found without opening it."""
    s = str(spec).strip()
    low = s.lower()
    if not s:
        raise ValueError("--camera '': use sim, go1, an .sdp file, a webcam, a URL or none")
    if low == "sim" and robot_kind != "sim":
        raise ValueError(f"--camera sim shows the simulated robot's view: it needs --robot sim, not {robot_kind}")
    if low.startswith("go1:"):
        port = low.split(":", 1)[1]
        if not (port.isdigit() and 1 <= int(port) <= 65535):
            raise ValueError(f"--camera {s!r}: the port after 'go1:' must be an integer from 1 to 65535")
    elif low.endswith(".sdp") and "://" not in s and not Path(s).expanduser().is_file():
        raise FileNotFoundError(f"--camera {s!r}: SDP file {Path(s).expanduser()} does not exist")
    elif (low not in ("none", "sim", "go1") and not s.startswith("/dev/video") and not s.isdigit()
          and "://" not in s and not s.startswith("file:") and not Path(s).expanduser().is_file()):
        if os.sep in s or "/" in s or "." in s:
            raise FileNotFoundError(f"--camera {s!r}: no such file {Path(s).expanduser()}")
        raise ValueError(f"--camera {s!r}: not sim, go1, an .sdp file, a webcam (/dev/videoN or an index), "
                         "a URL (scheme://...), a video file or none")


_HOSTNAME = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                       r"(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$")


def parse_robot_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (or a bare HOST: port 8082) -> (host, port); ValueError naming the value.
    HOST is an IPv4 address or a host name; PORT an integer from 1 to 65535."""
    t = str(text).strip()
    host, sep, port_text = t.rpartition(":")
    if not sep:
        host, port_text = t, DEFAULT_ROBOT_ADDRESS.rsplit(":", 1)[1]
    what = f"--robot-address {shown(text)}"
    if not (port_text.isdigit() and 1 <= int(port_text) <= 65535):
        raise ValueError(f"{what}: the port must be an integer from 1 to 65535 (HOST:PORT, e.g. {DEFAULT_ROBOT_ADDRESS})")
    try:
        ip = ipaddress.IPv4Address(host)
    except ValueError:
        if not _HOSTNAME.match(host) or host.replace(".", "").isdigit():
            raise ValueError(f"{what}: {shown(host)} is not an IPv4 address or a host name "
                             f"(HOST:PORT, e.g. {DEFAULT_ROBOT_ADDRESS})") from None
    else:
        if ip.is_unspecified or ip.is_multicast or ip == ipaddress.IPv4Address("255.255.255.255"):
            raise ValueError(f"{what}: {host} is not a robot's address")
    return host, int(port_text)


def _robot_address_arg(text: str) -> str:
    import argparse

    try:
        host, port = parse_robot_address(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--robot-address ")) from None
    return f"{host}:{port}"


def open_robot_and_camera(spec):
    """The robot, its camera and the command streamer in front of the robot, from a
    :class:`RobotSpec` (or the parsed arguments, checked first by :func:`check_robot_and_camera`).
    Raises OSError/ValueError with a clear message."""
    from drivers.robot.streamer import CommandStreamer

    if not isinstance(spec, RobotSpec):
        spec = check_robot_and_camera(spec)
    kind, limits = spec.kind, spec.limits
    if kind == "sim":
        from drivers.robot.sim import SimulatedRobot

        robot = SimulatedRobot(limits=limits)
    elif kind == "go1":
        from drivers.robot.go1 import Go1Robot

        robot = Go1Robot(*spec.address, limits=limits)
    else:
        robot = None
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


def add_robot_arguments(p) -> None:
    """The robot and camera choices shared by ``demo`` and ``study``."""
    p.add_argument("--robot", choices=("sim", "go1", "none"), default=None,
                   help="the robot: the simulated one (default with --sim and for demo), a Unitree Go1 over UDP "
                   "(default otherwise), or none (commands are only logged)")
    p.add_argument("--robot-address", type=_robot_address_arg, default=None, metavar="HOST:PORT",
                   help=f"the Go1's high-level UDP endpoint (default {DEFAULT_ROBOT_ADDRESS}, wired; Wi-Fi: "
                   "192.168.12.1:8082)")
    p.add_argument("--camera", default=None, metavar="sim|go1|URL|SDP-FILE|none",
                   help="the video on the participant screen: the simulated robot's view, the Go1's front "
                   "camera (H.264 over RTP on UDP 9201), any FFmpeg URL or file, an SDP file, a webcam "
                   "(/dev/video0) or none (default: sim for the simulated robot, go1 for the Go1)")
    p.add_argument("--forward-speed", type=finite_float(0.0, RobotLimits.MAX_FORWARD, note="m/s, the hard limit"),
                   default=0.3, metavar="M_S",
                   help=f"walking speed for 'forward' (default 0.3 m/s; at most {RobotLimits.MAX_FORWARD:g})")
    p.add_argument("--yaw-rate", type=finite_float(0.0, RobotLimits.MAX_YAW_RATE, note="rad/s, the hard limit"),
                   default=0.6, metavar="RAD_S",
                   help=f"turning rate for 'yaw left/right' (default 0.6 rad/s; at most {RobotLimits.MAX_YAW_RATE:g})")


def _screenshot_and_close(win, path) -> None:
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        win.grab().save(str(path))
        win.participant.grab().save(str(path.with_name(path.stem + "-participant" + path.suffix)))
    win.close()


def summary(store, study) -> str:
    rows = store.runs()
    by = {}
    for r in rows:
        by.setdefault(r["phase_kind"], []).append(r["status"])
    parts = [f"{k}: {v.count('complete')} complete" + (f", {v.count('incomplete')} incomplete" if 'incomplete' in v else "")
             + (f", {v.count('bad')} bad" if 'bad' in v else "") for k, v in by.items()]
    lines = [f"study: {study.state}; " + "; ".join(parts)]
    for r in rows:
        if r["phase_kind"] == "robot" and r["status"] == "complete":
            acc = r.get("robot_accuracy")
            lines.append(f"study: robot run {r['block'] + 1}.{r['run'] + 1}: robot-control accuracy "
                         + (f"{acc:.1%}" if acc is not None else "— (no scored decision)"))
    for m in store.db.models():
        if m["session_id"] == store.session_id:
            val = (m["metrics"] or {}).get("validation")
            lines.append(f"study: model {m['id']} ({m['kind']}, {m['n_windows']} windows): "
                         + (f"validation accuracy {val['balanced_accuracy']:.1%}, kappa {val['kappa']:.2f}"
                            if val else "no validation dataset"))
    return "\n".join(lines)
