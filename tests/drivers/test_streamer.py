import time

from drivers.robot.sim import SimulatedRobot
from drivers.robot.streamer import CommandStreamer
from protocols.commands import RobotCommand


def test_the_intended_command_is_held_while_the_app_is_alive_and_dropped_when_it_stalls():
    robot = SimulatedRobot()
    streamer = CommandStreamer(robot, rate_hz=20, stall_after=0.3)
    try:
        streamer.command(RobotCommand.FORWARD, "cue")
        for _ in range(10):  # the GUI ticks for 1 s
            streamer.heartbeat()
            time.sleep(0.1)
        st = robot.state()
        assert st.mode == "walk" and st.command == RobotCommand.FORWARD and st.v > 0.2
        x_walking = st.x
        time.sleep(2.0)  # the GUI freezes: no heartbeat -> no refresh -> the robot's timeout stands it
        st = robot.state()
        assert streamer.stalled and st.mode == "stand" and abs(st.v) < 0.05
        assert st.x > x_walking
    finally:
        streamer.close()
        robot.close()


def test_close_sends_an_explicit_stand():
    robot = SimulatedRobot()
    streamer = CommandStreamer(robot)
    streamer.heartbeat()
    streamer.command(RobotCommand.YAW_LEFT, "cue")
    time.sleep(0.3)
    streamer.close()
    assert robot.state().command == RobotCommand.STAND
    robot.close()
