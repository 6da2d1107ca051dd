"""``mi-teleop gui``: the researcher window on the two Unicorn LSL streams."""

from __future__ import annotations

import sys

from app.cli.options import EXIT_USAGE, add_gui_options, add_headsets
from app.paths import DataDirError, add_data_dir_argument


def add_parser(sub) -> None:
    p = sub.add_parser(
        "gui",
        help="the researcher window on real headsets",
        description="Opens the researcher window on the two Unicorn LSL streams.",
    )
    add_data_dir_argument(p)
    add_headsets(p, default=None)
    add_gui_options(p)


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
