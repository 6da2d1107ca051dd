"""The study's background training in its own process: below the app's priority, cancellable, a
crash reported as such, and no training left running when the app is gone. Real spawned
processes, a real SQLite file."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from app.storage.db import Database
from app.training.job import TrainRequest
from app.training.offline_runs import simulate_day
from app.training.process import TRAINING_NICE, TrainingProcess

# the child runs niced: on a loaded machine its first epoch may take minutes
pytestmark = pytest.mark.timeout(900)

ROOT = Path(__file__).resolve().parents[3]


def _day(tmp_path, code="T01"):
    (tmp_path / "recordings").mkdir(exist_ok=True)
    db = Database(tmp_path / "mi-teleop.sqlite")
    simulate_day(db, tmp_path, code, 0, datasets=1, runs_per_dataset=1, validation_runs=0)
    return db


class _Calls:
    def __init__(self):
        self.progress, self.status, self.done = [], [], []
        self.finished = threading.Event()

    def on_done(self, ok, message, result):
        self.done.append((ok, message, result))
        self.finished.set()


def _start(db, tmp_path, calls, epochs=200, **kw):
    req = TrainRequest("pretrain", "T01", 0, epochs=epochs, seed=0, num_threads=1)
    return TrainingProcess(
        db.path, tmp_path, req, on_done=calls.on_done, on_progress=calls.progress.append, on_status=calls.status.append
    )


def _wait(cond, timeout=400.0):
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return True
    try:  # a zombie nobody reaped yet has ended too
        return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0] == "Z"
    except (OSError, IndexError):
        return False


def test_a_cancelled_training_stops_in_its_own_lower_priority_process_and_keeps_its_checkpoint(tmp_path):
    db = _day(tmp_path)
    calls = _Calls()
    tp = _start(db, tmp_path, calls)
    _wait(lambda: calls.progress)  # one epoch done, in the child
    assert tp.proc.pid != os.getpid() and tp.running
    if hasattr(os, "getpriority"):
        assert os.getpriority(os.PRIO_PROCESS, tp.proc.pid) >= TRAINING_NICE > os.getpriority(os.PRIO_PROCESS, 0)
    assert tp.stop(400) and calls.finished.is_set()  # cancelled: it stopped by itself, not killed
    ok, message, res = calls.done[0]
    assert not ok and res.cancelled and "resumes from its checkpoint" in message
    assert calls.progress[0].epoch == 1 and calls.progress[0].epochs == 200
    assert any("training data" in s for s in calls.status)
    assert list((tmp_path / "models" / "T01").glob("*.ckpt"))  # the next start resumes
    assert db.models("T01") == []  # nothing registered for a cancelled training
    assert not tp.proc.is_alive()


def test_a_training_process_that_dies_is_reported_as_failed_and_registers_nothing(tmp_path):
    db = _day(tmp_path)
    calls = _Calls()
    tp = _start(db, tmp_path, calls)
    _wait(lambda: calls.status)  # it is running
    tp.kill()
    assert calls.finished.wait(400)
    ok, message, res = calls.done[0]
    assert not ok and res is None
    assert "training process ended unexpectedly" in message and "exit code" in message
    assert len(calls.done) == 1 and db.models("T01") == []


def test_no_training_goes_on_when_the_app_is_gone(tmp_path):
    """The app killed mid-training (a crash, the task manager): its training child cancels at the
    next batch and exits, instead of holding a core for the rest of a 500-epoch pre-training."""
    db = _day(tmp_path)
    db.close()
    app = textwrap.dedent(
        f"""
        import sys, time
        from app.training.job import TrainRequest
        from app.training.process import TrainingProcess
        if __name__ == "__main__":
            started = []
            tp = TrainingProcess({str(tmp_path / "mi-teleop.sqlite")!r}, {str(tmp_path)!r},
                                 TrainRequest("pretrain", "T01", 0, epochs=500, num_threads=1),
                                 on_done=lambda *a: None, on_progress=started.append)
            while not started:
                time.sleep(0.05)
            print(tp.proc.pid, flush=True)
            time.sleep(600)
        """
    )
    script = tmp_path / "fake_app.py"
    script.write_text(app)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        child = int(parent.stdout.readline())
        assert not _gone(child)
        parent.kill()
        parent.wait(30)
        _wait(lambda: _gone(child))
    finally:
        parent.kill()
    # it stopped at a batch boundary: the checkpoint of its last epoch is there for the next start
    assert list((tmp_path / "models" / "T01").glob("*.ckpt"))


def test_a_damaged_study_database_is_named_and_left_as_it_was(tmp_path):
    db_file = tmp_path / "mi-teleop.sqlite"
    junk = b"not a database" * 100
    db_file.write_bytes(junk)
    calls = _Calls()
    TrainingProcess(db_file, tmp_path, TrainRequest("finetune", "P01", 1), on_done=calls.on_done)
    assert calls.finished.wait(400)
    ok, message, res = calls.done[0]
    assert not ok and res is None
    assert str(db_file) in message and "not a mi-teleop database" in message and "Traceback" not in message
    assert db_file.read_bytes() == junk  # nothing written to it
