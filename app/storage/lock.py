"""One writer per data folder.

Every command that writes a data folder (study, demo, gui, record, train, finetune, import,
simulate) takes :class:`DataLock` before its first change there: before the database is opened
(and migrated), before interrupted recordings are recovered, before any row or file is made. A
second writer is refused with :class:`DataFolderInUse` (exit code 2), whose message names the
holder; so recovery only ever touches recordings that no live process is writing. Read-only
commands (report, browse, models, evaluate, replay-decisions, export-bids) never take it.

The truth is the OS lock on ``.mi-teleop.lock`` in the data folder (:mod:`filelock`: ``flock`` on
POSIX, ``LockFileEx`` on Windows). The OS drops it when its process ends, however it ends (a
crash, kill -9), so a lock whose holder is gone is simply taken, and a log line says so. Who holds
it (PID, host, command, start time) is in the side file ``.mi-teleop.lock.json`` beside it: a side
file because Windows lets no other process read a locked file. It only words the second writer's
message; one left behind by a holder that died is replaced. A holder's record that names a
process that has ended while the lock is still held is the moment a new holder has the lock but
has not written its record yet: the second writer waits a moment for it.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import filelock

from app.paths import DataDirError, resolve_data_dir

log = logging.getLogger(__name__)

LOCK_NAME = ".mi-teleop.lock"
INFO_NAME = ".mi-teleop.lock.json"


class DataFolderInUse(DataDirError):
    """Another process is writing the data folder (the message names it)."""


def pid_alive(pid: int) -> bool:
    """Whether a process with this id runs on this machine (POSIX: signal 0; Windows: its exit code)."""
    if not isinstance(pid, int) or pid <= 0:
        return False
    if sys.platform == "win32":  # os.kill(pid, 0) would terminate the process there
        import ctypes
        from ctypes import wintypes

        kernel32 = ctypes.WinDLL("kernel32", use_last_error=True)
        kernel32.OpenProcess.restype = wintypes.HANDLE
        handle = kernel32.OpenProcess(0x1000, False, pid)  # PROCESS_QUERY_LIMITED_INFORMATION
        if not handle:
            return ctypes.get_last_error() == 5  # ERROR_ACCESS_DENIED: it exists, it is not ours
        try:
            code = wintypes.DWORD()
            if not kernel32.GetExitCodeProcess(handle, ctypes.byref(code)):
                return True
            return code.value == 259  # STILL_ACTIVE
        finally:
            kernel32.CloseHandle(handle)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    except OSError:
        return False
    return True


def read_holder(data_dir: str | Path) -> dict | None:
    """The record of the process that holds (or last held) the data folder's lock, or None."""
    try:
        info = json.loads((Path(data_dir) / INFO_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def describe_holder(info: dict) -> str:
    since = info.get("started_at") or "?"
    try:
        since = datetime.fromisoformat(since).astimezone().strftime("%Y-%m-%d %H:%M:%S")
    except (TypeError, ValueError):
        pass
    who = info.get("command") or "mi-teleop"
    return f"{who} (PID {info.get('pid', '?')} on host {info.get('host', '?')}, since {since})"


def _gone(info: dict | None) -> bool:
    """The record names a process of this machine that no longer runs."""
    return info is not None and info.get("host") == socket.gethostname() and not pid_alive(info.get("pid"))


def writer_active(data_dir: str | Path) -> bool:
    """Whether a writing mi-teleop seems to hold this data folder (its holder record names a
    process that still runs), found without touching the lock file: for readers, never decisive
    for writers (they take the OS lock)."""
    info = read_holder(data_dir)
    return info is not None and not _gone(info)


class DataLock:
    """The writer lock of one data folder, for ``command`` (e.g. "mi-teleop study")."""

    def __init__(self, data_dir: str | Path, command: str):
        self.data_dir = Path(data_dir)
        self.command = command
        self.lock_path = self.data_dir / LOCK_NAME
        self.info_path = self.data_dir / INFO_NAME
        self._lock = filelock.FileLock(str(self.lock_path), timeout=0, thread_local=False)
        self.info: dict | None = None

    @property
    def held(self) -> bool:
        return self.info is not None

    def acquire(self) -> DataLock:
        """Take the lock now, or raise DataFolderInUse naming its holder (DataDirError when the
        folder cannot be written). Returns self."""
        if self.held:
            return self
        try:
            self._lock.acquire()
        except filelock.Timeout:
            raise DataFolderInUse(self._in_use_message()) from None
        except OSError as e:
            reason = "permission denied" if isinstance(e, PermissionError) else (e.strerror or str(e))
            raise DataDirError(f"cannot write in the data folder {self.data_dir}: {reason}") from None
        try:
            left = read_holder(self.data_dir)
            if left is not None:
                log.info(
                    "data folder %s: taking over the lock left by %s, which is no longer running",
                    self.data_dir,
                    describe_holder(left),
                )
            info = {
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "command": self.command,
                "started_at": datetime.now(UTC).isoformat(timespec="seconds"),
            }
            self._write_info(info)
        except BaseException:
            self._lock.release()
            raise
        self.info = info
        return self

    def _write_info(self, info: dict) -> None:
        tmp = self.info_path.with_name(f"{INFO_NAME}.{os.getpid()}.tmp")
        try:
            tmp.write_text(json.dumps(info), encoding="utf-8")
            for attempt in range(20):
                try:
                    os.replace(tmp, self.info_path)
                    return
                except PermissionError:  # Windows: a second writer is reading the record right now
                    if attempt == 19:
                        raise
                    time.sleep(0.05)
        except OSError as e:
            tmp.unlink(missing_ok=True)
            raise DataDirError(
                f"cannot write in the data folder {self.data_dir}: "
                f"{'permission denied' if isinstance(e, PermissionError) else e}"
            ) from None

    def _in_use_message(self) -> str:
        info = read_holder(self.data_dir)
        deadline = time.monotonic() + 3.0
        while (info is None or _gone(info)) and time.monotonic() < deadline:
            time.sleep(0.1)  # the holder has only just taken the lock and not yet written its record
            info = read_holder(self.data_dir)
        who = (
            describe_holder(info)
            if info is not None and not _gone(info)
            else f"another mi-teleop (its lock file {self.lock_path} is held)"
        )
        return f"the data folder {self.data_dir} is in use by {who}; close it first"

    def release(self) -> None:
        if not self.held:
            return
        if (read_holder(self.data_dir) or {}).get("pid") == os.getpid():
            try:
                self.info_path.unlink()  # before the OS lock: the next holder writes its own
            except OSError:
                pass
        self.info = None
        self._lock.release()

    def __enter__(self) -> DataLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def lock_data_dir(arg: str | os.PathLike | None, command: str) -> DataLock:
    """The data folder of ``--data-dir`` (created if need be), locked for this writer, with its
    ``recordings`` folder. Raises DataDirError / DataFolderInUse before anything in it is changed."""
    lock = DataLock(resolve_data_dir(arg), command).acquire()
    try:
        (lock.data_dir / "recordings").mkdir(exist_ok=True)
    except OSError as e:
        lock.release()
        raise DataDirError(
            f"cannot write in the data folder {lock.data_dir}: "
            f"{'permission denied' if isinstance(e, PermissionError) else e.strerror}"
        ) from None
    return lock
