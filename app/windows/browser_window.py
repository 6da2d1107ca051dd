"""The study browser window and its command, ``mi-teleop browse --data-dir DIR``: a read-only look at
a study's participants, days, sessions, runs, models and notes (it never writes the database)."""
from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from PySide6 import QtCore, QtGui, QtWidgets

from widgets.study_browser import StudyBrowser

from app.paths import add_data_dir_argument, read_data_dir
from app.results.browser_model import StudyBrowserError, StudyCatalog


class BrowserWindow(QtWidgets.QMainWindow):
    """``source``: a :class:`StudyCatalog`, or a data folder / database path to open one (raises
    :class:`StudyBrowserError` when it cannot be browsed)."""

    def __init__(self, source, parent=None):
        super().__init__(parent)
        self.catalog = source if isinstance(source, StudyCatalog) else StudyCatalog(source)
        self.setWindowTitle(f"mi-teleop — study browser (read-only) — {self.catalog.data_dir}")
        self.resize(1200, 700)
        self.browser = StudyBrowser()
        self.setCentralWidget(self.browser)
        reload_action = QtGui.QAction("Reload", self)
        reload_action.setShortcut(QtGui.QKeySequence(QtGui.QKeySequence.StandardKey.Refresh))
        reload_action.setToolTip("read the database again (a session in progress goes on)")
        reload_action.triggered.connect(self.reload)
        self.addAction(reload_action)
        self.path_label = QtWidgets.QLabel(f"{self.catalog.db_path} · read-only · F5 reloads")
        self.statusBar().addWidget(self.path_label)
        self.browser.load(self.catalog)

    def reload(self) -> None:
        try:
            self.catalog = StudyCatalog(self.catalog.db_path)
        except StudyBrowserError as e:
            self.statusBar().showMessage(str(e))
            return
        self.browser.load(self.catalog)


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "browse", help="browse a study read-only: participants, days, sessions, runs, models, notes",
        description="Opens the study browser on a data folder. It only reads: the database, its "
        "recordings and models are left exactly as they are, even for a finished study.")
    add_data_dir_argument(p)
    p.add_argument("--session", type=int, default=None, metavar="ID", help="select this session first")
    p.add_argument("--quit-after", type=float, default=None, metavar="S", help=argparse.SUPPRESS)
    p.add_argument("--screenshot", type=Path, default=None, metavar="PNG", help=argparse.SUPPRESS)
    return p


def run(args) -> int:
    data_dir = read_data_dir(args.data_dir)
    try:
        catalog = StudyCatalog(data_dir)
    except StudyBrowserError as e:
        print(f"browse: {e}", file=sys.stderr)
        return 1
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    app.setApplicationName("mi-teleop")
    win = BrowserWindow(catalog)
    session = getattr(args, "session", None)
    if session is not None:
        try:
            win.browser.select_session(session)
        except KeyError as e:
            print(f"browse: {e.args[0]}", file=sys.stderr)
    win.show()
    if getattr(args, "quit_after", None):
        def finish():
            if args.screenshot:
                args.screenshot.parent.mkdir(parents=True, exist_ok=True)
                win.grab().save(str(args.screenshot))
            win.close()
        QtCore.QTimer.singleShot(int(args.quit_after * 1000), finish)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: win.close())
    tick = QtCore.QTimer()  # let Python see signals while Qt's event loop runs
    tick.timeout.connect(lambda: None)
    tick.start(200)
    return app.exec()
