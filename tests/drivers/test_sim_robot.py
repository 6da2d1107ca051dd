"""The simulated Go1: kinematics, safety semantics (timeout, emergency stop, close), collisions."""

import math
import time

import pytest

from drivers.robot.base import Robot, RobotLimits, RobotState
from drivers.robot.sim import Arena, Box, SimulatedRobot
from protocols.commands import CommandSink, RobotCommand

F, L, R, S = RobotCommand.FORWARD, RobotCommand.YAW_LEFT, RobotCommand.YAW_RIGHT, RobotCommand.STAND


def drive(robot: SimulatedRobot, command, seconds: float, source: str = "decoder", every: float = 0.05):
    """Send ``command`` continuously (every ``every`` s, like the app) for ``seconds``."""
    n = int(round(seconds / every))
    for _ in range(n):
        robot.command(command, source)
        robot.step(every)
    return robot.state()


@pytest.fixture
def robot():
    r = SimulatedRobot(Arena.empty(), realtime=False, t0=0.0)
    yield r
    r.close()


def test_is_a_robot_and_a_command_sink(robot):
    assert isinstance(robot, Robot)
    sink: CommandSink = robot  # structural: command(command, source)
    sink.command(F, "cue")
    assert robot.state().command is F and robot.state().source == "cue"


def test_initial_state(robot):
    st = robot.state()
    assert isinstance(st, RobotState)
    assert (st.x, st.y, st.heading) == pytest.approx(Arena.empty().start)
    assert st.mode == "stand" and st.command is S
    assert st.v == 0 and st.yaw_rate == 0
    assert not st.estopped and st.link_ok and not st.bumped
    assert st.battery == pytest.approx(100.0) and st.t == 0.0


def test_forward_moves_along_heading_at_limit_speed():
    robot = SimulatedRobot(Arena.empty(8, 8), realtime=False, t0=0.0, pose=(2.0, 2.0, math.pi / 4))
    st = drive(robot, F, 3.0)
    assert st.mode == "walk" and st.command is F
    assert st.v == pytest.approx(0.3, abs=0.01)
    assert st.heading == pytest.approx(math.pi / 4)
    dx, dy = st.x - 2.0, st.y - 2.0
    assert math.atan2(dy, dx) == pytest.approx(math.pi / 4, abs=1e-6)
    # 3 s at 0.3 m/s minus the ~tau * v lost while accelerating
    assert math.hypot(dx, dy) == pytest.approx(0.3 * (3.0 - 0.2), abs=0.02)


def test_yaw_left_turns_counter_clockwise_and_right_clockwise(robot):
    st = drive(robot, L, 2.0)
    assert st.yaw_rate == pytest.approx(0.6, abs=0.01)
    assert st.heading == pytest.approx(0.6 * (2.0 - 0.2), abs=0.02)
    assert (st.x, st.y) == pytest.approx(Arena.empty().start[:2])  # turns in place
    h = st.heading
    st = drive(robot, R, 2.0)
    assert st.yaw_rate == pytest.approx(-0.6, abs=0.01)
    assert st.heading < h - 0.8


def test_heading_wraps():
    robot = SimulatedRobot(Arena.empty(), realtime=False, t0=0.0, pose=(3.0, 2.0, 3.0))
    st = drive(robot, L, 2.0)
    assert -math.pi < st.heading <= math.pi
    assert st.heading < 0  # went past +pi


def test_stand_stops_within_half_a_second(robot):
    drive(robot, F, 2.0)
    robot.stand("idle")
    st = robot.step(0.5)
    assert st.command is S
    assert abs(st.v) < 0.03
    st = robot.step(0.5)
    assert st.v == 0 and st.mode == "stand"
    drive(robot, L, 2.0)
    robot.command(S, "decoder")
    assert abs(robot.step(0.5).yaw_rate) < 0.06
    assert robot.step(0.5).yaw_rate == 0


def test_command_timeout_stands(robot):
    drive(robot, F, 1.0)
    robot.step(0.45)  # not refreshed, but within the timeout
    assert robot.state().command is F
    st = robot.step(0.1)
    assert st.command is S and st.source == "timeout"
    x = robot.step(1.0).x
    assert robot.step(1.0).x == x  # stopped
    assert robot.state().mode == "stand"
    # refreshing in time keeps it walking indefinitely
    st = drive(robot, F, 3.0, every=0.4)
    assert st.command is F and st.v > 0.25


def test_command_timeout_is_configurable():
    robot = SimulatedRobot(Arena.empty(), realtime=False, t0=0.0, command_timeout=0.2)
    robot.command(L, "cue")
    robot.step(0.15)
    assert robot.state().command is L
    assert robot.step(0.1).command is S


def test_emergency_stop_latches_until_rearm(robot):
    drive(robot, F, 1.0)
    robot.emergency_stop()
    st = robot.state()
    assert st.estopped and st.mode == "damp" and st.command is S
    assert st.v == 0 and st.yaw_rate == 0  # at once
    x = st.x
    st = drive(robot, F, 1.0)
    st = drive(robot, L, 1.0, source="cue")
    assert st.x == x and st.v == 0 and st.yaw_rate == 0 and st.command is S and st.estopped
    assert robot.ignored_commands >= 40
    robot.rearm()
    st = robot.state()
    assert not st.estopped and st.mode == "stand" and st.command is S
    assert drive(robot, F, 1.0).v > 0.2


def test_close_stands_and_ignores_commands():
    robot = SimulatedRobot(Arena.empty(), realtime=False, t0=0.0)
    drive(robot, F, 1.0)
    robot.close()
    st = robot.state()
    assert st.command is S and st.v == 0 and st.mode == "stand" and not st.link_ok
    robot.command(F, "decoder")
    assert robot.step(1.0).command is S
    robot.close()  # idempotent
    assert robot.trajectory()[-1][4] is S


def test_context_manager_closes():
    with SimulatedRobot(Arena.empty(), realtime=False, t0=0.0) as robot:
        drive(robot, L, 0.5)
    assert robot.closed and robot.state().command is S and robot.state().yaw_rate == 0


def test_unknown_command_is_refused(robot):
    robot.command("forward", "decoder")  # the enum's value is accepted
    assert robot.state().command is F
    with pytest.raises(ValueError):
        robot.command("backward", "decoder")


def test_wall_blocks_and_sets_bumped():
    robot = SimulatedRobot(Arena.empty(), realtime=False, t0=0.0, pose=(5.0, 2.0, 0.0))
    st = drive(robot, F, 6.0)
    assert st.bumped and st.v == pytest.approx(0, abs=1e-9)
    assert st.x == pytest.approx(6.0 - robot.radius, abs=0.003)  # flush against the wall
    assert st.x <= 6.0 - robot.radius
    assert st.y == pytest.approx(2.0)
    # turning away and walking frees it
    drive(robot, L, math.pi / 0.6 + 0.4)
    st = drive(robot, F, 1.0)
    assert not st.bumped and st.v > 0.2 and st.x < 5.6


def test_slides_along_a_wall():
    robot = SimulatedRobot(Arena.empty(), realtime=False, t0=0.0, pose=(3.0, 3.5, math.radians(30)))
    st = drive(robot, F, 4.0)
    assert st.bumped
    assert st.y == pytest.approx(4.0 - robot.radius, abs=0.003)
    assert st.x > 3.5  # the component along the wall is kept
    assert 0 < st.v < 0.3 * math.cos(math.radians(30)) ** 2 + 0.01


def test_obstacle_blocks_without_tunnelling():
    box = Box(2.0, 1.9, 2.05, 2.1, name="thin")  # 5 cm thick, straight ahead
    robot = SimulatedRobot(
        Arena(obstacles=(box,)), realtime=False, t0=0.0, pose=(1.0, 2.0, 0.0), limits=RobotLimits(forward=0.5)
    )
    for _ in range(20):  # big steps too
        robot.command(F, "decoder")
        robot.step(0.3)
    st = robot.state()
    assert st.bumped and st.x == pytest.approx(2.0 - robot.radius, abs=0.003)
    assert robot.bump_count > 0


def test_default_arena_obstacles_block():
    robot = SimulatedRobot(realtime=False, t0=0.0)
    red = next(b for b in robot.arena.obstacles if b.name == "red")
    cx, cy = red.center
    robot.reset((cx - 1.0, cy, 0.0))
    st = drive(robot, F, 6.0)
    assert st.bumped and st.x == pytest.approx(red.x0 - robot.radius, abs=0.003)
    assert not robot.arena.free(cx, cy, robot.radius)


def test_default_arena_straight_line_from_start_is_clear():
    robot = SimulatedRobot(realtime=False, t0=0.0)
    assert robot.arena.width == 6 and robot.arena.height == 4 and len(robot.arena.obstacles) == 3
    st = drive(robot, F, 20.0)
    assert st.x == pytest.approx(6.0 - robot.radius, abs=0.003) and st.y == pytest.approx(2.0)


def test_start_pose_must_be_free():
    with pytest.raises(ValueError):
        SimulatedRobot(Arena.empty(), realtime=False, pose=(0.1, 2.0, 0.0))
    robot = SimulatedRobot(realtime=False)
    with pytest.raises(ValueError):
        robot.reset(robot.arena.obstacles[0].center + (0.0,))


def test_limits_refuse_speeds_above_the_hard_limits_and_validate():
    assert RobotLimits() == RobotLimits(0.3, 0.6)
    lim = RobotLimits(forward=0.5, yaw_rate=1.0)  # the hard limits themselves are allowed
    assert lim.forward == RobotLimits.MAX_FORWARD == 0.5 and lim.yaw_rate == RobotLimits.MAX_YAW_RATE == 1.0
    assert RobotLimits(forward=0.0).forward == 0.0
    with pytest.raises(ValueError, match=r"forward 2 m/s is above the hard limit of 0.5 m/s"):
        RobotLimits(forward=2.0)
    with pytest.raises(ValueError, match=r"yaw_rate 1.01 rad/s is above the hard limit of 1 rad/s"):
        RobotLimits(yaw_rate=1.01)
    for bad in (
        {"forward": -0.1},
        {"yaw_rate": -1},
        {"forward": float("nan")},
        {"yaw_rate": "fast"},
        {"forward": float("inf")},
    ):
        with pytest.raises(ValueError):
            RobotLimits(**bad)
    assert lim.velocity(L) == (0.0, 1.0) and lim.velocity(R) == (0.0, -1.0) and lim.velocity(S) == (0, 0)


def test_custom_limits_are_used():
    robot = SimulatedRobot(Arena.empty(), realtime=False, t0=0.0, limits=RobotLimits(forward=0.45, yaw_rate=0.9))
    assert drive(robot, F, 2.0).v == pytest.approx(0.45, abs=0.01)
    assert drive(robot, R, 2.0).yaw_rate == pytest.approx(-0.9, abs=0.01)


def test_link_loss_drops_commands_and_times_out(robot):
    drive(robot, F, 1.0)
    robot.set_link(False)
    st = drive(robot, F, 1.0)
    assert not st.link_ok and st.command is S and st.source == "timeout"
    robot.set_link(True)
    assert drive(robot, F, 1.0).command is F


def test_trajectory_log_is_capped_and_records_commands():
    robot = SimulatedRobot(Arena.empty(), realtime=False, t0=0.0, max_trajectory=50)
    drive(robot, F, 1.0, source="cue")
    traj = robot.trajectory()
    t, x, y, h, cmd, src = traj[-1]
    assert cmd is F and src == "cue" and t == pytest.approx(1.0)
    assert [r[0] for r in traj] == sorted(r[0] for r in traj)
    drive(robot, L, 10.0)
    assert len(robot.trajectory()) == 50
    assert robot.trajectory()[-1][4] is L


def test_deterministic():
    def run():
        robot = SimulatedRobot(realtime=False, t0=0.0)
        for cmd, secs in ((F, 2.0), (L, 1.3), (F, 4.0), (R, 0.7), (F, 3.0)):
            drive(robot, cmd, secs)
        return robot.state()

    assert run() == run()


def test_battery_drains():
    robot = SimulatedRobot(Arena.empty(), realtime=False, t0=0.0, battery_drain_per_min=1.0)
    assert robot.step(120.0).battery == pytest.approx(98.0)


def test_step_is_refused_in_realtime_mode():
    with SimulatedRobot(Arena.empty()) as robot:
        with pytest.raises(RuntimeError):
            robot.step(0.1)


def test_realtime_thread_moves_and_times_out():
    with SimulatedRobot(Arena.empty(), command_timeout=0.3) as robot:
        t0 = time.monotonic()
        st0 = robot.state()
        while time.monotonic() - t0 < 0.6:
            robot.command(F, "decoder")
            time.sleep(0.02)
        st = robot.state()
        assert st.t > st0.t + 0.5 and abs(st.t - time.monotonic()) < 0.1
        assert st.command is F and st.x - st0.x > 0.08
        time.sleep(0.45)  # commands stopped: it stands by itself
        st = robot.state()
        assert st.command is S and st.source == "timeout"
    assert robot.state().v == 0 and robot.state().command is S
