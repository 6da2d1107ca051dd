"""Where study data lives: ``--data-dir DIR`` or the platform's per-user data folder."""
from __future__ import annotations

import os
from pathlib import Path

import platformdirs

DB_NAME = "mi-teleop.sqlite"


def default_data_dir() -> Path:
    env = os.environ.get("MI_TELEOP_DATA_DIR")
    if env:
        return Path(env)
    return Path(platformdirs.user_data_dir("mi-teleop", appauthor=False))


def resolve_data_dir(arg: str | os.PathLike | None) -> Path:
    d = Path(arg).expanduser() if arg else default_data_dir()
    d.mkdir(parents=True, exist_ok=True)
    (d / "recordings").mkdir(exist_ok=True)
    return d


def add_data_dir_argument(parser) -> None:
    parser.add_argument(
        "--data-dir",
        metavar="DIR",
        default=None,
        help=f"folder with the study database and recordings (default: {default_data_dir()}; "
        "or set MI_TELEOP_DATA_DIR)",
    )
