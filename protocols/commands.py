"""Robot commands and the one interface through which the study publishes them.

The paper's four commands (SPEC.md): stand still, walk forward, yaw left, yaw right. Which class
drives which command is a protocol setting (``classes.<X>.command``). During data-collection and
validation runs the *cued* class is sent (the robot moves as cued, as in the paper); in robot runs
the *decoded* class is; in every other state the robot stands.
"""

from __future__ import annotations

from enum import Enum
from typing import Protocol


class RobotCommand(str, Enum):
    STAND = "stand"
    FORWARD = "forward"
    YAW_LEFT = "yaw_left"
    YAW_RIGHT = "yaw_right"


COMMANDS = tuple(c.value for c in RobotCommand)


class CommandSink(Protocol):
    """Whatever carries the intended command to the robot (driver, simulator, logger).

    ``source`` says why: ``"cue"`` (collection/validation run), ``"decoder"`` (robot run),
    ``"idle"`` (any other state: stand), ``"safety"`` (a fault or the emergency stop). ``hold``
    (seconds, optional): the command turns into a stand unless it is given again within that time
    (the decoder's commands carry one, so a stalled decoder stands the robot)."""

    def command(self, command: RobotCommand, source: str, hold: float | None = None) -> None: ...


class RecordingSink:
    """Keeps every command it is given (tests, logs)."""

    def __init__(self):
        self.commands: list[tuple[RobotCommand, str]] = []

    def command(self, command: RobotCommand, source: str, hold: float | None = None) -> None:
        self.commands.append((RobotCommand(command), source))
