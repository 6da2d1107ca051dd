"""The study browser window (``mi-teleop browse --data-dir DIR``, whose options are in
:mod:`app.cli.results_cmds`): a read-only look at a study's participants, days, sessions, runs,
models and notes (it never writes the database)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

from PySide6 import QtGui, QtWidgets

from app.results.browser_model import StudyBrowserError, StudyCatalog
from app.windows.qt_loop import run_event_loop
from widgets.study_browser import StudyBrowser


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


def show_browser(
    catalog: StudyCatalog,
    session: int | None = None,
    quit_after: float | None = None,
    screenshot: Path | None = None,
    warn: Callable[[str], None] | None = None,
) -> int:
    """Open the browser window on ``catalog`` and run Qt's event loop until it is closed (its exit
    code). ``session``: select this session first (when there is none, ``warn`` gets the message and
    the window opens anyway); ``quit_after`` seconds: close by itself, first saving the window to the
    ``screenshot`` PNG when given; SIGINT and SIGTERM close it."""
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    app.setApplicationName("mi-teleop")
    win = BrowserWindow(catalog)
    if session is not None:
        try:
            win.browser.select_session(session)
        except KeyError as e:
            if warn is not None:
                warn(e.args[0])
    win.show()

    def save_screenshot():
        if screenshot:
            screenshot.parent.mkdir(parents=True, exist_ok=True)
            win.grab().save(str(screenshot))

    return run_event_loop(app, win, quit_after=quit_after, before_close=save_screenshot)
