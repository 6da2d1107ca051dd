"""Storage faults: a locked database never costs a sample, a failed migration leaves the database
as it was, a full disk ends the recording with a clear message and a file MNE opens.

Real parts: SQLite files locked by a second sqlite3 connection, real LSL headsets (the Pump), a
real full filesystem (a tmpfs mounted by root on Linux)."""

from __future__ import annotations

import errno
import os
import sqlite3
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pylsl
import pytest

from app.paths import DB_NAME
from app.session.live import LiveSession
from app.storage.db import MIGRATIONS, SCHEMA_VERSION, Database, DatabaseError
from app.storage.recorder import Recorder, recover_incomplete
from drivers.eeg import unicorn
from drivers.eeg.merge import Block
from drivers.eeg.recording import RecordingError, RecordingWriter, read_recording, recover
from protocols.markers import MARKER_STREAM_NAME, MARKER_STREAM_TYPE
from tests.fakes.lsl import FakeHeadset, Pump

SPR = 125  # samples per 0.5 s record


def wait_until(cond, timeout: float, what: str, step: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def header_count(path: Path) -> int:
    return int(path.read_bytes()[236:244])


def read_mne(path: Path):
    """MNE-Python opens the file with no warning (a wrong header record count warns)."""
    import mne

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return mne.io.read_raw_bdf(path, preload=True, verbose="error")


def continuous(counter_column: np.ndarray) -> bool:
    c = np.rint(counter_column) % 1000
    return len(c) > 1 and bool((np.diff(c) % 1000 == 1).all())


@pytest.fixture
def no_thread_deaths(monkeypatch):
    """Every exception that ends a thread, collected (the recorder thread must never die)."""
    died = []
    monkeypatch.setattr(threading, "excepthook", lambda args: died.append(args))
    return died


@pytest.fixture
def marker_outlet(serials):
    source_id = f"markers-{serials[0]}"
    outlet = pylsl.StreamOutlet(
        pylsl.StreamInfo(MARKER_STREAM_NAME, MARKER_STREAM_TYPE, 1, 0, pylsl.cf_string, source_id)
    )
    yield source_id, outlet
    del outlet


def start_live(serials, data_dir, source_id) -> LiveSession:
    live = LiveSession(serials, data_dir, markers=True, marker_source_id=source_id).start()
    assert live.acq.wait_for_samples(250, timeout=30), "the fake headsets delivered nothing"
    wait_until(lambda: live.acq.marker_reader.connected, 30, "the marker stream")
    return live


def hold_write_lock(db_path: Path) -> sqlite3.Connection:
    """Another program writing: a second connection holding the database's write lock."""
    blocker = sqlite3.connect(db_path, isolation_level=None, timeout=0)
    blocker.execute("BEGIN IMMEDIATE")
    return blocker


def file_markers(path: Path) -> dict[str, int]:
    rec = read_recording(path)
    return {text: int(round(onset * rec.sfreq)) for onset, _, text in rec.annotations}


# ---------------------------------------------------------------------------- migrations


def _failing_after(step):
    def migration(db):
        step(db)  # the real step's changes (tables, columns) ...
        db["half_done"].create({"id": int}, pk="id")
        raise RuntimeError("injected failure in the middle of the migration")

    return migration


@pytest.mark.parametrize("failing", [1, 2, 4])  # v2 (columns), v3 (tables + columns), v5 (last)
def test_a_migration_that_fails_halfway_leaves_the_old_version_and_the_next_start_migrates(tmp_path, failing):
    p = tmp_path / "s.sqlite"
    old = Database(p, migrations=MIGRATIONS[:failing])
    sid = old.start_session("P07", 0, ["UN-1", "UN-2"])
    rid = (
        old.db["recordings"]
        .insert(  # as that version wrote it
            {"session_id": sid, "path": "recordings/P07/a.bdf", "status": "complete", "n_samples": 500}
        )
        .last_pk
    )
    old.close()
    tables_before = set(sqlite3.connect(p).execute("select name, sql from sqlite_master").fetchall())

    broken = [*MIGRATIONS[:failing], _failing_after(MIGRATIONS[failing]), *MIGRATIONS[failing + 1 :]]
    with pytest.raises(
        DatabaseError,
        match=rf"migration to schema version {failing + 1} failed.*injected.*"
        rf"unchanged at schema version {failing}",
    ):
        Database(p, migrations=broken)

    # still opens at the old version with its data; not a trace of the failed step
    assert set(sqlite3.connect(p).execute("select name, sql from sqlite_master").fetchall()) == tables_before
    db = Database(p, migrations=MIGRATIONS[:failing])
    assert db.schema_version() == failing
    assert db.session(sid)["participant"] == "P07" and db.recording(rid)["n_samples"] == 500
    db.close()

    db = Database(p)  # the next start, with the good migrations
    assert db.schema_version() == SCHEMA_VERSION
    assert "half_done" not in db.db.table_names()
    r = db.recording(rid)
    assert r["status"] == "complete" and r["n_samples"] == 500 and r["n_clipped"] == 0
    assert db.session(sid)["participant"] == "P07"


def test_a_transaction_is_all_or_nothing(tmp_path):
    db = Database(tmp_path / "t.sqlite")
    with pytest.raises(RuntimeError):
        with db.transaction():
            db.add_events([{"kind": "marker", "value": "cue/R", "sample_index": 1}])
            raise RuntimeError("stop")
    assert db.db["events"].count == 0
    with db.transaction():
        db.add_events([{"kind": "marker", "value": "cue/R", "sample_index": 1}])
    assert db.db["events"].count == 1


# ---------------------------------------------------------------------------- a locked database


def test_a_database_locked_during_a_recording_costs_no_sample_and_the_markers_arrive_later(
    tmp_path, serials, marker_outlet, no_thread_deaths
):
    source_id, outlet = marker_outlet
    data_dir = tmp_path / "data"
    hs = [FakeHeadset(serials[0], 0), FakeHeadset(serials[1], 1)]
    with Pump(hs):
        live = start_live(serials, data_dir, source_id)
        try:
            rec = live.start_recording(participant="P05")
            wait_until(lambda: rec.seconds_on_disk >= 1.0, 20, "the first second on disk")
            blocker = hold_write_lock(data_dir / DB_NAME)
            try:
                locked_at_s = rec.seconds_on_disk
                for text in ("cue/L", "cue/R", "cue/N"):
                    outlet.push_sample([text])
                    time.sleep(0.3)
                # the markers are in the file while the database is still locked ...
                wait_until(
                    lambda: {"cue/L", "cue/R", "cue/N"} <= set(file_markers(rec.path)),
                    20,
                    "the markers in the file during the lock",
                )
                # ... and the samples go on reaching it, far beyond the recorder's busy timeout
                wait_until(lambda: rec.seconds_on_disk >= locked_at_s + 4.0, 30, "4 s more on disk during the lock")
                assert rec.db_error and "locked" in rec.db_error
                assert rec.error is None
                assert live.db.events(rec.recording_id, kind="marker") == []  # nothing got through
            finally:
                blocker.execute("ROLLBACK")
                blocker.close()
            # once the lock is gone the queued markers reach the database
            wait_until(
                lambda: len(live.db.events(rec.recording_id, kind="marker")) == 3,
                20,
                "the markers in the database after the lock",
            )
            wait_until(lambda: rec.db_error is None, 10, "the recorder to see the database again")
            result = live.stop_recording()
        finally:
            live.close()
    assert result.error is None and result.file_ok and result.db_error is None
    assert no_thread_deaths == []

    db = Database(data_dir / DB_NAME)
    row = db.recording(result.recording_id)
    assert row["status"] == "complete" and row["message"] == ""
    path = data_dir / row["path"]
    r = read_recording(path)
    # every sample the acquisition handed over is in the file, consecutive, nothing lost in the lock
    assert row["n_samples"] == result.n_samples == len(r.data) == rec.n_queued
    assert len(r.data) >= (locked_at_s + 4.0) * unicorn.SFREQ
    assert continuous(r.data[:, 0]) and continuous(r.data[:, 8])
    raw = read_mne(path)
    assert raw.n_times == len(r.data) and header_count(path) == len(r.data) // SPR
    in_file = file_markers(path)
    in_db = {e["value"]: e["sample_index"] for e in db.events(result.recording_id, kind="marker")}
    assert in_db == in_file and set(in_db) == {"cue/L", "cue/R", "cue/N"}


def test_the_final_row_update_failing_keeps_the_file_and_the_next_start_fixes_the_row(
    tmp_path, serials, marker_outlet, no_thread_deaths
):
    source_id, outlet = marker_outlet
    data_dir = tmp_path / "data"
    hs = [FakeHeadset(serials[0], 0), FakeHeadset(serials[1], 1)]
    with Pump(hs):
        live = start_live(serials, data_dir, source_id)
        try:
            rec = live.start_recording(participant="P06")
            rec.db_final_s = 1.0  # keep the test short; the default retries for 5 s
            wait_until(lambda: rec.seconds_on_disk >= 1.0, 20, "the first second on disk")
            blocker = hold_write_lock(data_dir / DB_NAME)
            try:
                outlet.push_sample(["cue/R"])
                wait_until(lambda: "cue/R" in file_markers(rec.path), 20, "the marker in the file")
                t = time.monotonic()
                result = live.stop_recording()  # the database is still locked at the end
                took = time.monotonic() - t
                reader = Database(data_dir / DB_NAME)  # readers still read
                row = reader.recording(result.recording_id)
                reader.close()
            finally:
                blocker.execute("ROLLBACK")
                blocker.close()
        finally:
            live.close()
    assert no_thread_deaths == [] and not rec._thread.is_alive()
    assert took < 10
    assert result.file_ok and result.file_error is None
    assert result.error == result.db_error
    assert "could not be finished within 1 s" in result.error and "locked" in result.error
    assert f"holds all {result.n_samples} samples" in result.error
    assert row["status"] == "recording"  # left open: the next start finishes it

    path = data_dir / row["path"]
    r = read_recording(path)
    assert r.complete and len(r.data) == result.n_samples
    assert read_mne(path).n_times == result.n_samples  # complete and readable before any repair
    assert continuous(r.data[:, 0])

    live = LiveSession(serials, data_dir, markers=False)  # the next start
    try:
        (fixed,) = live.recovered
        markers = live.db.events(fixed["id"], kind="marker")
    finally:
        live.close()
    assert fixed["status"] == "recovered" and "could not be finished when the recording ended" in fixed["message"]
    assert fixed["n_samples"] == result.n_samples and fixed["sha256"] == result.sha256
    assert [(m["value"], m["sample_index"]) for m in markers] == [("cue/R", file_markers(path)["cue/R"])]


def test_a_database_locked_at_start_refuses_the_recording_and_leaves_nothing(tmp_path):
    db = Database(tmp_path / "s.sqlite")
    path = tmp_path / "rec" / "x.bdf"
    path.parent.mkdir()
    blocker = hold_write_lock(db.path)
    try:
        rec = Recorder(BlockSource(), db, tmp_path, path)
        with pytest.raises(RecordingError, match=r"recording not started: the database .* is locked.*nothing"):
            rec.start()
    finally:
        blocker.execute("ROLLBACK")
        blocker.close()
    assert not path.exists() and db.recordings() == []


# ---------------------------------------------------------------------------- a full disk


class BlockSource:
    """The listener side of an Acquisition (add_listener/remove_listener), fed by the test
    faster than real time: the counter of each sample in every channel, so gaps show."""

    def __init__(self):
        self.listeners = []
        self.n = 0

    def add_listener(self, listener):
        self.listeners.append(listener)

    def remove_listener(self, listener):
        if listener in self.listeners:
            self.listeners.remove(listener)

    def feed(self, n: int) -> None:
        eeg = np.repeat((np.arange(self.n, self.n + n) % 1000)[:, None], 16, axis=1).astype(np.float32)
        block = Block(start=1000 + self.n, eeg=eeg, gaps=[])
        self.n += n
        for listener in list(self.listeners):
            listener.on_block(block, eeg)

    def marker(self, text: str) -> None:
        for listener in list(self.listeners):
            listener.on_marker(1000 + self.n, text, 0.0)


@pytest.fixture
def small_disk(tmp_path, monkeypatch):
    """A 256 KiB filesystem. On Linux as root (this project's test machines) a real tmpfs, and
    the mount must work; elsewhere (Windows, macOS, an unprivileged CI user) writes beyond
    256 KiB in the folder fail with ENOSPC, injected at os.pwrite (the writer's only write)."""
    folder = tmp_path / "small"
    folder.mkdir()
    size = 256 * 1024
    if sys.platform.startswith("linux") and os.geteuid() == 0:
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)], check=True)
        try:
            yield folder, "tmpfs"
        finally:
            subprocess.run(["umount", "-l", str(folder)], check=True)
        return
    real_pwrite = os.pwrite

    def pwrite(fd, data, offset):  # the recording writer is the only os.pwrite user here
        room = size - offset
        if room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_pwrite(fd, bytes(data)[:room], offset)  # a short write, then ENOSPC

    monkeypatch.setattr(os, "pwrite", pwrite)
    yield folder, "injected"


def test_a_full_disk_ends_the_recording_with_a_clear_message_and_a_file_mne_opens(
    tmp_path, small_disk, no_thread_deaths
):
    folder, how = small_disk
    db = Database(tmp_path / "s.sqlite")  # the database on another (roomy) disk
    src = BlockSource()
    path = folder / "P07_recording.bdf"
    rec = Recorder(src, db, tmp_path, path, subject_code="P07").start()
    deadline = time.monotonic() + 60
    while not rec.wait(0) and time.monotonic() < deadline:  # until the disk is full
        if src.n % 200 == 0:
            src.marker(f"cue/{src.n}")
        src.feed(25)
        time.sleep(0.002)
    assert rec.wait(5), "the recording did not stop on the full disk"
    result = rec.stop()
    assert no_thread_deaths == []

    assert result.file_error == result.error and result.db_error is None and not result.file_ok
    assert result.error.startswith(f"the disk holding {path} is full: No space left on device"), result.error
    assert "safely on disk and readable" in result.error
    n = result.n_samples
    assert n > 10 * SPR and n % SPR == 0 and n < src.n  # every complete record, no partial one
    w = rec.writer
    assert path.stat().st_size == 256 * 18 + (n // SPR) * w._record_bytes
    assert header_count(path) == n // SPR  # the header's count is right: no repair needed
    assert not recover(path).changed
    r = read_recording(path)
    assert r.complete and len(r.data) == n and continuous(r.data[:, 0]) and continuous(r.data[:, 15])
    raw = read_mne(path)
    assert raw.n_times == n
    np.testing.assert_allclose(raw.get_data()[0] * 1e6, np.arange(n) % 1000, atol=0.05)
    # every marker with its onset in the records on disk is there, at its sample
    want = {f"cue/{k}": k for k in range(0, n, 200)}
    got = {
        d: int(round(o * 250))
        for o, d in zip(raw.annotations.onset, raw.annotations.description)
        if d.startswith("cue/")
    }
    assert got == want

    row = db.recording(result.recording_id)
    assert row["status"] == "failed" and row["message"] == result.error and row["n_samples"] == n
    assert row["sha256"] == result.sha256
    assert {e["value"] for e in db.events(result.recording_id, kind="marker")} >= set(want)


@pytest.mark.parametrize("marker_first", [True, False], ids=["marker-then-stop", "stop-then-marker"])
def test_a_stop_waits_for_the_samples_of_a_marker_that_came_ahead_of_them(tmp_path, marker_first):
    """The run's last marker can reach the recorder before its samples (they come in chunks): the
    file ends on the record holding the marker, with real samples there, not padding."""
    db = Database(tmp_path / "s.sqlite")
    src = BlockSource()
    path = tmp_path / "P07_recording.bdf"
    rec = Recorder(src, db, tmp_path, path, subject_code="P07").start()
    src.feed(3 * SPR + 10)
    ahead = 1000 + src.n + SPR + 40  # in the record after the one the stop would end on
    steps = [lambda: src.listeners[0].on_marker(ahead, "run/end", 0.0), rec.request_stop]
    for step in steps if marker_first else steps[::-1]:
        step()
    assert not rec.wait(0.5), "the recording ended before the marker's samples arrived"
    while not rec.wait(0):
        src.feed(5)
        time.sleep(0.002)
    result = rec.stop()
    assert result.error is None
    r = read_recording(path)
    assert r.n_padding == 0 and len(r.data) == result.n_samples == 5 * SPR and continuous(r.data[:, 0])
    assert [(round(onset * 250), text) for onset, _, text in r.annotations] == [(ahead - 1000, "run/end")]
    assert read_mne(path).n_times == len(r.data)


def test_a_marker_with_a_time_far_ahead_does_not_keep_the_recording_open(tmp_path):
    """A marker 20 s ahead of the samples (a wrong clock) is not waited for: the stop ends the file
    on the next record boundary, and the marker's onset lies in padding, as the reader says."""
    db = Database(tmp_path / "s.sqlite")
    src = BlockSource()
    path = tmp_path / "P07_recording.bdf"
    rec = Recorder(src, db, tmp_path, path, subject_code="P07").start()
    src.feed(3 * SPR + 10)
    src.listeners[0].on_marker(1000 + src.n + 20 * 250, "cue/R", 0.0)
    rec.request_stop()
    while not rec.wait(0) and src.n < 30 * 250:  # feeding faster than real time, past the marker too
        src.feed(5)
        time.sleep(0.002)
    result = rec.stop()
    assert result.error is None and result.n_samples == 4 * SPR, "the recording waited for the marker's samples"
    assert len(read_recording(path).data) == 4 * SPR


# ---------------------------------------------------------------------------- ENOSPC elsewhere


def _writer(path) -> RecordingWriter:
    return RecordingWriter(
        path, unicorn.CHANNEL_NAMES, gap_groups={"D1": range(8), "D2": range(8, 16)}, subject_code="P07"
    )


def _ramp(start, n):
    return np.repeat((np.arange(start, start + n) % 1000)[:, None], 16, axis=1).astype(float)


def _enospc():
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_enospc_on_fsync_drops_the_unsynced_record_and_keeps_the_rest(tmp_path, monkeypatch):
    path = tmp_path / "f.bdf"
    w = _writer(path)
    w.append(_ramp(0, 3 * SPR))
    real_fsync, calls = os.fsync, []

    def fsync(fd):
        calls.append(fd)
        if len(calls) == 1:  # the 4th record's fsync: its blocks could not be allocated
            raise _enospc()
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    with pytest.raises(RecordingError, match=r"the disk holding .* is full: No space left on device\. 1\.5 s"):
        w.append(_ramp(3 * SPR, 2 * SPR))
    summary = w.close()  # the header count is written and fsynced on the second try
    assert summary.error and summary.n_samples == 3 * SPR and summary.n_records == 3
    assert header_count(path) == 3 and path.stat().st_size == 256 * 18 + 3 * w._record_bytes
    raw = read_mne(path)
    assert raw.n_times == 3 * SPR
    assert continuous(read_recording(path).data[:, 0])


@pytest.mark.parametrize("fault", ["header write", "header fsync"])
def test_enospc_on_the_header_rewrite_keeps_every_record_and_recovery_fixes_the_count(tmp_path, monkeypatch, fault):
    path = tmp_path / "h.bdf"
    db = Database(tmp_path / "s.sqlite")
    rid = db.add_recording(str(path), channel_names=unicorn.CHANNEL_NAMES)
    w = _writer(path)
    w.append(_ramp(0, 4 * SPR))
    real_pwrite = os.pwrite

    def pwrite(fd, data, offset):
        if offset == 236:  # the record count
            raise _enospc()
        return real_pwrite(fd, data, offset)

    def fsync(fd):
        raise _enospc()

    monkeypatch.setattr(
        os, "pwrite" if fault == "header write" else "fsync", pwrite if fault == "header write" else fsync
    )
    with pytest.raises(RecordingError) as info:
        w.close()
    monkeypatch.undo()
    msg = str(info.value)
    assert msg.startswith(f"the disk holding {path} is full: No space left on device: the record count")
    assert "all 2.0 s (500 samples, 4 records) are safely on disk" in msg
    assert w.summary.error == msg and w.summary.n_samples == 500
    r = read_recording(path)
    assert len(r.data) == 500 and continuous(r.data[:, 0])
    db.update_recording(rid, status="failed", message=msg)  # what the recorder stores
    if fault == "header write":  # the count is still "unknown": the next start repairs it
        assert header_count(path) == -1
        (row,) = recover_incomplete(db, tmp_path)
        assert row["status"] == "failed" and "header repaired" in row["message"]
    else:  # written, only its fsync failed: nothing to repair
        assert header_count(path) == 4
    assert recover_incomplete(db, tmp_path) == []
    assert header_count(path) == 4 and read_mne(path).n_times == 500


def test_enospc_reported_at_close_is_an_error_not_a_silent_success(tmp_path, monkeypatch):
    path = tmp_path / "c.bdf"
    w = _writer(path)
    w.append(_ramp(0, 2 * SPR))
    real_close = os.close

    def close(fd):  # a network filesystem flushes at close and reports the failure there
        real_close(fd)
        if fd == w._fd:
            raise _enospc()

    monkeypatch.setattr(os, "close", close)
    with pytest.raises(RecordingError, match=r"is full: No space left on device: closing the file failed"):
        w.close()
    monkeypatch.undo()
    assert w.summary.error and w.summary.n_samples == 250 and header_count(path) == 2
