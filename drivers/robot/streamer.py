"""Sends the intended command to the robot continuously, and stops when the app stops.

The robot holds a command only while it is refreshed (``Robot.command_timeout``, 0.5 s). The
:class:`CommandStreamer` is the app's :class:`~protocols.commands.CommandSink`: the study sets
the intended command when it changes, and the streamer's own thread repeats it at ``rate_hz``.
The GUI thread proves it is alive with :meth:`heartbeat`; when no heartbeat came for
``stall_after`` seconds (a frozen or crashed app) the streamer stops sending, so the robot's own
timeout makes it stand. Closing sends an explicit stand first.

A command may carry a ``hold`` (seconds): the decoder's commands hold until shortly after the next
decision is due, so a stalled or dead decoder thread makes the robot stand (source ``"safety"``,
counted in :attr:`CommandStreamer.expired`) within ``hold`` of its last decision, even while the
GUI thread is alive and beating.
"""

from __future__ import annotations

import threading
import time

from protocols.commands import RobotCommand


class CommandStreamer:
    def __init__(self, robot, rate_hz: float = 20.0, stall_after: float = 0.5):
        self.robot = robot
        self.period = 1.0 / rate_hz
        self.stall_after = stall_after
        self._command = RobotCommand.STAND
        self._source = "idle"
        self._expires = float("inf")
        self.expired = 0
        self._lock = threading.Lock()
        self._beat = time.monotonic()
        self._stop = threading.Event()
        self.stalled = False
        self.sent = 0
        self._thread = threading.Thread(target=self._run, name="robot-commands", daemon=True)
        self._thread.start()

    def command(self, command: RobotCommand, source: str, hold: float | None = None) -> None:
        """Make ``command`` the one sent (at once, then repeated); with ``hold`` it turns into a
        stand unless it is given again within ``hold`` seconds."""
        with self._lock:
            self._command, self._source = RobotCommand(command), source
            self._expires = float("inf") if hold is None else time.monotonic() + float(hold)
            self._send_locked()

    def heartbeat(self) -> None:
        self._beat = time.monotonic()

    @property
    def current(self) -> tuple[RobotCommand, str]:
        with self._lock:
            return self._command, self._source

    def _send_locked(self) -> None:
        """Hand the current command to the robot. Called with the lock held, so a command set by
        another thread (a stand) can never be overtaken by an older one this thread read first."""
        self.robot.command(self._command, self._source)
        self.sent += 1

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            if time.monotonic() - self._beat > self.stall_after:
                self.stalled = True  # the app is not alive: let the robot's timeout stand it
                continue
            self.stalled = False
            with self._lock:
                if time.monotonic() > self._expires:  # the decoder did not refresh its command
                    self._expires = float("inf")
                    if self._command is not RobotCommand.STAND:
                        self._command, self._source = RobotCommand.STAND, "safety"
                        self.expired += 1
                try:
                    self._send_locked()
                except Exception:  # the link is gone: the robot stands by itself
                    pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        try:
            self.robot.command(RobotCommand.STAND, "safety")
        except Exception:
            pass
