"""``mi-teleop study``: a study day in the real application (optionally on the simulated
participant, optionally with the researcher's confirmations taken automatically)."""
from __future__ import annotations

import signal
import sys

from protocols.commands import RecordingSink


def cmd_study(args) -> int:
    from PySide6 import QtCore, QtWidgets

    from drivers.markers import MarkerOutlet
    from protocols.schema import load_named
    from protocols.schedule import build_day
    from protocols.schema import ProtocolError
    from protocols.study import Study

    from .cli import start_simulated_participant
    from .live import LiveSession
    from .storage.db import DatabaseError, validate_code
    from .storage.study_store import ProtocolChangedError, StudyStore, open_session
    from .study_controller import StudyController
    from .study_window import StudyWindow

    try:
        protocol = load_named(args.protocol)
        code = validate_code(args.participant)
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
        try:
            live = LiveSession(args.headsets, args.data_dir, markers=True,
                               marker_source_id=markers.source_id).start()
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
        robot = camera = None
        if args.sim:  # the simulated robot in its arena, and its first-person camera
            from drivers.robot.sim import SimulatedRobot
            from drivers.robot.streamer import CommandStreamer
            from drivers.video.simcam import SimulatedCamera

            robot = SimulatedRobot()
            camera = SimulatedCamera.for_robot(robot)
            camera.start()
            sink = CommandStreamer(robot)
        else:  # the Go1 link arrives with the robot driver; until then commands are only logged
            sink = RecordingSink()
        cleanups.extend(c for c in (getattr(sink, "close", None), camera and camera.stop,
                                    robot and robot.close) if c)
        win = StudyWindow(live, participant_screen=args.participant_screen, video=camera)
        from .study_trainer import BackgroundTrainer

        partners = [validate_code(p) for p in (getattr(args, "partner", None) or [])]
        trainer = BackgroundTrainer(partners=partners, device=getattr(args, "device", None))
        controller = StudyController(live, study, store, code, args.day, win.participant, markers, sink,
                                     trainer=trainer, autopilot=args.autopilot)
        win.attach(controller)
        if not args.sim:
            win.statusBar().showMessage("no robot link yet: the intended commands are logged, not sent (the Go1 "
                                        "driver comes with the online-control release)")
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
    for m in store.db.models():
        if m["session_id"] == store.session_id:
            val = (m["metrics"] or {}).get("validation")
            lines.append(f"study: model {m['id']} ({m['kind']}, {m['n_windows']} windows): "
                         + (f"validation accuracy {val['balanced_accuracy']:.1%}, kappa {val['kappa']:.2f}"
                            if val else "no validation dataset"))
    return "\n".join(lines)
