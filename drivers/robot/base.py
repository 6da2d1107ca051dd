"""The robot interface shared by the simulated robot and the Unitree Go1 driver.

A :class:`Robot` is a :class:`protocols.commands.CommandSink`: the app calls
``robot.command(cmd, source)`` with one of the paper's four commands (stand, walk forward,
yaw left, yaw right) and reads back :meth:`Robot.state`. Speeds are not part of a command;
they are the robot's :class:`RobotLimits` (one forward speed, one yaw rate), as in the paper.

Safety semantics (every implementation must keep them)
------------------------------------------------------
Command timeout
    A command holds only while it is refreshed: the app sends the current command
    continuously (every app tick, ~10-50 Hz). If no ``command()`` call arrives within
    ``command_timeout`` seconds (default 0.5 s) a moving robot stands by itself. The Go1's
    high-level controller has the same behaviour (it stands when its UDP commands stop), so a
    crashed or frozen app never leaves the robot walking. A driver for the real robot may keep
    its link alive at a steady rate (the Go1 driver sends at 50 Hz), but it repeats the last
    command for at most ``command_timeout`` after the last ``command()`` and then sends stand.
Emergency stop
    :meth:`Robot.emergency_stop` stops the robot at once (the Go1 goes to damping mode and
    lowers itself; the simulator stops dead) and *latches*: every ``command()`` is ignored,
    whatever its source, until :meth:`Robot.rearm` is called. After ``rearm()`` the robot
    stands and waits for commands.
Close
    :meth:`Robot.close` makes the robot stand first, then releases the link. It is
    idempotent; commands after ``close()`` are ignored. ``with robot: ...`` closes on exit.
Invalid input
    ``command()`` accepts a :class:`RobotCommand` or its string value; anything else raises
    ``ValueError`` before anything is sent.

Sources (``command(cmd, source)``) are those of :class:`~protocols.commands.CommandSink`
(``"cue"``, ``"decoder"``, ``"idle"``, ``"safety"``); the robot itself uses ``"timeout"``
for the stand it decides on after a command timeout and ``"estop"`` for an emergency stop,
so logged trajectories say why the robot stopped.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

from protocols.commands import RobotCommand

#: seconds a command holds without being refreshed before the robot stands by itself
DEFAULT_COMMAND_TIMEOUT = 0.5
#: source recorded for the robot's own stand after a command timeout
TIMEOUT_SOURCE = "timeout"
#: source recorded for an emergency stop
ESTOP_SOURCE = "estop"

MODES = ("stand", "walk", "damp")


@dataclass(frozen=True)
class RobotLimits:
    """The robot's speeds: ``forward`` (m/s) while walking forward, ``yaw_rate`` (rad/s) while
    turning in place.

    Values above the hard limits (:attr:`MAX_FORWARD` 0.5 m/s, :attr:`MAX_YAW_RATE` 1.0 rad/s,
    safe indoor speeds for a Go1 next to people) raise ``ValueError`` naming the limit, as do
    negative or non-finite values: a speed nobody asked for is never used silently (the
    ``--forward-speed``/``--yaw-rate`` options refuse them before anything starts). Zero is
    allowed (e.g. a turn-only study)."""

    forward: float = 0.3
    yaw_rate: float = 0.6

    MAX_FORWARD: ClassVar[float] = 0.5
    MAX_YAW_RATE: ClassVar[float] = 1.0

    def __post_init__(self):
        for name, hard in (("forward", self.MAX_FORWARD), ("yaw_rate", self.MAX_YAW_RATE)):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"RobotLimits.{name} must be a number, not {value!r}") from None
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"RobotLimits.{name} must be a finite number >= 0, not {value!r}")
            if value > hard:
                unit = "m/s" if name == "forward" else "rad/s"
                raise ValueError(f"RobotLimits.{name} {value:g} {unit} is above the hard limit of {hard:g} {unit}")
            object.__setattr__(self, name, value)

    def velocity(self, command: RobotCommand) -> tuple[float, float]:
        """Target ``(v, yaw_rate)`` of a command: forward -> ``(forward, 0)``, yaw_left ->
        ``(0, +yaw_rate)`` (counter-clockwise), yaw_right -> ``(0, -yaw_rate)``, stand -> 0."""
        command = RobotCommand(command)
        if command is RobotCommand.FORWARD:
            return self.forward, 0.0
        if command is RobotCommand.YAW_LEFT:
            return 0.0, self.yaw_rate
        if command is RobotCommand.YAW_RIGHT:
            return 0.0, -self.yaw_rate
        return 0.0, 0.0


@dataclass(frozen=True)
class RobotState:
    """One snapshot of the robot.

    Pose ``x``, ``y`` (m) and ``heading`` (rad, counter-clockwise from +x, wrapped to
    (-pi, pi]) in the robot's odometry frame (the simulator's arena frame). ``v`` (m/s, along
    the heading) and ``yaw_rate`` (rad/s, + = counter-clockwise) are *measured*, so ``v`` is 0
    while the robot walks into a wall. ``mode``: ``"stand"``, ``"walk"`` or ``"damp"`` (after an
    emergency stop). ``command``/``source``: the command in force and why (a timeout or an
    emergency stop makes it ``STAND``). ``estopped``: the emergency stop is latched.
    ``link_ok``: the robot is reachable. ``battery`` in %. ``bumped``: the last motion was
    blocked by a wall or an obstacle. ``t``: ``time.monotonic()`` of the snapshot (the
    simulator's own clock when it is stepped by hand)."""

    x: float
    y: float
    heading: float
    v: float
    yaw_rate: float
    mode: str
    command: RobotCommand
    estopped: bool
    link_ok: bool
    battery: float
    bumped: bool
    t: float
    source: str = ""

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.x, self.y, self.heading


class Robot(ABC):
    """A quadruped the app can command (a :class:`~protocols.commands.CommandSink`).

    See the module docstring for the safety semantics every implementation keeps."""

    #: seconds a command holds without being refreshed (implementations may set it per instance)
    command_timeout: float = DEFAULT_COMMAND_TIMEOUT

    @abstractmethod
    def command(self, command: RobotCommand, source: str) -> None:
        """Apply (or refresh) ``command``; ignored while the emergency stop is latched or after
        :meth:`close`. Raises ``ValueError`` for an unknown command."""

    def stand(self, source: str = "safety") -> None:
        """Stand now (a stand needs no refreshing)."""
        self.command(RobotCommand.STAND, source)

    @abstractmethod
    def emergency_stop(self) -> None:
        """Stop at once and latch: every command is ignored until :meth:`rearm`."""

    @abstractmethod
    def rearm(self) -> None:
        """Release the emergency stop; the robot stands and waits for commands."""

    @abstractmethod
    def state(self) -> RobotState:
        """The latest state (non-blocking, thread-safe)."""

    @abstractmethod
    def close(self) -> None:
        """Stand, then release the link (idempotent)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def wrap_angle(angle: float) -> float:
    """An angle wrapped to (-pi, pi]."""
    a = math.fmod(angle + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi
