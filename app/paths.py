"""Where study data lives: ``--data-dir DIR`` or the platform's per-user data folder.

Commands that write (study, demo, gui, record, train, finetune, import, simulate) get their folder
from :func:`resolve_data_dir`, which creates it, and then lock it (:mod:`app.storage.lock`) before
they change anything in it. Read-only commands (report, browse, models, evaluate,
replay-decisions, export-bids) get the database from :func:`locate_database`, which never
creates anything. Both raise :class:`DataDirError` (exit code 2) with a message that names the
path, e.g. for a ``--data-dir`` that names a file.
"""

from __future__ import annotations

import os
from pathlib import Path

import platformdirs

DB_NAME = "mi-teleop.sqlite"


class DataDirError(ValueError):
    """The data folder cannot be used (a file where a folder should be, a place that cannot be
    written, a folder another mi-teleop is writing): the message names it."""


def default_data_dir() -> Path:
    env = os.environ.get("MI_TELEOP_DATA_DIR")
    if env:
        return Path(env)
    return Path(platformdirs.user_data_dir("mi-teleop", appauthor=False))


def _reason(e: OSError) -> str:
    return "permission denied" if isinstance(e, PermissionError) else (e.strerror or str(e))


def resolve_data_dir(arg: str | os.PathLike | None) -> Path:
    """The data folder of a command that writes, created if need be (nothing in it is made here:
    the writer lock comes first). DataDirError for a file, or a place where no folder can be made."""
    d = Path(arg).expanduser() if arg else default_data_dir()
    try:
        if d.exists() and not d.is_dir():
            raise DataDirError(
                f"the data folder {d} is a file, not a folder: name a folder with --data-dir (it is created if need be)"
            )
        d.mkdir(parents=True, exist_ok=True)
    except DataDirError:
        raise
    except (FileExistsError, NotADirectoryError):  # a file somewhere on its path
        raise DataDirError(f"cannot create the data folder {d}: a file is in the way of its path") from None
    except OSError as e:
        raise DataDirError(f"cannot create the data folder {d}: {_reason(e)}") from None
    return d


def locate_database(arg: str | os.PathLike | None) -> Path:
    """The study database a read-only command reads: ``arg`` names the data folder or the database
    file itself. Nothing is created; a missing file is left to the reader to report."""
    p = read_data_dir(arg)
    try:
        return p if p.is_file() else p / DB_NAME
    except PermissionError:
        raise DataDirError(f"cannot read {p}: permission denied") from None


def read_data_dir(arg: str | os.PathLike | None) -> Path:
    """The data folder of a command that only reads (``--data-dir`` or the default); never created."""
    return Path(arg).expanduser() if arg else default_data_dir()


def stored_path(data_dir: str | os.PathLike, path: str) -> Path:
    """A file as the database stores it: relative to the data folder, or absolute."""
    return Path(path) if Path(path).is_absolute() else Path(data_dir) / path


def add_data_dir_argument(parser) -> None:
    parser.add_argument(
        "--data-dir",
        metavar="DIR",
        default=None,
        help=f"folder with the study database and recordings (default: {default_data_dir()}; "
        "or set MI_TELEOP_DATA_DIR)",
    )
