"""One writer per data folder (app/storage/lock.py): real processes, a real recording, kill -9.

A second writer is refused with exit code 2 and a message naming the holder, before it changes
anything (the first recording goes on unaltered: the defect was that the second start "recovered",
i.e. truncated and rewrote, the file the first was still writing); the lock of a killed holder is
taken over; a ``--data-dir`` that names a file is a clean exit 2."""

import json
import logging
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.paths import DB_NAME, DataDirError
from app.storage.lock import INFO_NAME, LOCK_NAME, DataFolderInUse, DataLock, lock_data_dir, pid_alive
from drivers.eeg.recording import read_recording
from tests import REPO, SHARED_DATA
from tests.fakes.lsl import FakeHeadset, Pump

CLI = [sys.executable, "-c", "import sys; from app.cli import main; sys.exit(main(sys.argv[1:]))"]

#: takes the data folder's writer lock exactly as the app's writers do, says so, holds it until stdin closes
HOLDER = textwrap.dedent("""
    import sys
    from app.storage.lock import lock_data_dir
    lock = lock_data_dir(sys.argv[1], "mi-teleop study")
    print("holding", flush=True)
    sys.stdin.read()
    lock.release()
""")


def start_holder(data_dir: Path) -> subprocess.Popen:
    child = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(data_dir)],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = child.stdout.readline()
    assert line.strip() == "holding", child.stderr.read()
    return child


def wait_for(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def ro_rows(db_path: Path, sql: str) -> list[tuple]:
    conn = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
    try:
        return conn.execute(sql).fetchall()
    finally:
        conn.close()


@pytest.mark.timeout(300)
def test_a_second_record_exits_2_naming_the_holder_and_the_first_recording_goes_on_unaltered(tmp_path, serials):
    data = tmp_path / "data"
    hs = [FakeHeadset(serials[0], 0), FakeHeadset(serials[1], 1)]
    argv = [
        "record",
        "--seconds",
        "600",
        "--headsets",
        ",".join(serials),
        "--participant",
        "P01",
        "--data-dir",
        str(data),
        "--yes",
    ]
    with Pump(hs):
        first = subprocess.Popen(CLI + argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = first.stdout.readline()
            while line and not line.startswith("recording to"):
                line = first.stdout.readline()
            assert line.startswith("recording to"), first.stderr.read()
            path = Path(line.split("recording to", 1)[1].strip())
            header = 256 * (16 + 1 + 1)  # 16 EEG signals and the annotation signal
            wait_for(lambda: path.stat().st_size > header + 2 * 7000, 60, "two records on disk")
            before = path.read_bytes()

            second = subprocess.run(CLI + argv, cwd=REPO, capture_output=True, text=True, timeout=120)

            assert first.poll() is None, "the first recording ended before the second writer tried"
            after = path.read_bytes()
            rows = ro_rows(data / DB_NAME, "select status, path from recordings")
        finally:
            if first.poll() is None:
                first.send_signal(signal.SIGTERM)  # record ends its recording cleanly on SIGTERM
            out, err = first.communicate(timeout=60)
    assert second.returncode == 2, second.stdout + second.stderr
    msg = second.stderr.strip()
    assert "\n" not in msg and "Traceback" not in second.stderr
    assert msg == (
        f"record: the data folder {data} is in use by mi-teleop record (PID {first.pid} on host "
        f"{socket.gethostname()}, since {msg.split('since ', 1)[1].split(')')[0]}); close it first"
    )
    # the second writer changed nothing: the file only grew (header still "count unknown", the
    # records before untouched), its row is still the one being written, no second row
    assert after[: len(before)] == before and after[236:244] == b"-1      "
    assert rows == [("recording", str(path.relative_to(data)))]

    assert first.returncode == 0, out + err
    ((status, n_samples, sha),) = ro_rows(data / DB_NAME, "select status, n_samples, sha256 from recordings")
    rec = read_recording(path)
    assert status == "complete" and n_samples == len(rec.data) >= len(before) // 100
    assert (np.diff(np.rint(rec.data[:, 0]) % 1000) % 1000 == 1).all()  # every sample, in order
    assert not (data / INFO_NAME).exists()  # released on exit


@pytest.mark.timeout(180)
def test_the_lock_of_a_killed_holder_is_taken_over_and_said_in_a_log_line(tmp_path, caplog, capsys):
    data = tmp_path / "data"
    holder = start_holder(data)
    info = json.loads((data / INFO_NAME).read_text())
    assert info["pid"] == holder.pid and info["host"] == socket.gethostname() and info["command"] == "mi-teleop study"
    with pytest.raises(DataFolderInUse, match=f"in use by mi-teleop study \\(PID {holder.pid} on host "):
        DataLock(data, "mi-teleop simulate").acquire()  # alive: refused
    holder.send_signal(signal.SIGKILL)
    holder.wait(10)
    holder.stdout.close()
    holder.stderr.close()
    holder.stdin.close()
    assert not pid_alive(holder.pid) and (data / INFO_NAME).exists()  # its record is left behind

    caplog.set_level(logging.INFO, logger="app.storage.lock")
    assert (
        main(
            [
                "simulate",
                "--data-dir",
                str(data),
                "--participant",
                "P01",
                "--datasets",
                "1",
                "--runs-per-dataset",
                "1",
                "--validation-runs",
                "0",
            ]
        )
        == 0
    )
    assert "1 x 1 calibration runs" in capsys.readouterr().out
    assert any(
        f"taking over the lock left by mi-teleop study (PID {holder.pid}" in r.getMessage() for r in caplog.records
    )
    assert ro_rows(data / DB_NAME, "select count(*) from runs") == [(1,)]
    assert not (data / INFO_NAME).exists()  # the new writer released it when done


def test_a_held_lock_without_its_record_still_gives_a_clean_message(tmp_path):
    data = tmp_path / "data"
    holder = start_holder(data)
    try:
        (data / INFO_NAME).unlink()  # as if the holder had not written it yet
        with pytest.raises(
            DataFolderInUse, match=f"in use by another mi-teleop \\(its lock file .*{LOCK_NAME} is held\\)"
        ):
            DataLock(data, "mi-teleop gui").acquire()
    finally:
        holder.communicate("", timeout=30)
    assert holder.returncode == 0
    with lock_data_dir(data, "mi-teleop gui") as lock:  # free again
        assert json.loads((data / INFO_NAME).read_text())["pid"] == os.getpid() and lock.held


def test_writers_refuse_a_folder_another_process_holds_before_any_change(tmp_path, capsys):
    data = tmp_path / "data"
    holder = start_holder(data)
    try:
        names = sorted(p.name for p in data.iterdir())
        for argv in (
            ["simulate", "--participant", "P01"],
            ["train", "--participant", "P01"],
            ["finetune", "--participant", "P01", "--day", "1"],
            [
                "import",
                "--participant",
                "P01",
                str(SHARED_DATA / "eegmmidb" / "S001" / "S001R04.edf"),
                "--events",
                "T0=N,T1=L,T2=R",
            ],
            ["record", "--seconds", "1", "--headsets", "UN-X.1,UN-X.2"],
            ["study", "--protocol", "demo", "--participant", "P01", "--day", "0", "--sim"],
        ):
            assert main([*argv, "--data-dir", str(data)]) == 2, argv
            err = capsys.readouterr().err
            assert err == (
                f"{argv[0]}: the data folder {data} is in use by mi-teleop study (PID {holder.pid} on "
                f"host {socket.gethostname()}, since {err.split('since ', 1)[1].split(')')[0]}); "
                "close it first\n"
            ), err
            assert sorted(p.name for p in data.iterdir()) == names  # no database, no recordings folder
    finally:
        holder.communicate("", timeout=30)


def test_a_data_dir_that_names_a_file_is_exit_2_with_a_clean_message(tmp_path):
    afile = tmp_path / "notes.txt"
    afile.write_text("not a folder")
    for argv in (
        ["simulate", "--participant", "P01"],
        ["record", "--seconds", "1", "--headsets", "UN-X.1,UN-X.2"],
        ["study", "--protocol", "demo", "--participant", "P01", "--day", "0", "--sim"],
    ):
        res = subprocess.run(
            CLI + [*argv, "--data-dir", str(afile)], cwd=REPO, capture_output=True, text=True, timeout=120
        )
        assert res.returncode == 2, res.stderr
        assert res.stderr == (
            f"{argv[0]}: the data folder {afile} is a file, not a folder: name a folder with "
            "--data-dir (it is created if need be)\n"
        )
    res = subprocess.run(
        CLI + ["simulate", "--participant", "P01", "--data-dir", str(afile / "sub")],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2 and res.stderr == (
        f"simulate: cannot create the data folder {afile / 'sub'}: a file is in the way of its path\n"
    )
    assert afile.read_text() == "not a folder" and sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    with pytest.raises(DataDirError):
        lock_data_dir(afile, "mi-teleop gui")


def unprivileged() -> list[str]:
    """A command prefix that runs a child without root's right to write anywhere (root ignores
    file modes), or none when this process is not root."""
    if getattr(os, "geteuid", lambda: 1)() != 0:
        return []
    assert shutil.which("setpriv"), "running the tests as root needs setpriv (util-linux) to drop root"
    # root without any capability: file modes apply to it as to its owner, and the checkout (which
    # may sit in a folder only root can enter, as a CI clone does) stays readable
    return ["setpriv", "--bounding-set=-all", "--inh-caps=-all", "--"]


def test_a_data_folder_that_cannot_be_written_is_exit_2_permission_denied(tmp_path):
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:  # a folder of its own, made unwritable below
        os.chmod(tmp, 0o755)
        data = Path(tmp) / "data"
        data.mkdir()
        os.chmod(data, 0o555)
        res = subprocess.run(
            unprivileged() + CLI + ["simulate", "--participant", "P01", "--data-dir", str(data)],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
            env=dict(os.environ, HOME=tmp),
        )
        assert res.returncode == 2, res.stderr
        assert res.stderr == f"simulate: cannot write in the data folder {data}: permission denied\n"
        assert list(data.iterdir()) == []
