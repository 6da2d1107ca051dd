"""The simulated head camera: the rendered view and the real-time frame source."""

import math
import time

import numpy as np
import pytest

from drivers.robot.sim import Arena, Box, SimulatedRobot
from drivers.video.simcam import SimulatedCamera
from drivers.video.source import Frame, VideoSource
from protocols.commands import RobotCommand

MAGENTA = (230, 40, 230)


def is_magenta(img):
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 2 * g + 20) & (b > 2 * g + 20)


def is_red(img):
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 60) & (r > 2.5 * g) & (r > 2.5 * b)


def column_wall_height(img, col=None):
    col = img.shape[1] // 2 if col is None else col
    return int(is_magenta(img[:, col]).sum())


@pytest.fixture
def room_cam():
    """An empty 6 x 4 m room with magenta walls."""
    arena = Arena.empty(wall_color=MAGENTA)
    return SimulatedCamera(lambda: (0.0, 0.0, 0.0), arena)


def test_image_shape_dtype_and_layout():
    cam = SimulatedCamera(lambda: (0.6, 2.0, 0.0))
    assert isinstance(cam, VideoSource)
    assert cam.size == (640, 360) and cam.fps == 30.0
    img = cam.render(0.6, 2.0, 0.0)
    assert img.shape == (360, 640, 3) and img.dtype == np.uint8 and img.flags.c_contiguous
    small = SimulatedCamera(lambda: (0.6, 2.0, 0.0), width=160, height=90).render(0.6, 2.0, 0.0)
    assert small.shape == (90, 160, 3)
    assert img.std() > 10  # not a flat image


def test_wall_straight_ahead_grows_as_the_robot_approaches(room_cam):
    heights = [column_wall_height(room_cam.render(x, 2.0, 0.0)) for x in (0.6, 2.0, 3.5, 4.5, 5.2)]
    assert all(a < b for a, b in zip(heights, heights[1:])), heights
    # ~1/distance: the pinhole model (camera 0.2 m ahead of the body centre, walls 2 m high)
    f = room_cam.focal
    for x, h in zip((0.6, 2.0), heights):
        d = 6.0 - (x + room_cam.camera_offset)
        expected = min(180, (2.0 - 0.3) * f / d) + min(180, 0.3 * f / d)  # above + below the horizon
        assert h == pytest.approx(expected, abs=2)
    # the wall fills the column from close by
    assert column_wall_height(room_cam.render(5.7, 2.0, 0.0)) == 360


def test_wall_sits_on_the_floor_below_the_horizon(room_cam):
    img = room_cam.render(1.0, 2.0, 0.0)
    rows = np.flatnonzero(is_magenta(img[:, 320]))
    d = 6.0 - 1.2
    assert rows.max() + 1 == pytest.approx(180 + 0.3 * room_cam.focal / d, abs=1.5)
    assert rows.min() == pytest.approx(180 - 1.7 * room_cam.focal / d, abs=1.5)


def test_fisheye_correction_keeps_a_facing_wall_straight(room_cam):
    img = room_cam.render(2.0, 2.0, 0.0)
    h = [column_wall_height(img, c) for c in range(120, 521, 40)]  # the far wall only
    assert max(h) - min(h) <= 2, h


def test_turning_changes_the_image_and_turns_the_right_way():
    arena = Arena(wall_color=MAGENTA, obstacles=(Box(3.0, 2.8, 3.4, 3.2, color=(220, 30, 30)),))
    cam = SimulatedCamera(lambda: (0.0, 0.0, 0.0), arena)
    a = cam.render(1.0, 2.0, 0.0)
    b = cam.render(1.0, 2.0, 0.1)
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 3

    # the box is ahead-left: turning left (counter-clockwise) moves it towards the centre
    def box_centre_column(img):
        return np.flatnonzero(is_red(img).any(axis=0)).mean()

    c0 = box_centre_column(a)
    c1 = box_centre_column(cam.render(1.0, 2.0, 0.3))
    assert c0 < 320 and c1 > c0 + 50
    # and walking forward changes the floor
    c = cam.render(1.1, 2.0, 0.0)
    assert np.abs(a[200:].astype(int) - c[200:].astype(int)).mean() > 3


def test_obstacle_colour_appears_when_facing_it():
    robot = SimulatedRobot(realtime=False, t0=0.0)
    cam = SimulatedCamera.for_robot(robot)
    red = next(b for b in robot.arena.obstacles if b.name == "red")
    cx, cy = red.center
    x, y = 0.8, 1.2
    towards = math.atan2(cy - y, cx - x)
    facing = cam.render(x, y, towards)
    away = cam.render(x, y, towards + math.pi)
    mid = is_red(facing[:, 280:360])
    assert mid.mean() > 0.2
    assert is_red(away).sum() == 0
    # the box hides the wall behind it, and its colour is its own (not the wall's)
    assert cam.depth(x, y, towards)[320] < math.hypot(cx - x, cy - y)


def test_nearer_box_hides_a_farther_one():
    near = Box(2.0, 1.8, 2.3, 2.2, color=(220, 30, 30), height=0.5)
    far = Box(3.5, 1.5, 3.9, 2.5, color=(30, 30, 220), height=1.2)  # taller: shows above the near one
    cam = SimulatedCamera(lambda: (0.0, 0.0, 0.0), Arena(obstacles=(near, far)))
    img = cam.render(0.6, 2.0, 0.0)
    col = img[:, 320].astype(int)
    red = is_red(img[:, 320])
    blue = (col[:, 2] > 2 * col[:, 0]) & (col[:, 2] > 60)
    assert red.sum() > 50 and blue.sum() > 10
    assert np.flatnonzero(blue).max() < np.flatnonzero(red).min()  # blue only above the red box


def test_pose_may_be_a_robot_state_or_tuple():
    robot = SimulatedRobot(realtime=False, t0=0.0)
    a = SimulatedCamera(robot.state, robot.arena).capture()
    b = SimulatedCamera(robot.pose, robot.arena).capture()
    c = SimulatedCamera(lambda: robot.arena.start, robot.arena).capture()
    assert np.array_equal(a.image, b.image) and np.array_equal(b.image, c.image)


def test_capture_and_frame():
    cam = SimulatedCamera(lambda: (0.6, 2.0, 0.0))
    assert cam.latest() is None
    f0, f1 = cam.capture(), cam.capture()
    assert (f0.index, f1.index) == (0, 1) and cam.latest() is f1
    assert f1.size == (640, 360)
    assert 0 <= f1.age() < 1.0 and f1.age(now=f1.t_capture + 2.0) == 2.0
    assert not f1.image.flags.writeable
    with pytest.raises(ValueError):
        f1.image[0, 0, 0] = 1
    with pytest.raises(ValueError):
        Frame(np.zeros((4, 4), np.uint8), 0, 0.0)
    with pytest.raises(ValueError):
        Frame(np.zeros((4, 4, 3), np.float32), 0, 0.0)


def test_render_is_fast():
    cam = SimulatedCamera(lambda: (0.0, 0.0, 0.0))
    cam.render(0.6, 2.0, 0.0)
    times = []
    for i in range(30):
        t0 = time.perf_counter()
        cam.render(0.6 + 0.1 * i, 2.0, 0.2 * i)
        times.append(time.perf_counter() - t0)
    assert sorted(times)[len(times) // 2] < 0.030


def test_realtime_frames_at_fps_follow_the_robot():
    with SimulatedRobot() as robot, SimulatedCamera.for_robot(robot, fps=30.0) as cam:
        assert cam.running
        time.sleep(0.1)
        first = cam.latest()
        assert first is not None
        seen = [first.index]
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.6:
            robot.command(RobotCommand.YAW_LEFT, "decoder")
            f = cam.latest()
            if f.index != seen[-1]:
                seen.append(f.index)
                assert f.age() < 0.1
            time.sleep(0.005)
        last = cam.latest()
        assert all(a < b for a, b in zip(seen, seen[1:]))
        rate = (last.index - first.index) / (last.t_capture - first.t_capture)
        assert 20 < rate < 40
        assert not np.array_equal(first.image, last.image)  # the robot turned
    assert not cam.running
    n = cam.latest().index
    time.sleep(0.1)
    assert cam.latest().index == n  # stopped; the last frame stays
    cam.start()  # restartable
    time.sleep(0.1)
    assert cam.latest().index > n
    cam.stop()


def _frames(cam, n, timeout=30.0):
    """The next ``n`` new frames of a running camera (waits for each)."""
    got, last = [], cam.latest().index if cam.latest() else -1
    t_end = time.monotonic() + timeout
    while len(got) < n:
        assert time.monotonic() < t_end, f"only {len(got)} of {n} frames in {timeout} s"
        f = cam.latest()
        if f is not None and f.index != last:
            got.append(f)
            last = f.index
        time.sleep(0.002)
    return got


def test_a_held_camera_renders_nothing_until_the_hold_ends_and_never_for_longer_than_its_bound():
    """The study holds the camera in its quiet windows (a cue about to be drawn, a decision due):
    no render then, but a hold that never ends still lets a frame through every MAX_HOLD_S."""
    from drivers.video.source import MAX_HOLD_S

    cam = SimulatedCamera(lambda: (0.0, 0.0, 0.0), width=64, height=36, fps=60)
    state = {"held": True}
    cam.hold = lambda: state["held"]
    with cam:
        stuck = _frames(cam, 3)
        gaps = [b.t_capture - a.t_capture for a, b in zip(stuck, stuck[1:])]
        assert min(gaps) >= MAX_HOLD_S - 0.01, gaps  # each frame waited out the whole bound
        state["held"] = False
        free = _frames(cam, 6)
        gaps = sorted(b.t_capture - a.t_capture for a, b in zip(free, free[1:]))
        assert gaps[len(gaps) // 2] < MAX_HOLD_S / 2, gaps  # back to its frame rate


def test_a_hold_that_raises_never_stops_the_video():
    def broken():
        raise RuntimeError("the study is gone")

    cam = SimulatedCamera(lambda: (0.0, 0.0, 0.0), width=64, height=36, fps=60)
    cam.hold = broken
    with cam:
        frames = _frames(cam, 6)
    gaps = sorted(b.t_capture - a.t_capture for a, b in zip(frames, frames[1:]))
    assert gaps[len(gaps) // 2] < 0.1, gaps
    assert cam.last_error is None
