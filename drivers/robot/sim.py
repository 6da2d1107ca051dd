"""A simulated Go1: a kinematic unicycle in a small walled room with a few boxes.

:class:`SimulatedRobot` implements :class:`~drivers.robot.base.Robot` (so it is a
:class:`~protocols.commands.CommandSink`) and keeps its safety semantics: a command that is
not refreshed within ``command_timeout`` (0.5 s) makes it stand, and the emergency stop
latches until :meth:`~SimulatedRobot.rearm`. :class:`Arena` describes the room and is also
what :class:`drivers.video.simcam.SimulatedCamera` renders.

Model
-----
* Pose ``(x, y, heading)`` in the arena frame (m, rad; heading counter-clockwise from +x).
  The robot is a disc of radius ``radius`` (0.25 m).
* Each command gives target velocities (:meth:`RobotLimits.velocity`): forward ->
  ``v = limits.forward``, yaw_left -> ``+limits.yaw_rate`` (counter-clockwise), yaw_right ->
  ``-limits.yaw_rate``, stand -> 0. The gait follows its target with a first-order lag
  (time constant ``tau`` = 0.2 s; below 5 mm/s and 0.01 rad/s it snaps to 0, so a stand is
  complete ~0.8 s after walking at 0.3 m/s and the speed is < 0.03 m/s after 0.5 s).
* Motion is integrated in sub-steps of at most 10 ms (5 mm at the hard speed limit, far less
  than the robot's radius, so nothing tunnels). A sub-step that would make the disc overlap
  a wall or a box is resolved by sliding: the robot moves as far as it can along x and y
  separately (to contact, by bisection) and keeps whichever order gets it further along its
  heading, so the velocity component into the obstacle is removed and the one along it is
  kept. ``bumped`` is then True until a motion goes through unblocked. The gait speed is
  kept (legs keep trotting against a wall, as a Go1's do); the *measured* ``v`` in the state
  is the actual displacement along the heading, so it is 0 head-on against a wall.
* Rotation in place is never blocked (the footprint is a disc).
* The battery drains linearly (``battery_drain_per_min``, 0.5 %/min).
* Emergency stop: velocities go to 0 at once, mode ``"damp"``, commands ignored until
  :meth:`~SimulatedRobot.rearm`.
* :meth:`~SimulatedRobot.set_link` simulates a lost link: commands are dropped (so the
  timeout stands the robot) and ``link_ok`` is False.

Time
----
``realtime=True`` (default): a daemon thread steps the model at 100 Hz with ``dt`` from
``time.monotonic()``; ``state().t`` is monotonic time. ``realtime=False``: no thread; the
caller advances the simulation with :meth:`~SimulatedRobot.step`; the clock starts at
``t0`` and only moves in ``step`` (commands are stamped with that clock, so command timeouts
are exact and tests need not sleep). Apart from the thread's timing the model is
deterministic.

Trajectory
----------
:meth:`~SimulatedRobot.trajectory` returns ``(t, x, y, heading, command, source)`` tuples:
one every ``log_interval`` (50 ms) of simulated time and one at every change of command, at
most ``max_trajectory`` (100 000, over an hour at 20 Hz) of the most recent.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

from protocols.commands import RobotCommand

from .base import (
    DEFAULT_COMMAND_TIMEOUT,
    ESTOP_SOURCE,
    TIMEOUT_SOURCE,
    Robot,
    RobotLimits,
    RobotState,
    wrap_angle,
)

Color = tuple[int, int, int]

#: integration sub-step (s)
MAX_SUBSTEP = 0.01
#: the thread's rate (Hz)
THREAD_HZ = 100.0
_BISECT_ITERATIONS = 8


@dataclass(frozen=True)
class Box:
    """An axis-aligned box obstacle: ``x0 < x1``, ``y0 < y1`` (m), ``height`` (m), RGB colour.

    The camera draws the box's sides only; keep ``height`` above the camera (0.3 m)."""

    x0: float
    y0: float
    x1: float
    y1: float
    color: Color = (200, 60, 50)
    height: float = 0.6
    name: str = ""

    def __post_init__(self):
        if not (self.x1 > self.x0 and self.y1 > self.y0 and self.height > 0):
            raise ValueError(f"degenerate box {self}")

    @property
    def center(self) -> tuple[float, float]:
        return (self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2

    def distance(self, x: float, y: float) -> float:
        """Distance from a point to the box (0 inside)."""
        dx = max(self.x0 - x, 0.0, x - self.x1)
        dy = max(self.y0 - y, 0.0, y - self.y1)
        return math.hypot(dx, dy)


#: the default room's boxes: ahead-left, right of centre, far left; the straight line from the
#: start pose to the far wall (y = 2 m) is clear
DEFAULT_OBSTACLES: tuple[Box, ...] = (
    Box(2.2, 2.6, 2.7, 3.1, color=(200, 55, 45), height=0.6, name="red"),
    Box(3.5, 0.7, 4.0, 1.2, color=(45, 165, 70), height=0.5, name="green"),
    Box(4.6, 2.5, 5.1, 3.0, color=(50, 90, 210), height=0.8, name="blue"),
)


@dataclass(frozen=True)
class Arena:
    """A rectangular room ``[0, width] x [0, height]`` (m) with walls ``wall_height`` high and
    axis-aligned box obstacles; ``start`` is the robot's initial pose ``(x, y, heading)``."""

    width: float = 6.0
    height: float = 4.0
    obstacles: tuple[Box, ...] = DEFAULT_OBSTACLES
    wall_color: Color = (196, 188, 170)
    wall_height: float = 2.0
    start: tuple[float, float, float] = (0.6, 2.0, 0.0)
    floor_colors: tuple[Color, Color] = ((122, 116, 106), (98, 93, 85))
    ceiling_color: Color = (222, 224, 228)

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0 or self.wall_height <= 0:
            raise ValueError(f"degenerate arena {self.width} x {self.height} m")
        object.__setattr__(self, "obstacles", tuple(self.obstacles))

    @classmethod
    def empty(cls, width: float = 6.0, height: float = 4.0, **kw) -> Arena:
        """A room without obstacles."""
        kw.setdefault("start", (0.6, height / 2, 0.0))
        return cls(width=width, height=height, obstacles=(), **kw)

    def free(self, x: float, y: float, radius: float = 0.0) -> bool:
        """True where a disc of ``radius`` at ``(x, y)`` touches neither the walls nor a box."""
        if not (radius <= x <= self.width - radius and radius <= y <= self.height - radius):
            return False
        for b in self.obstacles:
            if b.distance(x, y) < radius or (radius == 0 and b.x0 < x < b.x1 and b.y0 < y < b.y1):
                return False
        return True


class SimulatedRobot(Robot):
    """The simulated Go1 (see the module docstring for the model).

    ``pose`` overrides ``arena.start``; it must be free (``ValueError`` otherwise)."""

    def __init__(
        self,
        arena: Arena | None = None,
        *,
        limits: RobotLimits | None = None,
        command_timeout: float = DEFAULT_COMMAND_TIMEOUT,
        radius: float = 0.25,
        tau: float = 0.2,
        pose: tuple[float, float, float] | None = None,
        realtime: bool = True,
        t0: float | None = None,
        battery: float = 100.0,
        battery_drain_per_min: float = 0.5,
        log_interval: float = 0.05,
        max_trajectory: int = 100_000,
    ):
        if command_timeout <= 0:
            raise ValueError("command_timeout must be > 0")
        if tau <= 0 or radius <= 0:
            raise ValueError("tau and radius must be > 0")
        self.arena = arena if arena is not None else Arena()
        self.limits = limits if limits is not None else RobotLimits()
        self.command_timeout = float(command_timeout)
        self.radius = float(radius)
        self.tau = float(tau)
        self.realtime = bool(realtime)
        self.battery_drain_per_min = float(battery_drain_per_min)
        self.log_interval = float(log_interval)
        self._lock = threading.RLock()
        self._t = time.monotonic() if (realtime or t0 is None) else float(t0)
        x, y, h = pose if pose is not None else self.arena.start
        self._check_free(x, y)
        self._x, self._y, self._h = float(x), float(y), wrap_angle(float(h))
        self._v_gait = 0.0  # the gait's speed (follows the command's target)
        self._w = 0.0  # yaw rate
        self._v_meas = 0.0  # measured speed along the heading
        self._cmd = RobotCommand.STAND
        self._source = "idle"
        self._t_cmd = self._t  # when the command in force was last refreshed
        self._estopped = False
        self._link_ok = True
        self._closed = False
        self._bumped = False
        self.bump_count = 0  # sub-steps that were blocked
        self.ignored_commands = 0
        self._battery = float(battery)
        self._traj: deque = deque(maxlen=int(max_trajectory))
        self._t_logged = -math.inf
        self._log()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self.realtime:
            self._thread = threading.Thread(target=self._run, name="SimulatedRobot", daemon=True)
            self._thread.start()

    # ----------------------------------------------------------------- Robot interface

    def command(self, command: RobotCommand, source: str) -> None:
        command = RobotCommand(command)
        with self._lock:
            if self._closed or self._estopped or not self._link_ok:
                self.ignored_commands += 1
                return
            self._t_cmd = self._now()
            if command is not self._cmd or source != self._source:
                self._cmd, self._source = command, str(source)
                self._log(force=True)

    def emergency_stop(self) -> None:
        with self._lock:
            self._estopped = True
            self._v_gait = self._w = self._v_meas = 0.0
            self._cmd, self._source = RobotCommand.STAND, ESTOP_SOURCE
            self._log(force=True)

    def rearm(self) -> None:
        with self._lock:
            if not self._estopped:
                return
            self._estopped = False
            self._cmd, self._source = RobotCommand.STAND, "safety"
            self._t_cmd = self._now()
            self._log(force=True)

    def state(self) -> RobotState:
        with self._lock:
            if self._estopped:
                mode = "damp"
            elif self._cmd is not RobotCommand.STAND or self._v_gait != 0.0 or self._w != 0.0:
                mode = "walk"
            else:
                mode = "stand"
            return RobotState(
                x=self._x,
                y=self._y,
                heading=self._h,
                v=self._v_meas,
                yaw_rate=self._w,
                mode=mode,
                command=self._cmd,
                estopped=self._estopped,
                link_ok=self._link_ok and not self._closed,
                battery=self._battery,
                bumped=self._bumped,
                t=self._t,
                source=self._source,
            )

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            if not self._estopped:
                self._cmd, self._source = RobotCommand.STAND, "safety"
            # a closed simulation no longer integrates: stand completely now
            self._v_gait = self._w = self._v_meas = 0.0
            self._log(force=True)
            self._closed = True
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)

    # ----------------------------------------------------------------- extras

    @property
    def closed(self) -> bool:
        return self._closed

    def pose(self) -> tuple[float, float, float]:
        """``(x, y, heading)`` now (what :class:`~drivers.video.simcam.SimulatedCamera` needs)."""
        with self._lock:
            return self._x, self._y, self._h

    def set_link(self, ok: bool) -> None:
        """Simulate losing (``False``) or regaining the link: while it is lost, commands are
        dropped, so the command timeout stands the robot."""
        with self._lock:
            self._link_ok = bool(ok)

    def reset(self, pose: tuple[float, float, float] | None = None) -> None:
        """Put the robot at ``pose`` (default ``arena.start``), standing still; the emergency
        stop stays as it is. ``ValueError`` if the pose is not free."""
        x, y, h = pose if pose is not None else self.arena.start
        self._check_free(x, y)
        with self._lock:
            self._x, self._y, self._h = float(x), float(y), wrap_angle(float(h))
            self._v_gait = self._w = self._v_meas = 0.0
            self._bumped = False
            if not self._estopped:
                self._cmd, self._source = RobotCommand.STAND, "idle"
            self._log(force=True)

    def trajectory(self) -> list[tuple[float, float, float, float, RobotCommand, str]]:
        """The logged path, oldest first: ``(t, x, y, heading, command, source)``."""
        with self._lock:
            return list(self._traj)

    def clear_trajectory(self) -> None:
        with self._lock:
            self._traj.clear()
            self._log(force=True)

    def step(self, dt: float) -> RobotState:
        """Advance the simulation by ``dt`` seconds (``realtime=False`` only; the thread does it
        otherwise) and return the new state."""
        if self.realtime:
            raise RuntimeError("step() drives a SimulatedRobot(realtime=False); this one has its own thread")
        self._advance(float(dt))
        return self.state()

    # ----------------------------------------------------------------- internals

    def _now(self) -> float:
        return time.monotonic() if self.realtime else self._t

    def _check_free(self, x: float, y: float) -> None:
        if not self.arena.free(x, y, self.radius):
            raise ValueError(f"pose ({x:.2f}, {y:.2f}) is inside a wall or an obstacle")

    def _log(self, force: bool = False) -> None:
        if force or self._t - self._t_logged >= self.log_interval - 1e-9:
            self._traj.append((self._t, self._x, self._y, self._h, self._cmd, self._source))
            self._t_logged = self._t

    def _run(self) -> None:
        period = 1.0 / THREAD_HZ
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                if self._stop.wait(delay):
                    break
            else:
                next_t = time.monotonic()  # fell behind: do not try to catch up tick by tick
            with self._lock:
                if self._closed:
                    break
                self._advance(time.monotonic() - self._t)

    def _advance(self, dt: float) -> None:
        with self._lock:
            if self._closed or not dt > 0:
                return
            t_end = self._t + dt
            while self._t < t_end - 1e-12:
                h = min(MAX_SUBSTEP, t_end - self._t)
                self._substep(h)
            self._t = t_end

    def _substep(self, h: float) -> None:
        self._t += h
        if (
            not self._estopped
            and self._cmd is not RobotCommand.STAND
            and self._t - self._t_cmd > self.command_timeout + 1e-9
        ):
            self._cmd, self._source = RobotCommand.STAND, TIMEOUT_SOURCE
            self._log(force=True)
        if self._estopped:
            v_target, w_target = 0.0, 0.0
            self._v_gait = self._w = 0.0
        else:
            v_target, w_target = self.limits.velocity(self._cmd)
            a = 1.0 - math.exp(-h / self.tau)
            self._v_gait += (v_target - self._v_gait) * a
            self._w += (w_target - self._w) * a
            if v_target == 0.0 and abs(self._v_gait) < 0.005:
                self._v_gait = 0.0
            if w_target == 0.0 and abs(self._w) < 0.01:
                self._w = 0.0
        h_mid = self._h + 0.5 * self._w * h
        self._h = wrap_angle(self._h + self._w * h)
        if self._v_gait != 0.0:
            ux, uy = math.cos(h_mid), math.sin(h_mid)
            nx, ny, blocked = self._move(self._x, self._y, self._v_gait * h * ux, self._v_gait * h * uy)
            self._v_meas = ((nx - self._x) * ux + (ny - self._y) * uy) / h
            self._x, self._y = nx, ny
            if blocked:
                self.bump_count += 1
            self._bumped = blocked
        else:
            self._v_meas = 0.0
        self._battery = max(0.0, self._battery - self.battery_drain_per_min * h / 60.0)
        self._log()

    def _free(self, x: float, y: float) -> bool:
        return self.arena.free(x, y, self.radius)

    def _reach(self, x: float, y: float, dx: float, dy: float) -> tuple[float, float]:
        """The farthest free point on the segment from the free point (x, y) along (dx, dy)."""
        if self._free(x + dx, y + dy):
            return x + dx, y + dy
        lo, hi = 0.0, 1.0
        for _ in range(_BISECT_ITERATIONS):
            mid = 0.5 * (lo + hi)
            if self._free(x + mid * dx, y + mid * dy):
                lo = mid
            else:
                hi = mid
        return x + lo * dx, y + lo * dy

    def _move(self, x: float, y: float, dx: float, dy: float) -> tuple[float, float, bool]:
        """Move the disc from (x, y) by (dx, dy), sliding along what blocks it."""
        if self._free(x + dx, y + dy):
            return x + dx, y + dy, False
        ax, ay = self._reach(x, y, dx, 0.0)
        ax, ay = self._reach(ax, ay, 0.0, dy)
        bx, by = self._reach(x, y, 0.0, dy)
        bx, by = self._reach(bx, by, dx, 0.0)
        ga = (ax - x) * dx + (ay - y) * dy
        gb = (bx - x) * dx + (by - y) * dy
        return (ax, ay, True) if ga >= gb else (bx, by, True)


__all__ = ["Arena", "Box", "DEFAULT_OBSTACLES", "SimulatedRobot", "RobotLimits", "RobotState"]
