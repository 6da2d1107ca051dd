"""The g.tec Unicorn headset as the Unicorn LSL app publishes it, and the paper's two-headset montage.

One LSL stream per headset: type ``"Data"``, 17 float32 channels at 250 Hz, no channel
labels, ``source_id`` = the headset serial. Channels are looked up *by position*:

====== =====================================
index  content
====== =====================================
0-7    EEG 1-8 (µV, DC offset included)
8-10   accelerometer X/Y/Z (g)
11-13  gyroscope X/Y/Z (deg/s)
14     battery level (%)
15     counter (increments by one per sample; a jump means dropped samples)
16     validation indicator
====== =====================================
"""

from __future__ import annotations

from dataclasses import dataclass

SFREQ = 250.0
N_STREAM_CHANNELS = 17
STREAM_TYPE = "Data"
EEG_SLICE = slice(0, 8)
ACC_SLICE = slice(8, 11)
GYRO_SLICE = slice(11, 14)
BATTERY_INDEX = 14
COUNTER_INDEX = 15
VALIDATION_INDEX = 16
N_EEG_PER_DEVICE = 8
#: Unicorn input range (datasheet: +-750 mV at 24 bit, i.e. 0.089 uV per step)
INPUT_RANGE_UV = 750_000.0

STREAM_COLUMNS = (
    [f"EEG {i}" for i in range(1, 9)]
    + ["Accelerometer X", "Accelerometer Y", "Accelerometer Z"]
    + ["Gyroscope X", "Gyroscope Y", "Gyroscope Z"]
    + ["Battery Level", "Counter", "Validation Indicator"]
)

#: Electrode positions of the paper's montage, device 1 first (SPEC.md, "Hardware").
DEVICE_MONTAGE = (
    ("C3", "Cz", "C4", "AF3", "AF4", "P3", "P4", "POz"),
    ("C5", "FC3", "CP3", "C1", "C2", "FC4", "CP4", "C6"),
)
#: The merged 16-channel order: device 1's eight channels, then device 2's.
CHANNEL_NAMES = DEVICE_MONTAGE[0] + DEVICE_MONTAGE[1]
N_CHANNELS = len(CHANNEL_NAMES)

DEFAULT_SIM_SERIALS = ("UN-SIM.00.01", "UN-SIM.00.02")


def device_of_channel(index: int) -> int:
    """Device (0 or 1) that carries merged channel ``index``."""
    return index // N_EEG_PER_DEVICE


def parse_headsets(text: str) -> tuple[str, str]:
    """Parse ``--headsets SERIAL1,SERIAL2`` (device 1 first)."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2 or not all(parts):
        raise ValueError(
            f"--headsets needs two serials separated by a comma, device 1 first "
            f"(e.g. UN-2021.05.36,UN-2021.05.37); got {text!r}"
        )
    if parts[0] == parts[1]:
        raise ValueError(f"--headsets names the same serial twice: {parts[0]!r}")
    return parts[0], parts[1]


@dataclass(frozen=True)
class StreamDescription:
    """What an LSL stream claims to be; checked before it is used as a Unicorn."""

    name: str
    type: str
    channel_count: int
    nominal_srate: float
    source_id: str
    channel_format: str = "float32"


class WrongStreamError(ValueError):
    """A stream was found under a headset's serial but it is not a Unicorn stream."""


def check_unicorn_stream(desc: StreamDescription) -> None:
    """Raise :class:`WrongStreamError` naming the stream when it is not Unicorn-like."""
    problems = []
    if desc.channel_count != N_STREAM_CHANNELS:
        problems.append(f"{desc.channel_count} channels (a Unicorn stream has {N_STREAM_CHANNELS})")
    if abs(desc.nominal_srate - SFREQ) > 1e-6:
        problems.append(f"a nominal rate of {desc.nominal_srate:g} Hz (a Unicorn stream has {SFREQ:g} Hz)")
    if desc.type != STREAM_TYPE:
        problems.append(f"type {desc.type!r} (a Unicorn stream has type {STREAM_TYPE!r})")
    if desc.channel_format not in ("float32", "double64"):
        problems.append(f"channel format {desc.channel_format} (a Unicorn stream is float32)")
    if problems:
        raise WrongStreamError(
            f"LSL stream {desc.name!r} (source_id {desc.source_id!r}) is not a Unicorn headset stream: "
            + "; ".join(problems)
        )
