"""A simulated head camera: the first-person view of the simulated Go1, ray cast with numpy.

:class:`SimulatedCamera` is a :class:`~drivers.video.source.VideoSource`. It reads the robot's
pose from a callable (``robot.pose`` or ``robot.state`` of a
:class:`~drivers.robot.sim.SimulatedRobot`, or anything returning ``(x, y, heading)`` or an
object with ``x``, ``y``, ``heading``) and renders the :class:`~drivers.robot.sim.Arena`
(default 640 x 360 at 30 fps in its own thread; :meth:`SimulatedCamera.render` can be
called directly).

Rendering (Wolfenstein-style, vectorised over columns)
------------------------------------------------------
* A pinhole camera ``camera_height`` (0.3 m, a Go1's head camera) above the floor and
  ``camera_offset`` (0.2 m) ahead of the body centre, looking level along the heading;
  horizontal field of view ``fov_deg`` (70 deg), square pixels, horizon at mid-height.
* One ray per column. Each ray's direction has a unit component along the heading, so the
  ray parameter at a hit *is* the perpendicular (fisheye-corrected) depth ``d``; a vertical
  surface from the floor to height ``z`` covers rows ``H/2 - (z - camera_height) f / d`` to
  ``H/2 + camera_height f / d`` (``f`` the focal length in pixels): wall height ~ 1/d.
* Walls (inside of the room rectangle, slab test) and boxes (outside of each box, slab test;
  painted far to near per column, so boxes of different heights occlude correctly; only their
  sides are drawn, so keep boxes taller than the camera). Walls in ``arena.wall_color`` with
  darker panel seams every metre, boxes in their colours with dark vertical edges; faces
  facing +-x are brighter than those facing +-y; everything darkens with distance.
* Floor: a 0.5 m two-tone checkerboard cast per pixel (floor casting), its contrast fading
  with distance (less aliasing near the horizon), so walking forward and turning are visible.
  Ceiling: a flat colour darkening with distance.

A 640 x 360 frame takes ~3-4 ms on a 2-core laptop-class CPU (see ``benchmark``).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.robot.sim import Arena

from .source import Frame, VideoSource

PoseFn = Callable[[], Any]

#: floor tile (m)
FLOOR_TILE = 0.5
#: wall panel width (m) and seam width (m)
WALL_PANEL = 1.0
WALL_SEAM = 0.02
BOX_EDGE = 0.015
#: brightness of faces facing +-x / +-y
FACE_X, FACE_Y = 1.0, 0.8


def _brightness(d: np.ndarray | float) -> np.ndarray | float:
    """Distance shading: 1 at the camera, ~0.6 at 5 m, 0.45 far away."""
    return 0.45 + 0.55 * np.exp(-np.asarray(d) / 4.0)


def _pose_tuple(p: Any) -> tuple[float, float, float]:
    if hasattr(p, "x") and hasattr(p, "heading"):
        return float(p.x), float(p.y), float(p.heading)
    x, y, h = tuple(p)[:3]
    return float(x), float(y), float(h)


class SimulatedCamera(VideoSource):
    """First-person view of an :class:`~drivers.robot.sim.Arena` from ``pose()``."""

    def __init__(
        self,
        pose: PoseFn,
        arena: Arena | None = None,
        *,
        width: int = 640,
        height: int = 360,
        fps: float = 30.0,
        fov_deg: float = 70.0,
        camera_height: float = 0.3,
        camera_offset: float = 0.2,
    ):
        if width < 8 or height < 8:
            raise ValueError("the image must be at least 8 x 8 pixels")
        if not 0 < fps <= 240:
            raise ValueError("fps must be in (0, 240]")
        if not 10 <= fov_deg <= 160:
            raise ValueError("fov_deg must be in [10, 160]")
        self.arena = arena if arena is not None else Arena()
        if not 0 < camera_height < self.arena.wall_height:
            raise ValueError("the camera must be between the floor and the top of the walls")
        self._pose = pose
        self._w, self._h = int(width), int(height)
        self._fps = float(fps)
        self.fov = math.radians(fov_deg)
        self.camera_height = float(camera_height)
        self.camera_offset = float(camera_offset)
        self._lock = threading.Lock()
        self._latest: Frame | None = None
        self._count = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        #: the last exception raised while reading the pose or rendering in the thread
        self.last_error: BaseException | None = None
        self._prepare()

    @classmethod
    def for_robot(cls, robot, **kw) -> SimulatedCamera:
        """The head camera of a :class:`~drivers.robot.sim.SimulatedRobot` (its arena, its pose)."""
        kw.setdefault("arena", robot.arena)
        return cls(robot.pose, **kw)

    # ----------------------------------------------------------------- VideoSource

    @property
    def size(self) -> tuple[int, int]:
        return self._w, self._h

    @property
    def fps(self) -> float:
        return self._fps

    def start(self) -> None:
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                return
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._run, args=(self._stop,), name="SimulatedCamera", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        with self._lock:
            thread, self._thread = self._thread, None
            self._stop.set()
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)

    def latest(self) -> Frame | None:
        with self._lock:
            return self._latest

    @property
    def running(self) -> bool:
        t = self._thread
        return t is not None and t.is_alive()

    def capture(self) -> Frame:
        """Render a frame from the current pose now, make it the latest and return it."""
        t = time.monotonic()
        img = self.render(*_pose_tuple(self._pose()))
        with self._lock:
            frame = Frame(img, self._count, t)
            self._count += 1
            self._latest = frame
        return frame

    def _run(self, stop: threading.Event) -> None:
        period = 1.0 / self._fps
        next_t = time.monotonic()
        while not stop.is_set():
            self.wait_hold(stop)  # no render in the study's quiet windows
            try:
                self.capture()
            except Exception as exc:  # keep the last good frame; the owner sees last_error
                self.last_error = exc
            next_t += period
            now = time.monotonic()
            if next_t < now - period:
                next_t = now  # fell behind: drop frames rather than burst
            stop.wait(max(0.0, next_t - now))

    # ----------------------------------------------------------------- rendering

    def _prepare(self) -> None:
        W, H, a = self._w, self._h, self.arena
        self.focal = (W / 2) / math.tan(self.fov / 2)
        f, hc = self.focal, self.camera_height
        #: lateral offset per column of a ray with unit forward component (+ = left)
        self._lat = (W / 2 - (np.arange(W) + 0.5)) / f
        self._rowc = (np.arange(H, dtype=np.float32) + 0.5)[:, None]
        self._horizon = H / 2
        self._n_top = n_top = H // 2
        rows = np.arange(H) + 0.5
        # background palette: ceiling rows, then floor rows light, then floor rows dark
        up = np.maximum(H / 2 - rows[:n_top], 0.5)
        d_ceil = (a.wall_height - hc) * f / up
        ceil = np.asarray(a.ceiling_color, float)[None, :] * _brightness(d_ceil)[:, None]
        down = rows[n_top:] - H / 2
        self._floor_dist = (hc * f / down).astype(np.float32)
        light, dark = (np.asarray(c, float) for c in a.floor_colors)
        mean, half = (light + dark) / 2, (light - dark) / 2
        k = np.clip(np.exp(-(self._floor_dist - 1.0) / 2.5), 0, 1)[:, None]
        b = _brightness(self._floor_dist)[:, None]
        self._bg_palette = np.clip(np.concatenate([ceil, (mean + half * k) * b, (mean - half * k) * b]), 0, 255).astype(
            np.uint8
        )
        self._n_floor = n_floor = H - n_top
        self._ceil_index = np.broadcast_to(np.arange(n_top)[:, None], (n_top, W))
        self._floor_index = (n_top + np.arange(n_floor))[:, None]
        self._col_index = np.arange(W)
        # boxes as (n, 1) arrays
        obs = a.obstacles
        self._nb = len(obs)
        if obs:
            self._bx0 = np.array([[o.x0] for o in obs])
            self._bx1 = np.array([[o.x1] for o in obs])
            self._by0 = np.array([[o.y0] for o in obs])
            self._by1 = np.array([[o.y1] for o in obs])
            self._bh = np.array([o.height for o in obs])
            self._bcol = np.array([o.color for o in obs], float)
        self._wall_col = np.asarray(a.wall_color, float)

    def _paint(
        self, idx: np.ndarray, top: np.ndarray, bot: np.ndarray, offset: int, valid: np.ndarray | None = None
    ) -> None:
        """Point the column spans ``[top, bot)`` (row coordinates) of the index image at palette
        entries ``offset + column``; only columns where ``valid`` (default all)."""
        c0, c1 = 0, idx.shape[1]
        if valid is not None:
            cols = np.flatnonzero(valid)
            if cols.size == 0:
                return
            c0, c1 = int(cols[0]), int(cols[-1]) + 1
            top = np.where(valid, top, np.inf)[c0:c1]
            bot = np.where(valid, bot, -np.inf)[c0:c1]
            r0 = max(0, int(math.floor(top[valid[c0:c1]].min() - 0.5)))
        else:
            r0 = max(0, int(math.floor(top.min() - 0.5)))
        r1 = min(idx.shape[0], int(math.ceil(bot.max() + 0.5)))
        if r1 <= r0:
            return
        rowc = self._rowc[r0:r1]
        mask = (rowc >= top[None, :]) & (rowc < bot[None, :])
        np.copyto(idx[r0:r1, c0:c1], self._col_index[c0:c1] + offset, where=mask)

    def render(self, x: float, y: float, heading: float) -> np.ndarray:
        """The view from robot pose ``(x, y, heading)``: ``uint8 (h, w, 3)`` RGB, C-contiguous.

        Each pixel is an index into a per-frame palette (ceiling rows, floor rows in two
        tones, one entry per column for the wall and for each box rank), resolved by one
        ``np.take`` at the end."""
        a, f, hc, W = self.arena, self.focal, self.camera_height, self._w
        c, s = math.cos(heading), math.sin(heading)
        px, py = x + self.camera_offset * c, y + self.camera_offset * s
        lat = self._lat
        dx = c - lat * s
        dy = s + lat * c
        dx = np.where(np.abs(dx) < 1e-9, 1e-9, dx)
        dy = np.where(np.abs(dy) < 1e-9, 1e-9, dy)
        inv_dx, inv_dy = 1.0 / dx, 1.0 / dy
        H2 = self._horizon
        palette = [self._bg_palette]
        offset = len(self._bg_palette)

        idx = np.empty((self._h, W), np.intp)
        n_top = self._n_top
        idx[:n_top] = self._ceil_index
        # floor casting: a checkerboard in world coordinates
        fd = self._floor_dist[:, None]
        fx = fd * dx.astype(np.float32)[None, :]
        fx += np.float32(px)
        fx *= np.float32(1 / FLOOR_TILE)
        fy = fd * dy.astype(np.float32)[None, :]
        fy += np.float32(py)
        fy *= np.float32(1 / FLOOR_TILE)
        parity = fx.astype(np.int32)  # truncation is wrong below 0, but outside the room is hidden
        parity += fy.astype(np.int32)
        parity &= 1
        np.multiply(parity, self._n_floor, out=idx[n_top:])
        idx[n_top:] += self._floor_index

        # walls: the inside of the room rectangle
        tx = (np.where(dx > 0, a.width, 0.0) - px) * inv_dx
        ty = (np.where(dy > 0, a.height, 0.0) - py) * inv_dy
        xface = tx < ty
        t = np.maximum(np.minimum(tx, ty), 1e-3)
        u = np.where(xface, py + t * dy, px + t * dx)
        frac = u / WALL_PANEL - np.floor(u / WALL_PANEL)
        seam = (frac < WALL_SEAM / WALL_PANEL) | (frac > 1 - WALL_SEAM / WALL_PANEL)
        shade = np.where(xface, FACE_X, FACE_Y) * _brightness(t) * np.where(seam, 0.7, 1.0)
        palette.append(np.clip(self._wall_col[None, :] * shade[:, None], 0, 255).astype(np.uint8))
        self._paint(idx, H2 - (a.wall_height - hc) * f / t, H2 + hc * f / t, offset)
        offset += W

        # boxes: the outside of each box, painted far to near per column
        if self._nb:
            t1, t2 = (self._bx0 - px) * inv_dx, (self._bx1 - px) * inv_dx
            tminx, tmaxx = np.minimum(t1, t2), np.maximum(t1, t2)
            t1, t2 = (self._by0 - py) * inv_dy, (self._by1 - py) * inv_dy
            tminy, tmaxy = np.minimum(t1, t2), np.maximum(t1, t2)
            tin = np.maximum(tminx, tminy)
            hit = (tin <= np.minimum(tmaxx, tmaxy)) & (tin > 1e-6) & (tin < t[None, :])
            n_layers = int(hit.sum(axis=0).max()) if hit.any() else 0
            if n_layers:
                tb = np.where(hit, tin, np.inf)
                bxface = tminx > tminy  # entered through a face x = const
                order = np.argsort(tb, axis=0)[:n_layers][::-1]  # per column: farthest hit first
                cols = self._col_index
                for k in range(n_layers):
                    ib = order[k]
                    tk = tb[ib, cols]
                    valid = np.isfinite(tk)
                    tk = np.where(valid, tk, 1.0)
                    xf = bxface[ib, cols]
                    # hit coordinate along the face and the face's extent, for the edges
                    u = np.where(xf, py + tk * dy, px + tk * dx)
                    lo = np.where(xf, self._by0[ib, 0], self._bx0[ib, 0])
                    hi = np.where(xf, self._by1[ib, 0], self._bx1[ib, 0])
                    edge = (u - lo < BOX_EDGE) | (hi - u < BOX_EDGE)
                    shade = np.where(xf, FACE_X, FACE_Y) * _brightness(tk) * np.where(edge, 0.55, 1.0)
                    palette.append(np.clip(self._bcol[ib] * shade[:, None], 0, 255).astype(np.uint8))
                    self._paint(idx, H2 - (self._bh[ib] - hc) * f / tk, H2 + hc * f / tk, offset, valid)
                    offset += W
        return np.take(np.concatenate(palette), idx, axis=0)

    def depth(self, x: float, y: float, heading: float) -> np.ndarray:
        """Perpendicular depth (m) per column to the nearest wall or box side (diagnostics)."""
        a = self.arena
        c, s = math.cos(heading), math.sin(heading)
        px, py = x + self.camera_offset * c, y + self.camera_offset * s
        dx = c - self._lat * s
        dy = s + self._lat * c
        dx = np.where(np.abs(dx) < 1e-9, 1e-9, dx)
        dy = np.where(np.abs(dy) < 1e-9, 1e-9, dy)
        t = np.minimum((np.where(dx > 0, a.width, 0.0) - px) / dx, (np.where(dy > 0, a.height, 0.0) - py) / dy)
        for o in a.obstacles:
            t1, t2 = (o.x0 - px) / dx, (o.x1 - px) / dx
            t3, t4 = (o.y0 - py) / dy, (o.y1 - py) / dy
            tin = np.maximum(np.minimum(t1, t2), np.minimum(t3, t4))
            tout = np.minimum(np.maximum(t1, t2), np.maximum(t3, t4))
            t = np.where((tin <= tout) & (tin > 1e-6) & (tin < t), tin, t)
        return t


def benchmark(n: int = 200, width: int = 640, height: int = 360) -> dict[str, float]:
    """Render ``n`` frames along a turning walk; median / 95th percentile / max in ms."""
    cam = SimulatedCamera(lambda: (0.0, 0.0, 0.0), width=width, height=height)
    times = []
    for i in range(n):
        x, y, h = 0.6 + 4.0 * i / n, 2.0 + 0.5 * math.sin(i / 20), 0.05 * i
        t0 = time.perf_counter()
        cam.render(x, y, h)
        times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    return {"median_ms": times[n // 2], "p95_ms": times[int(n * 0.95)], "max_ms": times[-1]}


if __name__ == "__main__":  # python -m drivers.video.simcam
    print(benchmark())
