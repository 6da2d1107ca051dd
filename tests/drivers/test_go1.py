"""The Go1 driver against a fake Go1 on 127.0.0.1 (ephemeral UDP ports, never a real network).

The fake decodes every HighCmd with its own ctypes mirror of the SDK's comm.h and checks its
length and CRC with its own CRC (derived from zlib, see ``ref_unitree_crc``); it answers each
HighCmd with a HighState built the same independent way."""

from __future__ import annotations

import ctypes
import math
import socket
import struct
import time

import pytest

from drivers.robot import go1
from drivers.robot.base import RobotLimits
from drivers.robot.go1 import Go1LinkError, Go1Robot, HighCmd
from protocols.commands import RobotCommand
from tests.fakes.go1 import IMU, BmsState, CHighCmd, CHighState, FakeGo1, ref_crc32_mpeg2, ref_unitree_crc

pytestmark = pytest.mark.timeout(60)


def test_reference_crc_matches_the_crc_catalogue():
    # the CRC RevEng catalogue's check value of CRC-32/MPEG-2 for "123456789"
    assert ref_crc32_mpeg2(b"123456789") == 0x0376E6E7
    assert ref_crc32_mpeg2(b"") == 0xFFFFFFFF


def test_driver_crc_known_answers():
    pattern = bytes(range(124))  # the span a HighCmd's CRC covers
    words = struct.unpack("<31I", pattern)
    expected = ref_unitree_crc(pattern)
    assert expected == 0x2B236F6B  # pinned (derived through zlib above)
    assert go1.crc32_core(words) == expected  # the literal SDK port
    assert go1.unitree_crc(pattern) == expected  # the table-driven one
    # random data, HighState-sized
    blob = bytes((i * 131 + 7) % 256 for i in range(1080))
    assert go1.unitree_crc(blob) == ref_unitree_crc(blob) == go1.crc32_core(struct.unpack("<270I", blob))
    assert go1.crc_span(129) == 124 and go1.crc_span(1087) == 1080
    with pytest.raises(ValueError):
        go1.unitree_crc(b"abc")


def test_struct_layout_matches_comm_h():
    assert ctypes.sizeof(CHighCmd) == go1.HIGH_CMD_LEN == struct.calcsize(go1.HIGH_CMD_FORMAT) == 129
    assert ctypes.sizeof(CHighState) == go1.HIGH_STATE_LEN == 1087
    off = {name: getattr(CHighState, name).offset for name, _ in CHighState._fields_}
    assert go1.HS_IMU == off["imu"] and go1.HS_IMU_RPY == off["imu"] + IMU.rpy.offset
    assert go1.HS_IMU_GYRO == off["imu"] + IMU.gyroscope.offset
    assert go1.HS_MOTOR_STATE == off["motorState"]
    assert go1.HS_BMS == off["bms"] and go1.HS_BMS_SOC == off["bms"] + BmsState.SOC.offset
    assert go1.HS_BMS_CURRENT == off["bms"] + BmsState.current.offset
    for const, name in (
        (go1.HS_MODE, "mode"),
        (go1.HS_GAIT, "gaitType"),
        (go1.HS_POSITION, "position"),
        (go1.HS_BODY_HEIGHT, "bodyHeight"),
        (go1.HS_VELOCITY, "velocity"),
        (go1.HS_YAW_SPEED, "yawSpeed"),
        (go1.HS_CRC, "crc"),
    ):
        assert const == off[name], name


def test_high_cmd_packs_as_the_sdk_struct():
    cmd = HighCmd(mode=2, gait_type=1, velocity=(0.25, 0.0), yaw_speed=-0.5, euler=(0.1, 0.0, 0.0))
    raw = cmd.pack()
    c = CHighCmd.from_buffer_copy(raw)
    assert len(raw) == 129 and tuple(c.head) == (0xFE, 0xEF) and c.levelFlag == 0xEE
    assert (c.mode, c.gaitType, c.speedLevel) == (2, 1, 0)
    assert tuple(c.velocity) == (0.25, 0.0) and c.yawSpeed == -0.5
    assert c.euler[0] == pytest.approx(0.1) and c.bms.off == 0  # 0xA5 would switch the battery off
    assert c.crc == ref_unitree_crc(raw[:124])
    assert HighCmd.unpack(raw) == HighCmd(
        mode=2, gait_type=1, velocity=(0.25, 0.0), yaw_speed=-0.5, euler=(c.euler[0], 0.0, 0.0)
    )
    bad = bytearray(raw)
    bad[53] ^= 0x01
    with pytest.raises(ValueError, match="CRC"):
        HighCmd.unpack(bytes(bad))
    with pytest.raises(ValueError):
        HighCmd.unpack(raw[:-1])


@pytest.fixture
def fake():
    f = FakeGo1()
    yield f
    f.close()


def make_robot(fake: FakeGo1, **kw) -> Go1Robot:
    kw.setdefault("standup_time", 0.2)
    return Go1Robot("127.0.0.1", fake.port, local_host="127.0.0.1", local_port=0, **kw)


def hold(robot, command, seconds, every=0.05):
    """Refresh ``command`` like the app's CommandStreamer does."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        robot.command(command, "decoder")
        time.sleep(every)


def wait_for(cond, timeout=1.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


# --------------------------------------------------------------------- behaviour


def test_commands_arrive_at_the_documented_rate(fake):
    robot = make_robot(fake)
    try:
        time.sleep(0.1)
        t0 = time.monotonic()
        time.sleep(1.0)
        pk = fake.since(t0)
        rate = (len(pk) - 1) / (pk[-1][0] - pk[0][0])
        assert robot.rate_hz == 50.0 and 40 <= rate <= 60, rate
        assert not fake.bad and robot.send_errors == 0
        assert all(p[1] == go1.MODE_FORCE_STAND and p[3:] == (0.0, 0.0, 0.0) for p in pk)  # idle: stand
    finally:
        robot.close()


def test_each_command_gives_its_mode_velocity_and_yaw_speed(fake):
    robot = make_robot(fake)  # default limits: 0.3 m/s, 0.6 rad/s
    try:
        expected = {
            RobotCommand.FORWARD: (2, 1, 0.3, 0.0, 0.0),
            RobotCommand.YAW_LEFT: (2, 1, 0.0, 0.0, 0.6),
            RobotCommand.YAW_RIGHT: (2, 1, 0.0, 0.0, -0.6),
            RobotCommand.STAND: (1, 0, 0.0, 0.0, 0.0),
        }
        for command, (mode, gait, vx, vy, yaw) in expected.items():
            hold(robot, command, 0.15)
            t0 = time.monotonic()
            hold(robot, command, 0.15)
            pk = fake.since(t0)
            assert len(pk) >= 4
            for _, m, g, x, y, w in pk:
                assert (m, g) == (mode, gait) and (x, y, w) == pytest.approx((vx, vy, yaw), abs=1e-6), command
            assert robot.state().command is command
        robot.command("yaw_left", "cue")  # the string value is accepted
        with pytest.raises(ValueError):
            robot.command("backflip", "cue")
    finally:
        robot.close()


def test_speeds_are_the_limits_and_never_above_the_hard_ones(fake):
    with pytest.raises(ValueError, match="hard limit"):
        RobotLimits(forward=2.0)  # refused, not silently capped
    robot = make_robot(fake, limits=RobotLimits(forward=0.5, yaw_rate=1.0))
    try:
        hold(robot, RobotCommand.FORWARD, 0.12)
        assert fake.last()[3] == RobotLimits.MAX_FORWARD == 0.5
        hold(robot, RobotCommand.YAW_RIGHT, 0.12)
        assert fake.last()[5] == -RobotLimits.MAX_YAW_RATE == -1.0
    finally:
        robot.close()
    lim = RobotLimits()
    object.__setattr__(lim, "forward", 9.0)  # a limits object that escaped its own check
    robot = make_robot(fake, limits=lim)
    try:
        hold(robot, RobotCommand.FORWARD, 0.12)
        assert fake.last()[3] == 0.5
    finally:
        robot.close()


def test_emergency_stop_damps_at_once_and_latches_until_rearm(fake):
    robot = make_robot(fake)
    try:
        hold(robot, RobotCommand.FORWARD, 0.15)
        assert fake.last()[1] == go1.MODE_WALK
        t_stop = time.monotonic()
        robot.emergency_stop()
        assert wait_for(lambda: fake.last()[1] == go1.MODE_DAMPING, 0.1)
        hold(robot, RobotCommand.FORWARD, 0.3)  # ignored while latched
        pk = fake.since(t_stop)  # may start with a walk packet that was already on its way
        first = next(i for i, p in enumerate(pk) if p[1] == go1.MODE_DAMPING)
        assert pk[first][0] - t_stop < 0.1 and all(p[1] == go1.MODE_DAMPING for p in pk[first:])
        assert robot.ignored_commands >= 5
        st = robot.state()
        assert st.estopped and st.mode == "damp" and st.command is RobotCommand.STAND and st.source == "estop"
        t_rearm = time.monotonic()
        robot.rearm()
        time.sleep(0.35)
        pk = fake.since(t_rearm)
        first = next(i for i, p in enumerate(pk) if p[1] != go1.MODE_DAMPING)
        assert pk[first][0] - t_rearm < 0.1
        modes = [p[1] for p in pk[first:]]
        # stand up (mode 6) for standup_time, then stand (mode 1): nothing else
        assert modes[0] == go1.MODE_STAND_UP and modes[-1] == go1.MODE_FORCE_STAND
        assert set(modes) == {go1.MODE_STAND_UP, go1.MODE_FORCE_STAND}
        assert modes == sorted(modes, reverse=True)
        st = robot.state()
        assert not st.estopped and st.command is RobotCommand.STAND and st.source == "safety"
        hold(robot, RobotCommand.YAW_LEFT, 0.12)
        assert fake.last()[1] == go1.MODE_WALK and fake.last()[5] == pytest.approx(0.6)
    finally:
        robot.close()


def test_emergency_stop_can_stand_instead_of_damping(fake):
    robot = make_robot(fake, estop_mode="stand")
    try:
        hold(robot, RobotCommand.YAW_RIGHT, 0.12)
        t_stop = time.monotonic()
        robot.emergency_stop()
        hold(robot, RobotCommand.FORWARD, 0.2)
        pk = fake.since(t_stop)
        first = next(i for i, p in enumerate(pk) if p[1] == go1.MODE_FORCE_STAND)
        assert pk[first][0] - t_stop < 0.1 and len(pk) - first >= 5
        assert all(p[1] == go1.MODE_FORCE_STAND and p[3:] == (0.0, 0.0, 0.0) for p in pk[first:])
        t_rearm = time.monotonic()
        robot.rearm()  # from a stand there is no stand-up phase
        time.sleep(0.1)
        assert {p[1] for p in fake.since(t_rearm)} == {go1.MODE_FORCE_STAND}
    finally:
        robot.close()
    with pytest.raises(ValueError):
        make_robot(fake, estop_mode="sit")


def test_a_command_that_is_not_refreshed_times_out_to_stand(fake):
    robot = make_robot(fake)
    try:
        t0 = time.monotonic()
        robot.command(RobotCommand.FORWARD, "decoder")  # once, then the app goes quiet
        time.sleep(0.85)
        pk = fake.since(t0)
        walking = [p for p in pk if p[1] == go1.MODE_WALK]
        assert walking and walking[0][0] - t0 < 0.05  # sent at once
        assert 0.4 <= walking[-1][0] - t0 <= 0.6  # held for the 0.5 s timeout, not longer
        assert all(p[1] == go1.MODE_FORCE_STAND for p in pk if p[0] > walking[-1][0])
        assert len([p for p in pk if p[0] > walking[-1][0]]) >= 10  # the driver's own stand is streamed
        st = robot.state()
        assert st.command is RobotCommand.STAND and st.source == "timeout"
    finally:
        robot.close()


def test_high_state_gives_battery_mode_motion_and_the_link(fake):
    fake.soc, fake.velocity, fake.yaw_speed = 64, (0.28, 0.0, 0.0), 0.125
    fake.reply = False  # silent until the first check (on a busy machine it would answer at once)
    robot = make_robot(fake)
    try:
        st = robot.state()
        assert not st.link_ok and math.isnan(st.battery)  # nothing received yet
        fake.reply = True
        hold(robot, RobotCommand.FORWARD, 0.2)
        st = robot.state()
        assert st.link_ok and st.battery == 64 and st.mode == "walk"
        assert st.v == pytest.approx(0.28) and st.yaw_rate == 0.125
        assert st.pose == pytest.approx((1.5, -0.5, 0.25))
        assert robot.high_state().mode == go1.MODE_WALK and robot.states_received > 3
        fake.report_mode = go1.MODE_DAMPING  # the robot says it is damping (e.g. its remote's e-stop)
        time.sleep(0.1)
        assert robot.state().mode == "damp"
        fake.reply = False  # the robot goes silent
        t_silent = time.monotonic()
        assert wait_for(lambda: not robot.state().link_ok, 1.5)
        assert time.monotonic() - t_silent >= 0.4
        st = robot.state()
        assert st.battery == 64  # the last known value is kept
        fake.reply = True
        assert wait_for(lambda: robot.state().link_ok, 0.5)
    finally:
        robot.close()
    assert not robot.state().link_ok  # closed


def test_a_high_state_with_a_bad_crc_is_ignored(fake):
    fake.corrupt, fake.soc = True, 11
    robot = make_robot(fake)
    try:
        assert wait_for(lambda: robot.crc_errors >= 5, 1.0)
        st = robot.state()
        assert not st.link_ok and math.isnan(st.battery) and robot.high_state() is None
        fake.corrupt, fake.soc = False, 90
        assert wait_for(lambda: robot.state().link_ok, 0.5)
        assert robot.state().battery == 90
        # a short datagram from the robot's address is ignored too
        bad_before = robot.bad_packets
        fake.sock.sendto(b"\xfe\xef\xee\x00" * 8, robot.local)
        assert wait_for(lambda: robot.bad_packets > bad_before, 5.0)
    finally:
        robot.close()


def test_a_high_state_from_any_other_sender_is_ignored(fake):
    """A stray packet on the LAN (another robot, a replayed capture) never sets the battery or
    the link: only the configured robot address may report the robot's state."""
    fake.reply = False
    robot = make_robot(fake)
    stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stray.bind(("127.0.0.1", 0))
    try:
        fake.soc = 3
        for _ in range(20):
            stray.sendto(fake.high_state(go1.MODE_WALK), robot.local)  # a valid HighState, CRC and all
        assert wait_for(lambda: robot.foreign_packets >= 20, 5.0)
        st = robot.state()
        assert not st.link_ok and math.isnan(st.battery) and robot.high_state() is None
        assert robot.states_received == 0
        fake.soc, fake.reply = 77, True  # the robot itself answers: accepted
        assert wait_for(lambda: robot.state().link_ok, 5.0)
        assert robot.state().battery == 77
    finally:
        stray.close()
        robot.close()


def test_close_sends_stand_then_stops(fake):
    robot = make_robot(fake)
    hold(robot, RobotCommand.FORWARD, 0.15)
    t_close = time.monotonic()
    robot.close()
    time.sleep(0.1)
    pk = fake.since(t_close)[-5:]  # the last packets (an earlier walk packet may arrive just after t_close)
    assert len(pk) == 5 and all(p[1] == go1.MODE_FORCE_STAND and p[3:] == (0.0, 0.0, 0.0) for p in pk)
    n = len(fake.packets)
    robot.command(RobotCommand.FORWARD, "decoder")  # ignored, no error
    robot.close()  # idempotent
    time.sleep(0.15)
    assert len(fake.packets) == n
    assert robot.closed and robot.state().command is RobotCommand.STAND


def test_a_host_with_its_port_and_the_with_statement(fake):
    with Go1Robot(f"127.0.0.1:{fake.port}", local_host="127.0.0.1", local_port=0) as robot:
        assert wait_for(lambda: robot.state().link_ok, 0.5)
    assert robot.closed


def test_a_port_in_use_is_a_clear_error():
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    try:
        with pytest.raises(Go1LinkError, match=f"127.0.0.1:{port}.*in use"):
            Go1Robot("127.0.0.1", 9, local_host="127.0.0.1", local_port=port)
    finally:
        taken.close()


def test_an_invalid_address_is_a_clear_error():
    with pytest.raises(ValueError, match="999.1.2.3"):
        Go1Robot("999.1.2.3", local_host="127.0.0.1", local_port=0)
    with pytest.raises(ValueError, match="192.168.12.1:eighty"):
        Go1Robot("192.168.12.1:eighty", local_host="127.0.0.1", local_port=0)
    with pytest.raises(ValueError, match="70000"):
        Go1Robot("127.0.0.1", 70000, local_host="127.0.0.1", local_port=0)
