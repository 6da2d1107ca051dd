"""A fake Unitree Go1 on 127.0.0.1 for the tests: a UDP socket that decodes every HighCmd with
its own ctypes mirror of the SDK's comm.h, checks its length and CRC with its own CRC (derived
from zlib, see ``ref_unitree_crc``), records mode and velocities, and answers each HighCmd with a
HighState built the same independent way (never the driver's code)."""

from __future__ import annotations

import ctypes
import socket
import struct
import threading
import time
import zlib

# --------------------------------------------------------------------- comm.h mirror (ctypes)

u8, i8, u16, i16, u32, i32, f32 = (
    ctypes.c_uint8,
    ctypes.c_int8,
    ctypes.c_uint16,
    ctypes.c_int16,
    ctypes.c_uint32,
    ctypes.c_int32,
    ctypes.c_float,
)


class _S(ctypes.LittleEndianStructure):
    _pack_ = 1


class BmsCmd(_S):
    _fields_ = [("off", u8), ("reserve", u8 * 3)]


class BmsState(_S):
    _fields_ = [
        ("version_h", u8),
        ("version_l", u8),
        ("bms_status", u8),
        ("SOC", u8),
        ("current", i32),
        ("cycle", u16),
        ("BQ_NTC", i8 * 2),
        ("MCU_NTC", i8 * 2),
        ("cell_vol", u16 * 10),
    ]


class Cartesian(_S):
    _fields_ = [("x", f32), ("y", f32), ("z", f32)]


class IMU(_S):
    _fields_ = [
        ("quaternion", f32 * 4),
        ("gyroscope", f32 * 3),
        ("accelerometer", f32 * 3),
        ("rpy", f32 * 3),
        ("temperature", i8),
    ]


class LED(_S):
    _fields_ = [("r", u8), ("g", u8), ("b", u8)]


class MotorState(_S):
    _fields_ = [
        ("mode", u8),
        ("q", f32),
        ("dq", f32),
        ("ddq", f32),
        ("tauEst", f32),
        ("q_raw", f32),
        ("dq_raw", f32),
        ("ddq_raw", f32),
        ("temperature", i8),
        ("reserve", u32 * 2),
    ]


class CHighState(_S):
    _fields_ = [
        ("head", u8 * 2),
        ("levelFlag", u8),
        ("frameReserve", u8),
        ("SN", u32 * 2),
        ("version", u32 * 2),
        ("bandWidth", u16),
        ("imu", IMU),
        ("motorState", MotorState * 20),
        ("bms", BmsState),
        ("footForce", i16 * 4),
        ("footForceEst", i16 * 4),
        ("mode", u8),
        ("progress", f32),
        ("gaitType", u8),
        ("footRaiseHeight", f32),
        ("position", f32 * 3),
        ("bodyHeight", f32),
        ("velocity", f32 * 3),
        ("yawSpeed", f32),
        ("rangeObstacle", f32 * 4),
        ("footPosition2Body", Cartesian * 4),
        ("footSpeed2Body", Cartesian * 4),
        ("wirelessRemote", u8 * 40),
        ("reserve", u32),
        ("crc", u32),
    ]


class CHighCmd(_S):
    _fields_ = [
        ("head", u8 * 2),
        ("levelFlag", u8),
        ("frameReserve", u8),
        ("SN", u32 * 2),
        ("version", u32 * 2),
        ("bandWidth", u16),
        ("mode", u8),
        ("gaitType", u8),
        ("speedLevel", u8),
        ("footRaiseHeight", f32),
        ("bodyHeight", f32),
        ("position", f32 * 2),
        ("euler", f32 * 3),
        ("velocity", f32 * 2),
        ("yawSpeed", f32),
        ("bms", BmsCmd),
        ("led", LED * 4),
        ("wirelessRemote", u8 * 40),
        ("reserve", u32),
        ("crc", u32),
    ]


# --------------------------------------------------------------------- an independent CRC


def _rev8(b: int) -> int:
    return int(f"{b:08b}"[::-1], 2)


_REV8 = bytes(_rev8(b) for b in range(256))


def ref_crc32_mpeg2(data: bytes) -> int:
    """CRC-32/MPEG-2 (poly 0x04C11DB7, init 0xFFFFFFFF, no reflection, no xorout) from zlib's
    CRC-32/ISO-HDLC (same poly and init, reflected in and out, xorout 0xFFFFFFFF): feeding
    bit-reversed bytes to the reflected algorithm processes each byte MSB first, and its register
    is the bit-reversed MPEG-2 register, so MPEG-2 = rev32(zlib.crc32(rev8(data)) ^ 0xFFFFFFFF)."""
    reg = zlib.crc32(data.translate(_REV8)) ^ 0xFFFFFFFF
    return int(f"{reg:032b}"[::-1], 2)


def ref_unitree_crc(prefix: bytes) -> int:
    """The SDK's crc32_core over little-endian words feeds each word MSB first, i.e. each word's
    bytes in big-endian order: MPEG-2 over the prefix with every 4-byte group reversed."""
    swapped = b"".join(prefix[i : i + 4][::-1] for i in range(0, len(prefix), 4))
    return ref_crc32_mpeg2(swapped)


# --------------------------------------------------------------------- the fake Go1


class FakeGo1:
    """Receives HighCmds on 127.0.0.1:<ephemeral>, records them, answers each with a HighState."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.packets: list[tuple[float, int, int, float, float, float]] = []  # t, mode, gait, vx, vy, yaw
        self.bad: list[str] = []
        self.reply = True
        self.corrupt = False
        self.soc = 87
        self.velocity = (0.0, 0.0, 0.0)
        self.yaw_speed = 0.0
        self.report_mode: int | None = None  # None: echo the commanded mode
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                return
            t = time.monotonic()
            if len(data) != 129:
                self.bad.append(f"length {len(data)}")
                continue
            c = CHighCmd.from_buffer_copy(data)
            if c.crc != ref_unitree_crc(data[:124]) or tuple(c.head) != (0xFE, 0xEF) or c.levelFlag != 0xEE:
                self.bad.append("crc/head")
                continue
            with self.lock:
                self.packets.append((t, c.mode, c.gaitType, c.velocity[0], c.velocity[1], c.yawSpeed))
            if self.reply:
                try:
                    self.sock.sendto(self.high_state(c.mode), addr)
                except OSError:
                    pass

    def high_state(self, mode: int) -> bytes:
        s = CHighState()
        s.head[0], s.head[1], s.levelFlag = 0xFE, 0xEF, 0xEE
        s.mode = mode if self.report_mode is None else self.report_mode
        s.bms.SOC = self.soc
        s.velocity[0], s.velocity[1], s.velocity[2] = self.velocity
        s.yawSpeed = self.yaw_speed
        s.position[0], s.position[1] = 1.5, -0.5
        s.imu.rpy[2] = 0.25
        raw = bytearray(bytes(s))
        crc = ref_unitree_crc(bytes(raw[:1080]))
        if self.corrupt:
            crc ^= 0xDEADBEEF
        struct.pack_into("<I", raw, 1083, crc)
        return bytes(raw)

    def since(self, t0: float):
        with self.lock:
            return [p for p in self.packets if p[0] >= t0]

    def last(self):
        with self.lock:
            return self.packets[-1]

    def close(self):
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()
