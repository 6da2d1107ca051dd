"""The Unitree Go1 driver: the high-level UDP protocol of unitree_legged_sdk 3.8, in pure Python.

:class:`Go1Robot` implements :class:`~drivers.robot.base.Robot`, so the app can use it wherever
it uses :class:`~drivers.robot.sim.SimulatedRobot`. It speaks the SDK's wire format with
:mod:`struct` (no dependency on Unitree's binary ``robot_interface`` wheel).

Wire format (unitree_legged_sdk v3.8, ``include/unitree_legged_sdk/comm.h``, Go1)
-------------------------------------------------------------------------------
All structs are ``#pragma pack(1)`` and little-endian (the Go1's boards and every PC are).

``HighCmd`` (PC -> robot), 129 bytes, :data:`HIGH_CMD_FORMAT`::

    off  field                      type
      0  head[2]                    uint8  = 0xFE 0xEF
      2  levelFlag                  uint8  = 0xEE (HIGHLEVEL)
      3  frameReserve               uint8
      4  SN[2]                      uint32
     12  version[2]                 uint32
     20  bandWidth                  uint16
     22  mode                       uint8   (MODE_* below)
     23  gaitType                   uint8   0 idle, 1 trot, 2 trot running, 3 stairs, 4 obstacle
     24  speedLevel                 uint8
     25  footRaiseHeight            float   delta (m)
     29  bodyHeight                 float   delta (m)
     33  position[2]                float
     41  euler[3]                   float   roll, pitch, yaw in stand mode (rad)
     53  velocity[2]                float   forward, side speed in the body frame (m/s)
     61  yawSpeed                   float   rad/s, + = counter-clockwise (left), body z up
     65  BmsCmd {off, reserve[3]}   uint8 x4  (off = 0xA5 switches the battery OFF: always 0 here)
     69  led[4] {r, g, b}           uint8 x12
     81  wirelessRemote[40]         uint8
    121  reserve                    uint32
    125  crc                        uint32

``HighState`` (robot -> PC), 1087 bytes in v3.8. Only the fields below are read
(offsets follow from ``comm.h``: IMU is 53 bytes, MotorState 38 bytes x 20, BmsState 34 bytes)::

     22  imu {quaternion[4], gyroscope[3], accelerometer[3], rpy[3], temperature}; rpy at 62
    835  bms {version_h, version_l, bms_status, SOC, current int32, cycle, ...}; SOC at 838
    885  mode uint8        886 progress float     890 gaitType uint8
    891  footRaiseHeight   895 position[3] float  907 bodyHeight float
    911  velocity[3] float (forward, side, rotate speed in the body frame)
    923  yawSpeed float    ...   1083 crc uint32

A HighState of any length >= :data:`HS_MIN_LEN` (the fields above plus a CRC) is accepted
(the CRC is the last 4 bytes, as in every SDK struct); one that fails the CRC is ignored and
counted in :attr:`Go1Robot.crc_errors`. The head bytes and levelFlag of a HighState are not
checked (their values in robot-to-PC packets are undocumented); the CRC is.

CRC
---
Unitree's ``crc32_core(uint32_t* ptr, uint32_t len)`` (SDK ``crc32_core`` as published in
``unitree_legged_sdk`` / ``unitree_ros2`` ``motor_crc``)::

    CRC32 = 0xFFFFFFFF; poly = 0x04C11DB7
    for each 32-bit word (read from memory, i.e. little-endian):
        for bit 31 down to 0:
            if CRC32 & 0x80000000: CRC32 = (CRC32 << 1) ^ poly  else: CRC32 <<= 1
            if word & (1 << bit):  CRC32 ^= poly
    return CRC32               # no final xor

It is applied to the first ``(sizeof(struct) >> 2) - 1`` words and the result stored in the
``crc`` field (little-endian): for HighCmd ``(129 >> 2) - 1 = 31`` words = bytes 0..123 (the
last byte of ``reserve``, byte 124, is not covered); for HighState 270 words = bytes 0..1079.
:func:`crc32_core` is a literal port. The update ``crc = (crc<<1) ^ poly*(msb XOR bit)`` is
the ordinary MSB-first CRC, so ``crc32_core(words)`` equals CRC-32/MPEG-2 (poly 0x04C11DB7,
init 0xFFFFFFFF, no reflection, no xorout) over the words' bytes in big-endian order, i.e.
each 4-byte group of the packet byte-reversed; :func:`unitree_crc` computes it that way with
a 256-entry table (fast enough for 1 kB HighStates at the robot's rate). The tests check
both against each other, against the CRC-32/MPEG-2 catalogue check value and against a
zlib-based formulation.

Uncertainties: the Go1's firmware source is closed. The layout follows comm.h v3.8 and agrees
with the independent free-dog-sdk reverse engineering (same HighState offsets, 1087 bytes;
same 31-word CRC prefix for HighCmd). Some firmware/SDK builds are reported to "encrypt" the
CRC (free-dog-sdk ``encryptCrc``: xor 0xEDCAB9DE and a byte rotation); that variant is *not*
implemented (free-dog-sdk itself sends the plain CRC to the high-level controller). Whether
``HighState.yawSpeed`` is populated by every firmware is unverified (``imu.gyroscope[2]`` is
kept in :class:`HighState` as the raw alternative).

Mode mapping
------------
* ``STAND``  -> mode 1 (forced stand) with zero velocities, euler and body height: the robot
  stops stepping and stands level. (Mode 2 with zero velocity keeps trotting on the spot, and
  mode 0 "idle" is the controller's resting state; the SDK's walk example stops walking with
  mode 1.) ``stand_mode=0`` selects mode 0 instead.
* ``FORWARD`` -> mode 2, gaitType 1 (trot), velocity[0] = ``limits.forward``.
* ``YAW_LEFT``/``YAW_RIGHT`` -> mode 2, gaitType 1, yawSpeed = +/- ``limits.yaw_rate``
  (+ = counter-clockwise, Unitree's body frame: x forward, y left, z up).
* Emergency stop: ``estop_mode="damp"`` (default) -> mode 7 (damping: the legs go soft and the
  robot lowers itself); ``"stand"`` -> mode 1 with zero velocities. Latched until
  :meth:`Go1Robot.rearm`. Rearming from damping first sends mode 6 (position stand up) for
  ``standup_time`` (2 s, as the SDK example) and then the stand; commands given meanwhile
  are kept and take effect after the stand-up.
* Speeds are the :class:`RobotLimits` (which refuse more than 0.5 m/s, 1.0 rad/s) and are
  clamped to those hard limits again here before packing.

Sending
-------
A background thread sends one HighCmd every ``1/rate_hz`` (default **50 Hz**, 20 ms) and
receives HighState packets in between (``select`` on the one non-blocking socket). The SDK
examples loop at 500 Hz because the same loop serves low-level joint control; the high-level
sport controller only needs a velocity set-point, and 50 Hz gives <= 20 ms latency (the BCI
decides at a few Hz), 25 packets within one 0.5 s command timeout, and a small CPU cost on a
machine that also filters EEG. What is sent follows the safety semantics of
:mod:`drivers.robot.base`:

* the command in force is repeated only while it is fresh (refreshed by ``command()`` within
  ``command_timeout``, 0.5 s); after that the driver decides a stand (source ``"timeout"``)
  and streams stand packets, so a frozen app leaves the robot standing, actively. If the whole
  process dies the packets stop and the Go1's own high-level timeout stops it;
* a new command, an emergency stop and a rearm are also sent at once from the caller's thread
  (packet building and sending share one lock, so no stale packet can follow an e-stop);
* :meth:`Go1Robot.close` stops the thread, sends ``close_packets`` (5) stand packets 20 ms
  apart (the e-stop packet instead while the e-stop is latched) and closes the socket.

State and link
--------------
Each valid HighState is stamped with ``time.monotonic()``; ``state().link_ok`` is False when
none arrived for ``link_timeout`` (0.5 s, the command timeout) or before the first one.
``state()`` reports the robot's own odometry (position[0], position[1], imu.rpy[2]), the
measured ``velocity[0]`` and ``yawSpeed``, the battery ``SOC`` (NaN before the first
HighState) and a mode from the robot's reported mode (2/3/4 -> ``"walk"``, 5/7 -> ``"damp"``,
others ``"stand"``), or from the mode being sent while the link is down.

Network
-------
Wired: the robot's high-level controller (the "Raspberry Pi"/MCU side) is 192.168.123.161
port 8082 (:data:`GO1_WIRED_HOST`); the PC needs an address in 192.168.123.0/24. Wi-Fi
(the robot's hotspot): 192.168.12.1 port 8082 (:data:`GO1_WIFI_HOST`). The robot answers to
the address and port the HighCmds come from; the local port defaults to 8090, the one the
SDK's Go1 examples bind (``UDP(HIGHLEVEL, 8090, "192.168.123.161", 8082)``). A port already
in use or an invalid address raises :class:`Go1LinkError` / ``ValueError`` naming it.
"""

from __future__ import annotations

import errno
import math
import select
import socket
import struct
import threading
import time
from collections.abc import Iterable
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

# ----------------------------------------------------------------------------- constants

GO1_WIRED_HOST = "192.168.123.161"
GO1_WIFI_HOST = "192.168.12.1"
GO1_HIGH_PORT = 8082
#: the local port of the SDK's Go1 high-level examples
SDK_LOCAL_PORT = 8090

HEAD = (0xFE, 0xEF)
HIGHLEVEL = 0xEE

MODE_IDLE = 0  # idle, default stand
MODE_FORCE_STAND = 1  # forced stand (body height + euler)
MODE_WALK = 2  # walk continuously (velocity + yawSpeed)
MODE_STAND_DOWN = 5  # position stand down
MODE_STAND_UP = 6  # position stand up
MODE_DAMPING = 7  # damping: all motors soft
MODE_RECOVERY = 8  # recovery stand

GAIT_IDLE = 0
GAIT_TROT = 1

CRC_POLY = 0x04C11DB7
CRC_INIT = 0xFFFFFFFF
_M32 = 0xFFFFFFFF

#: the packed HighCmd (see the module docstring); 129 bytes
HIGH_CMD_FORMAT = (
    "<"
    "2B"  # head
    "B"  # levelFlag
    "B"  # frameReserve
    "2I"  # SN
    "2I"  # version
    "H"  # bandWidth
    "B"  # mode
    "B"  # gaitType
    "B"  # speedLevel
    "f"  # footRaiseHeight
    "f"  # bodyHeight
    "2f"  # position
    "3f"  # euler
    "2f"  # velocity
    "f"  # yawSpeed
    "B3B"  # BmsCmd: off, reserve[3]
    "12B"  # led[4] x (r, g, b)
    "40B"  # wirelessRemote
    "I"  # reserve
    "I"  # crc
)
HIGH_CMD_LEN = struct.calcsize(HIGH_CMD_FORMAT)
assert HIGH_CMD_LEN == 129, HIGH_CMD_LEN

# HighState offsets (unitree_legged_sdk 3.8 comm.h, Go1, packed)
HIGH_STATE_LEN = 1087
HS_IMU = 22
HS_IMU_GYRO = HS_IMU + 16
HS_IMU_RPY = HS_IMU + 40
HS_MOTOR_STATE = 75  # 20 x 38 bytes
HS_BMS = 835  # 34 bytes
HS_BMS_SOC = HS_BMS + 3
HS_BMS_CURRENT = HS_BMS + 4
HS_MODE = 885
HS_PROGRESS = 886
HS_GAIT = 890
HS_FOOT_RAISE = 891
HS_POSITION = 895
HS_BODY_HEIGHT = 907
HS_VELOCITY = 911
HS_YAW_SPEED = 923
HS_CRC = 1083
#: the shortest HighState this driver parses: everything up to yawSpeed, then a CRC
HS_MIN_LEN = HS_YAW_SPEED + 4 + 4


class Go1LinkError(OSError):
    """The UDP link to the Go1 could not be set up (the message names the address)."""


# ----------------------------------------------------------------------------- CRC


def crc32_core(words: Iterable[int]) -> int:
    """Literal port of the SDK's ``crc32_core(uint32_t* ptr, uint32_t len)`` over ``words``
    (32-bit values as read from memory). Slow (bit by bit); :func:`unitree_crc` is the fast
    equivalent."""
    crc = CRC_INIT
    for data in words:
        xbit = 1 << 31
        for _ in range(32):
            if crc & 0x80000000:
                crc = ((crc << 1) & _M32) ^ CRC_POLY
            else:
                crc = (crc << 1) & _M32
            if data & xbit:
                crc ^= CRC_POLY
            xbit >>= 1
    return crc


def _make_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        c = i << 24
        for _ in range(8):
            c = (((c << 1) ^ CRC_POLY) if c & 0x80000000 else (c << 1)) & _M32
        table.append(c)
    return tuple(table)


_TABLE = _make_table()


def unitree_crc(data: bytes) -> int:
    """``crc32_core`` over ``data`` taken as little-endian 32-bit words (``len(data)`` must be a
    multiple of 4), computed as CRC-32/MPEG-2 over each word's bytes in big-endian order."""
    n = len(data)
    if n % 4:
        raise ValueError(f"unitree_crc needs a whole number of 32-bit words, got {n} bytes")
    words = struct.unpack(f"<{n // 4}I", data)
    crc = CRC_INIT
    table = _TABLE
    for b in struct.pack(f">{n // 4}I", *words):
        crc = ((crc << 8) & _M32) ^ table[((crc >> 24) ^ b) & 0xFF]
    return crc


def crc_span(length: int) -> int:
    """How many leading bytes of a ``length``-byte SDK struct its CRC covers:
    ``4 * ((length >> 2) - 1)`` (124 for HighCmd, 1080 for HighState)."""
    return 4 * ((length >> 2) - 1)


def packet_crc(packet: bytes) -> int:
    """The CRC a packet of this length must carry in its last 4 bytes."""
    return unitree_crc(bytes(packet[: crc_span(len(packet))]))


def packet_crc_ok(packet: bytes) -> bool:
    if len(packet) < 8:
        return False
    return struct.unpack_from("<I", packet, len(packet) - 4)[0] == packet_crc(packet)


# ----------------------------------------------------------------------------- HighCmd


@dataclass(frozen=True)
class HighCmd:
    """The HighCmd fields this driver sets; everything else (SN, version, bandWidth, BmsCmd,
    LEDs, wirelessRemote, reserve) is sent as zero. ``BmsCmd.off`` is deliberately not exposed
    (0xA5 switches the robot's battery off)."""

    mode: int = MODE_FORCE_STAND
    gait_type: int = GAIT_IDLE
    speed_level: int = 0
    foot_raise_height: float = 0.0
    body_height: float = 0.0
    position: tuple[float, float] = (0.0, 0.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity: tuple[float, float] = (0.0, 0.0)
    yaw_speed: float = 0.0
    level_flag: int = HIGHLEVEL

    def pack(self) -> bytes:
        """The 129-byte packet, CRC included."""
        fields = (
            *HEAD,
            self.level_flag,
            0,
            0,
            0,
            0,
            0,  # SN[2], version[2]
            0,  # bandWidth
            self.mode,
            self.gait_type,
            self.speed_level,
            self.foot_raise_height,
            self.body_height,
            *self.position,
            *self.euler,
            *self.velocity,
            self.yaw_speed,
            0,
            0,
            0,
            0,  # BmsCmd: off (never 0xA5), reserve[3]
            *([0] * 12),  # led
            *([0] * 40),  # wirelessRemote
            0,  # reserve
            0,  # crc placeholder
        )
        raw = bytearray(struct.pack(HIGH_CMD_FORMAT, *fields))
        struct.pack_into("<I", raw, HIGH_CMD_LEN - 4, packet_crc(raw))
        return bytes(raw)

    @classmethod
    def unpack(cls, data: bytes, check_crc: bool = True) -> HighCmd:
        """Decode a HighCmd packet (``ValueError`` on a wrong length, head or CRC)."""
        if len(data) != HIGH_CMD_LEN:
            raise ValueError(f"a HighCmd is {HIGH_CMD_LEN} bytes, got {len(data)}")
        v = struct.unpack(HIGH_CMD_FORMAT, data)
        if tuple(v[0:2]) != HEAD:
            raise ValueError(f"bad HighCmd head {v[0]:#04x} {v[1]:#04x}")
        if check_crc and not packet_crc_ok(data):
            raise ValueError("HighCmd CRC mismatch")
        return cls(
            mode=v[9],
            gait_type=v[10],
            speed_level=v[11],
            foot_raise_height=v[12],
            body_height=v[13],
            position=(v[14], v[15]),
            euler=(v[16], v[17], v[18]),
            velocity=(v[19], v[20]),
            yaw_speed=v[21],
            level_flag=v[2],
        )


# ----------------------------------------------------------------------------- HighState


@dataclass(frozen=True)
class HighState:
    """The HighState fields this driver reads (see the module docstring for the offsets)."""

    mode: int
    gait_type: int
    soc: int  # battery state of charge, %
    bms_current: int  # mA, negative = discharging
    velocity: tuple[float, float, float]  # forward, side, rotate (body frame)
    yaw_speed: float  # rad/s
    position: tuple[float, float, float]  # odometry (m), drifts
    rpy: tuple[float, float, float]  # imu roll, pitch, yaw (rad)
    gyro: tuple[float, float, float]  # imu angular velocity (rad/s), raw
    body_height: float
    length: int


def parse_high_state(data: bytes, check_crc: bool = True) -> HighState:
    """Decode the fields of a HighState packet (``ValueError`` when it is too short or its
    CRC, the last 4 bytes, does not match)."""
    n = len(data)
    if n < HS_MIN_LEN:
        raise ValueError(f"HighState too short: {n} bytes (< {HS_MIN_LEN})")
    if check_crc and not packet_crc_ok(data):
        raise ValueError("HighState CRC mismatch")
    return HighState(
        mode=data[HS_MODE],
        gait_type=data[HS_GAIT],
        soc=data[HS_BMS_SOC],
        bms_current=struct.unpack_from("<i", data, HS_BMS_CURRENT)[0],
        velocity=struct.unpack_from("<3f", data, HS_VELOCITY),
        yaw_speed=struct.unpack_from("<f", data, HS_YAW_SPEED)[0],
        position=struct.unpack_from("<3f", data, HS_POSITION),
        rpy=struct.unpack_from("<3f", data, HS_IMU_RPY),
        gyro=struct.unpack_from("<3f", data, HS_IMU_GYRO),
        body_height=struct.unpack_from("<f", data, HS_BODY_HEIGHT)[0],
        length=n,
    )


def _mode_name(mode: int) -> str:
    if mode in (2, 3, 4):
        return "walk"
    if mode in (MODE_STAND_DOWN, MODE_DAMPING):
        return "damp"
    return "stand"


def _resolve(host: str, port: int, what: str) -> tuple[str, int]:
    """Validate an IPv4 host:port (``ValueError`` naming it)."""
    label = f"{host}:{port}"
    try:
        port = int(port)
        if not 0 <= port <= 65535:
            raise ValueError
    except (TypeError, ValueError):
        raise ValueError(f"invalid {what} port in {label!r}") from None
    if host in ("", "0.0.0.0"):
        return "", port
    try:
        info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError, TypeError) as exc:
        raise ValueError(f"invalid {what} address {label!r}: {exc}") from None
    return info[0][4][0], port


def _split_host(host: str, port: int) -> tuple[str, int]:
    """``"192.168.12.1:8082"`` -> (host, port); a bare host keeps ``port``."""
    if isinstance(host, str) and host.count(":") == 1:
        h, p = host.split(":")
        return h, p
    return host, port


# ----------------------------------------------------------------------------- the driver


class Go1Robot(Robot):
    """A Unitree Go1 in high-level (sport) mode over UDP (see the module docstring).

    ``host`` may carry the port (``"192.168.12.1:8082"``). ``local_host``/``local_port``: where
    the socket binds (default all interfaces, port 8090; 0 = any free port)."""

    def __init__(
        self,
        host: str = GO1_WIRED_HOST,
        port: int = GO1_HIGH_PORT,
        *,
        local_host: str = "",
        local_port: int = SDK_LOCAL_PORT,
        limits: RobotLimits | None = None,
        command_timeout: float = DEFAULT_COMMAND_TIMEOUT,
        rate_hz: float = 50.0,
        estop_mode: str = "damp",
        stand_mode: int = MODE_FORCE_STAND,
        gait_type: int = GAIT_TROT,
        link_timeout: float = 0.5,
        standup_time: float = 2.0,
        close_packets: int = 5,
        check_state_crc: bool = True,
    ):
        if command_timeout <= 0 or link_timeout <= 0:
            raise ValueError("command_timeout and link_timeout must be > 0")
        if not (0 < rate_hz <= 1000):
            raise ValueError(f"rate_hz must be in (0, 1000], not {rate_hz!r}")
        if estop_mode not in ("damp", "stand"):
            raise ValueError(f"estop_mode must be 'damp' or 'stand', not {estop_mode!r}")
        if stand_mode not in (MODE_IDLE, MODE_FORCE_STAND):
            raise ValueError(f"stand_mode must be {MODE_IDLE} or {MODE_FORCE_STAND}, not {stand_mode!r}")
        host, port = _split_host(host, port)
        self.remote = _resolve(host, port, "Go1")
        if self.remote[0] == "":
            raise ValueError(f"invalid Go1 address {host}:{port}: a robot address is needed")
        self.local = _resolve(local_host, local_port, "local")
        self.limits = limits if limits is not None else RobotLimits()
        self.command_timeout = float(command_timeout)
        self.link_timeout = float(link_timeout)
        self.period = 1.0 / float(rate_hz)
        self.rate_hz = float(rate_hz)
        self.estop_mode = estop_mode
        self.stand_mode = int(stand_mode)
        self.gait_type = int(gait_type)
        self.standup_time = max(0.0, float(standup_time))
        self.close_packets = max(0, int(close_packets))
        self.check_state_crc = bool(check_state_crc)

        self._lock = threading.RLock()
        self._cmd = RobotCommand.STAND
        self._source = "idle"
        self._t_cmd = time.monotonic()
        self._estopped = False
        self._closed = False
        self._standup_until = 0.0
        self._state: HighState | None = None
        self._t_state = -math.inf
        self._last_mode_sent = self.stand_mode
        # counters
        self.packets_sent = 0
        self.send_errors = 0
        self.last_send_error: OSError | None = None
        self.states_received = 0
        self.crc_errors = 0
        self.bad_packets = 0
        self.foreign_packets = 0  # HighState-sized or not, from any address but the robot's
        self.ignored_commands = 0

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind(self.local)
        except OSError as exc:
            self._sock.close()
            where = f"{self.local[0] or '0.0.0.0'}:{self.local[1]}"
            if exc.errno == errno.EADDRINUSE:
                raise Go1LinkError(
                    exc.errno,
                    f"cannot bind the Go1 UDP port {where}: address already in use "
                    "(is another Go1 client or SDK program running?)",
                ) from exc
            raise Go1LinkError(exc.errno, f"cannot bind the Go1 UDP port {where}: {exc.strerror or exc}") from exc
        self._sock.setblocking(False)
        self.local = self._sock.getsockname()[:2]

        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="Go1Robot", daemon=True)
        self._thread.start()

    # ----------------------------------------------------------------- Robot interface

    def command(self, command: RobotCommand, source: str) -> None:
        command = RobotCommand(command)
        with self._lock:
            if self._closed or self._estopped:
                self.ignored_commands += 1
                return
            changed = command is not self._cmd
            self._cmd, self._source = command, str(source)
            self._t_cmd = time.monotonic()
            if changed:
                self._send_locked()

    def emergency_stop(self) -> None:
        with self._lock:
            self._estopped = True
            self._standup_until = 0.0
            self._cmd, self._source = RobotCommand.STAND, ESTOP_SOURCE
            if not self._closed:
                self._send_locked()

    def rearm(self) -> None:
        with self._lock:
            if not self._estopped:
                return
            self._estopped = False
            now = time.monotonic()
            self._cmd, self._source = RobotCommand.STAND, "safety"
            self._t_cmd = now
            if self.estop_mode == "damp" and self.standup_time > 0:
                self._standup_until = now + self.standup_time
            if not self._closed:
                self._send_locked()

    def state(self) -> RobotState:
        with self._lock:
            now = time.monotonic()
            self._apply_timeout(now)
            hs = self._state
            link_ok = (not self._closed) and hs is not None and now - self._t_state <= self.link_timeout
            if link_ok:
                mode = _mode_name(hs.mode)
            else:
                mode = _mode_name(self._last_mode_sent)
            if hs is not None:
                x, y, heading = hs.position[0], hs.position[1], wrap_angle(hs.rpy[2])
                v, w, battery = hs.velocity[0], hs.yaw_speed, float(hs.soc)
            else:
                x = y = heading = v = w = 0.0
                battery = math.nan
            return RobotState(
                x=x,
                y=y,
                heading=heading,
                v=v,
                yaw_rate=w,
                mode=mode,
                command=self._cmd,
                estopped=self._estopped,
                link_ok=link_ok,
                battery=battery,
                bumped=False,
                t=now,
                source=self._source,
            )

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if not self._estopped:
                self._cmd, self._source = RobotCommand.STAND, "safety"
                self._standup_until = 0.0
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        for i in range(self.close_packets):
            with self._lock:
                self._send_locked()
            if i + 1 < self.close_packets:
                time.sleep(0.02)
        self._sock.close()

    # ----------------------------------------------------------------- extras

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def link_ok(self) -> bool:
        return self.state().link_ok

    def high_state(self) -> HighState | None:
        """The last valid HighState (``None`` before the first one)."""
        with self._lock:
            return self._state

    def current_packet(self) -> HighCmd:
        """The HighCmd that is being sent now."""
        with self._lock:
            self._apply_timeout(time.monotonic())
            return self._high_cmd(time.monotonic())

    # ----------------------------------------------------------------- internals

    def _apply_timeout(self, now: float) -> None:
        if not self._estopped and self._cmd is not RobotCommand.STAND and now - self._t_cmd > self.command_timeout:
            self._cmd, self._source = RobotCommand.STAND, TIMEOUT_SOURCE

    def _stand_cmd(self) -> HighCmd:
        return HighCmd(mode=self.stand_mode)

    def _high_cmd(self, now: float) -> HighCmd:
        if self._estopped:
            return HighCmd(mode=MODE_DAMPING) if self.estop_mode == "damp" else self._stand_cmd()
        if now < self._standup_until:
            return HighCmd(mode=MODE_STAND_UP)
        if self._cmd is RobotCommand.STAND:
            return self._stand_cmd()
        v, w = self.limits.velocity(self._cmd)
        v = min(max(v, -RobotLimits.MAX_FORWARD), RobotLimits.MAX_FORWARD)
        w = min(max(w, -RobotLimits.MAX_YAW_RATE), RobotLimits.MAX_YAW_RATE)
        return HighCmd(mode=MODE_WALK, gait_type=self.gait_type, velocity=(v, 0.0), yaw_speed=w)

    def _send_locked(self) -> None:
        """Build and send the current packet (the caller holds the lock)."""
        now = time.monotonic()
        self._apply_timeout(now)
        cmd = self._high_cmd(now)
        self._last_mode_sent = cmd.mode
        try:
            self._sock.sendto(cmd.pack(), self.remote)
            self.packets_sent += 1
        except OSError as exc:  # no route yet, buffer full, ...: the next tick tries again
            self.send_errors += 1
            self.last_send_error = exc

    def _receive(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on the socket
                return
            if tuple(addr[:2]) != self.remote:  # only the configured robot may report its state
                with self._lock:
                    self.foreign_packets += 1
                continue
            try:
                hs = parse_high_state(data, check_crc=self.check_state_crc)
            except ValueError as exc:
                with self._lock:
                    if "CRC" in str(exc):
                        self.crc_errors += 1
                    else:
                        self.bad_packets += 1
                continue
            with self._lock:
                self._state = hs
                self._t_state = time.monotonic()
                self.states_received += 1

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_t:
                with self._lock:
                    if self._closed:
                        break
                    self._send_locked()
                next_t += self.period
                if next_t < now:  # fell behind: do not burst to catch up
                    next_t = now + self.period
            timeout = max(0.0, next_t - time.monotonic())
            try:
                readable, _, _ = select.select([self._sock], [], [], timeout)
            except (OSError, ValueError):
                break
            if readable:
                self._receive()


__all__ = [
    "GO1_WIFI_HOST",
    "GO1_WIRED_HOST",
    "GO1_HIGH_PORT",
    "SDK_LOCAL_PORT",
    "HIGH_CMD_FORMAT",
    "HIGH_CMD_LEN",
    "HIGH_STATE_LEN",
    "HS_MIN_LEN",
    "MODE_IDLE",
    "MODE_FORCE_STAND",
    "MODE_WALK",
    "MODE_STAND_DOWN",
    "MODE_STAND_UP",
    "MODE_DAMPING",
    "MODE_RECOVERY",
    "GAIT_TROT",
    "Go1LinkError",
    "Go1Robot",
    "HighCmd",
    "HighState",
    "crc32_core",
    "unitree_crc",
    "crc_span",
    "packet_crc",
    "packet_crc_ok",
    "parse_high_state",
]
