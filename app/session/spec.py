"""What a study day is made of, as plain data checked by the caller (``mi-teleop study`` parses its
arguments into these before anything opens); :func:`app.session.builder.build_session` builds it.
Importing this module opens nothing and loads no Qt."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from app.storage.lock import DataLock
from drivers.eeg import unicorn
from drivers.robot.base import RobotLimits
from protocols.schema import Protocol


@dataclass(frozen=True)
class RobotSpec:
    """The robot and camera a study will open, parsed and checked (nothing opened yet)."""

    kind: str = "none"  # sim | go1 | none
    limits: RobotLimits = field(default_factory=RobotLimits)
    address: tuple[str, int] | None = None  # the Go1's (resolved IPv4 host, port); used for go1 only
    camera: str = "none"  # sim | go1[:PORT] | URL | file | webcam | none
    #: more keyword arguments for the robot driver (tests: a fake Go1's local port, a short stand-up)
    options: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SimSpec:
    """The simulated participant, in its own process (``mi-teleop sim-eeg``)."""

    seed: int = 0
    skill: float = 0.8
    dropouts: float = 0.0
    bad_electrode: str | None = None


@dataclass(frozen=True)
class SessionSpec:
    """Everything :func:`app.session.builder.build_session` needs, checked by the caller."""

    protocol: Protocol
    participant: str
    day: int = 0
    headsets: tuple[str, str] = unicorn.DEFAULT_SIM_SERIALS
    #: the data folder (its writer lock is taken here), or ``lock``: the folder's lock, already taken
    #: by the caller (who releases it)
    data_dir: Path | None = None
    lock: DataLock | None = None
    robot: RobotSpec = field(default_factory=RobotSpec)
    seed: int | None = None  # the schedule's seed for a new session (None: random, stored)
    new_session: bool = False  # a new session even if one of this participant, day and protocol is open
    sim: SimSpec | None = None  # start the simulated participant
    partners: tuple[str, ...] = ()  # pre-training's partners (day 0)
    device: str | None = None  # torch device for training
    base_model_id: int | None = None  # fine-tuning phases start from this model (``--base-model``, checked)
    train: bool = True  # a trainer for the training phases (False: they are skipped, saying so)
    out_dir: Path | None = None  # the recordings' folder (default: the data folder's recordings/)
