"""Qt's event loop for a command's main window: Ctrl+C and SIGTERM close the window (so its
``closeEvent`` shuts down what it runs, the robot standing first), and an optional timer closes
it after some seconds (the tests' and screenshots' ``--quit-after``)."""

from __future__ import annotations

import signal

from PySide6 import QtCore

#: how often Python gets the interpreter while Qt's event loop runs, to see a signal (ms)
SIGNAL_POLL_MS = 200


def run_event_loop(app, window, quit_after: float | None = None, before_close=None) -> int:
    """Run ``app``'s event loop until it quits (the last window closed); returns its exit code.

    SIGINT and SIGTERM close ``window``. Python only runs a signal handler when it gets the
    interpreter back, so a no-op timer returns to Python every :data:`SIGNAL_POLL_MS`.
    ``quit_after`` (seconds): then ``before_close()`` is called (e.g. screenshots) and the window
    closed."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: window.close())
    tick = QtCore.QTimer()
    tick.timeout.connect(lambda: None)
    tick.start(SIGNAL_POLL_MS)
    if quit_after:

        def finish():
            if before_close is not None:
                before_close()
            window.close()

        QtCore.QTimer.singleShot(int(quit_after * 1000), finish)
    try:
        return app.exec()
    finally:
        tick.stop()
