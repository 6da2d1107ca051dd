"""The ``mi-teleop`` command."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from pathlib import Path

from app import __version__
from app.paths import DataDirError, add_data_dir_argument
from drivers.eeg import quiet_liblsl, unicorn
from protocols.argtypes import MAX_DAY, MAX_SEED, finite_float, int_range

EXIT_USAGE = 2
#: the longest ``record --seconds`` (a day) and ``--connect-timeout`` (an hour)
MAX_RECORD_SECONDS = 24 * 3600.0
MAX_CONNECT_TIMEOUT_S = 3600.0
#: the simulated participant's options shared by demo and study (the sim-eeg ranges)
SKILL = finite_float(0.0, 1.0)
SEED = int_range(0, MAX_SEED)
DAY = int_range(0, MAX_DAY)


def _headsets(text: str) -> tuple[str, str]:
    try:
        return unicorn.parse_headsets(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from e


def _add_headsets(p: argparse.ArgumentParser, default=unicorn.DEFAULT_SIM_SERIALS) -> None:
    p.add_argument(
        "--headsets",
        type=_headsets,
        default=default,
        metavar="SERIAL1,SERIAL2",
        help="the two Unicorn serials (LSL source_id), device 1 first; device 1 carries "
        f"{' '.join(unicorn.DEVICE_MONTAGE[0])}, device 2 {' '.join(unicorn.DEVICE_MONTAGE[1])}"
        + (f" (default: {','.join(default)})" if default else ""),
    )


def build_parser() -> argparse.ArgumentParser:
    from app.cli import study_cmd as study_app
    from drivers.eeg import replay
    from drivers.eeg.simulator import cli as simulator

    parser = argparse.ArgumentParser(
        prog="mi-teleop",
        description="Motor-imagery BCI studies that steer a Unitree Go1: two Unicorn headsets over "
        "LSL, the study protocol, the ATCNet decoder, robot control.",
    )
    parser.add_argument("--version", action="version", version=f"mi-teleop {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "demo",
        help="a study day on simulated hardware (participant, headsets, robot, camera)",
        description="Starts a simulated participant (a separate process publishing two "
        "Unicorn-like LSL streams that follow the cues), a simulated robot with its camera, and "
        "opens the study window on a new demo session (protocol demo.yaml, participant D01).",
    )
    add_data_dir_argument(p)
    _add_headsets(p)
    p.add_argument("--protocol", default=None, metavar="FILE|NAME", help="protocol to demonstrate (default demo)")
    p.add_argument("--autopilot", action="store_true", help="click through the day automatically")
    p.add_argument("--seed", type=SEED, default=None, help="schedule and simulated participant seed")
    p.add_argument("--skill", type=SKILL, default=0.8, help="simulated ERD effect size 0-1 (default 0.8)")
    p.add_argument(
        "--bad-electrode", type=simulator.electrode_arg, default=None, metavar="NAME", help="simulate one bad electrode"
    )
    p.add_argument(
        "--dropouts",
        type=finite_float(0.0, simulator.MAX_DROPOUTS_PER_MIN),
        default=0.5,
        metavar="PER_MIN",
        help="simulated Bluetooth dropouts per minute and headset (default 0.5)",
    )
    study_app.add_robot_arguments(p)
    _add_gui_options(p)

    p = sub.add_parser(
        "gui",
        help="the researcher window on real headsets",
        description="Opens the researcher window on the two Unicorn LSL streams.",
    )
    add_data_dir_argument(p)
    _add_headsets(p, default=None)
    _add_gui_options(p)

    p = sub.add_parser(
        "sim-eeg",
        help="simulated participant: two Unicorn-like LSL streams that follow the cues",
        description=simulator.build_parser().description,
    )
    simulator.add_arguments(p)

    p = sub.add_parser(
        "replay",
        help="stream a recording or Unicorn Recorder CSV(s) as Unicorn-like LSL streams",
        description="Streams a recording (the app's own BDF, or one or two Unicorn Recorder "
        "CSVs, one per headset) as Unicorn-like LSL streams in real time.",
    )
    replay.add_arguments(p)

    p = sub.add_parser(
        "study",
        help="run a study day: the protocol's phases, cues on the participant screen, per-run recordings",
        description="Runs one study day of a protocol for a participant: signal check, practice, "
        "calibration datasets, validation, training, robot runs. Reopening the same participant, "
        "day and protocol continues at the first incomplete run.",
    )
    p.add_argument(
        "--protocol",
        required=True,
        metavar="FILE|NAME",
        help="a protocol YAML file, or a bundled one: paper-day0, paper-dayN, demo",
    )
    p.add_argument("--participant", required=True, metavar="CODE", help="pseudonymous participant code")
    p.add_argument("--day", type=DAY, required=True, metavar="N", help="study day index (0 = first day)")
    _add_headsets(p)
    p.add_argument("--sim", action="store_true", help="start the simulated participant (its EEG follows the cues)")
    p.add_argument("--skill", type=SKILL, default=0.8, help="with --sim: the simulated ERD effect size 0-1")
    p.add_argument(
        "--autopilot",
        action="store_true",
        help="take the researcher's confirmations automatically and quit at the end of the day",
    )
    p.add_argument("--seed", type=SEED, default=None, help="schedule seed for a new session (default: random, stored)")
    p.add_argument("--new-session", action="store_true", help="start a new session even if one is open")
    p.add_argument(
        "--partner",
        action="append",
        default=[],
        metavar="CODE",
        help="day 0: the participant paired with this one; pre-training uses both participants' "
        "day-0 calibration data (repeatable; the paper pairs A+B and C+D)",
    )
    p.add_argument("--device", default=None, help="torch device for training (default: cuda if available, else cpu)")
    study_app.add_robot_arguments(p)
    add_data_dir_argument(p)
    _add_gui_options(p)

    p = sub.add_parser("protocol", help="protocol files: check one before a study")
    psub = p.add_subparsers(dest="protocol_command", metavar="ACTION", required=True)
    pc = psub.add_parser(
        "check",
        help="validate a protocol file and print its summary or schedule",
        description="Validates a protocol file and prints a summary (phases, datasets, runs, "
        "cues, total minutes); --json prints the whole generated schedule for a seed.",
    )
    from protocols import check as protocol_check

    protocol_check.add_arguments(pc)

    from app.cli import decoder_cmds as decoder_cli
    from app.cli import results_cmds

    decoder_cli.add_parsers(sub)
    results_cmds.add_parsers(sub)

    p = sub.add_parser(
        "record",
        help="record the two headsets to a crash-safe file",
        description="Records the merged 16-channel raw signal (BDF+, 24 bit, volts in "
        "MNE) with markers and dropout annotations; on disk at most 0.5 s behind.",
    )
    p.add_argument(
        "--seconds",
        type=finite_float(0.0, MAX_RECORD_SECONDS, lo_open=True),
        required=True,
        help="how long to record (at most 86400)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="folder for the recording file (default: DATA_DIR/recordings/CODE)",
    )
    _add_headsets(p, default=None)
    p.add_argument("--participant", default=None, metavar="CODE", help="pseudonymous participant code")
    p.add_argument("--day", type=DAY, default=0, help="study day index (default 0)")
    p.add_argument("--yes", action="store_true", help="record even when electrodes fail the signal check")
    p.add_argument(
        "--connect-timeout",
        type=finite_float(0.0, MAX_CONNECT_TIMEOUT_S, lo_open=True),
        default=15.0,
        metavar="S",
        help="seconds to wait for both headsets (default 15)",
    )
    add_data_dir_argument(p)
    return parser


def _add_gui_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--participant-screen",
        type=int_range(0, 63),
        default=None,
        metavar="N",
        help="show the participant screen full screen on monitor N (0 = first)",
    )
    p.add_argument(
        "--quit-after", type=finite_float(0.0, 86400.0, lo_open=True), default=None, metavar="S", help=argparse.SUPPRESS
    )
    p.add_argument("--screenshot", type=Path, default=None, metavar="PNG", help=argparse.SUPPRESS)


def main(argv=None) -> int:
    quiet_liblsl()  # before any command opens an LSL stream
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return _dispatch(parser, args)
    except DataDirError as e:  # a --data-dir that names a file, or a folder another mi-teleop writes
        print(f"{args.command}: {e}", file=sys.stderr)
        return EXIT_USAGE


def _dispatch(parser, args) -> int:
    if args.command == "sim-eeg":
        from drivers.eeg.simulator import cli as simulator

        return simulator.run(args)
    if args.command == "replay":
        from drivers.eeg import replay

        return replay.run(args)
    if args.command == "record":
        return cmd_record(args)
    if args.command == "protocol":
        from protocols import check as protocol_check

        return protocol_check.run(args)
    if args.command == "study":
        from app.cli.study_cmd import cmd_study

        return cmd_study(args)
    if args.command == "demo":
        return cmd_demo(args)
    if args.command in ("report", "export-bids", "browse"):
        from app.cli import results_cmds

        return results_cmds.run(args)
    if args.command in ("train", "finetune", "evaluate", "models", "import", "simulate", "replay-decisions"):
        from app.cli import decoder_cmds as decoder_cli

        return decoder_cli.run(args)
    if args.command == "gui":
        if args.headsets is None:
            parser.error("gui needs --headsets SERIAL1,SERIAL2 (or use `mi-teleop demo`)")
        return run_gui(args)
    parser.error(f"unknown command {args.command}")
    return EXIT_USAGE


# ---- record ---------------------------------------------------------------------------------
def cmd_record(args) -> int:
    from app.session.live import LiveSession
    from app.storage.db import DatabaseError, validate_code

    if args.headsets is None:
        print("record: --headsets SERIAL1,SERIAL2 is required", file=sys.stderr)
        return EXIT_USAGE
    if args.participant:
        try:
            validate_code(args.participant)
        except ValueError as e:
            print(f"record: {e}", file=sys.stderr)
            return EXIT_USAGE
    if int(round(args.seconds * unicorn.SFREQ)) < 1:
        print(
            f"record: --seconds {args.seconds:g} is shorter than one sample ({1000 / unicorn.SFREQ:g} ms at "
            f"{unicorn.SFREQ:g} Hz)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    if args.out is not None:
        existing = next((p for p in (args.out, *args.out.parents) if p.exists()), None)
        if existing is not None and not existing.is_dir():
            print(f"record: --out {args.out}: {existing} is a file, not a folder", file=sys.stderr)
            return EXIT_USAGE
    try:
        live = LiveSession(args.headsets, args.data_dir, out_dir=args.out, command="mi-teleop record").start()
    except DataDirError as e:
        print(f"record: {e}", file=sys.stderr)
        return EXIT_USAGE
    except DatabaseError as e:
        print(f"record: {e}", file=sys.stderr)
        return 1
    for row in live.recovered:
        print(f"record: {row['path']}: {row['message']}", file=sys.stderr)
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.connect_timeout:
            st = live.acq.status()
            if all(s.state == "connected" for s in st) and live.acq.end >= 2 * unicorn.SFREQ:
                break
            if any(s.state == "error" for s in st):
                break
            time.sleep(0.1)
        st = live.acq.status()
        for s in st:
            if s.state != "connected":
                print(f"record: device {s.device + 1} ({s.serial}) is {s.state}: {s.message}", file=sys.stderr)
        if not any(s.state == "connected" for s in st):
            print("record: no headset stream found; nothing recorded", file=sys.stderr)
            return 1
        report = live.quality()
        bad = [q for q in report if not q.good]
        print("signal check: " + " ".join(f"{q.channel}:{'ok' if q.good else q.verdict}" for q in report))
        if bad and not args.yes:
            if sys.stdin.isatty():
                answer = input(f"{len(bad)} electrode(s) fail the signal check. Record anyway? [y/N] ")
                if answer.strip().lower() not in ("y", "yes"):
                    print("record: not started", file=sys.stderr)
                    return 1
            else:
                print(
                    f"record: {len(bad)} electrode(s) fail the signal check "
                    f"({', '.join(q.channel for q in bad)}); pass --yes to record anyway",
                    file=sys.stderr,
                )
                return 1
        rec = live.start_recording(participant=args.participant, day_index=args.day, report=report)
        print(f"recording to {rec.path}", flush=True)
        rec.stop_at(int(round(args.seconds * unicorn.SFREQ)))
        t0 = time.monotonic()
        try:
            while not rec.wait(0.1) and not stop["flag"]:
                if time.monotonic() - t0 > args.seconds + args.connect_timeout:
                    print("record: the headsets stopped delivering samples", file=sys.stderr)
                    break
        except KeyboardInterrupt:
            pass
        result = live.stop_recording()
        if result.error:
            print(f"record: {result.error}", file=sys.stderr)
            print(f"record: {result.n_samples / unicorn.SFREQ:.1f} s are safely in {result.path}", file=sys.stderr)
            return 1
        print(
            f"saved {result.path}: {result.n_samples} samples ({result.n_samples / unicorn.SFREQ:.1f} s), "
            f"{len(result.gaps)} gap(s), sha256 {result.sha256[:12]}…"
        )
        return 0
    finally:
        live.close()


# ---- GUI ------------------------------------------------------------------------------------
def run_gui(args, on_exit=None) -> int:
    from PySide6 import QtWidgets

    from app.session.live import LiveSession
    from app.storage.db import DatabaseError
    from app.windows.main_window import ResearcherWindow
    from app.windows.qt_loop import run_event_loop

    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    app.setApplicationName("mi-teleop")
    try:
        live = LiveSession(args.headsets, args.data_dir, command="mi-teleop gui").start()
    except (DatabaseError, DataDirError) as e:
        QtWidgets.QMessageBox.critical(None, "mi-teleop", str(e))
        print(f"mi-teleop: {e}", file=sys.stderr)
        return EXIT_USAGE if isinstance(e, DataDirError) else 1
    win = ResearcherWindow(live, participant_screen=args.participant_screen)
    win.show()
    if args.participant_screen is not None:
        win.show_participant_action.setChecked(True)

    def screenshot():
        if args.screenshot:
            args.screenshot.parent.mkdir(parents=True, exist_ok=True)
            win.grab().save(str(args.screenshot))

    try:
        return run_event_loop(app, win, quit_after=args.quit_after, before_close=screenshot)
    finally:
        live.close()
        if on_exit:
            on_exit()


def cmd_demo(args) -> int:
    """A study day of demo.yaml on the simulated participant, robot and camera (a new session
    each time; the researcher clicks through it)."""
    from app.cli.study_cmd import cmd_study

    args.protocol = args.protocol or "demo"
    args.participant, args.day, args.sim, args.new_session = "D01", 0, True, True
    args.autopilot = getattr(args, "autopilot", False)
    return cmd_study(args)


if __name__ == "__main__":
    sys.exit(main())
