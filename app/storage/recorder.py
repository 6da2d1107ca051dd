"""Recording the live merged signal: an acquisition listener with its own writer thread.

The acquisition thread only queues blocks and markers (fast, never blocks); the writer thread
wakes every 0.25 s, appends them to the BDF+ file (each 0.5 s record written and fsynced as soon
as it is full, so the file is at most 0.75 s behind the stream) and stores gaps and markers as
events in the database. ``stop()`` ends on a record boundary, so a
normal recording carries no padding. After a crash the file holds every complete record and
:func:`recover_incomplete` (run whenever the app opens a data folder) finishes it and its row.
"""
from __future__ import annotations

import logging
import math
import queue
import threading
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from drivers.eeg import unicorn
from drivers.eeg.merge import Block
from drivers.eeg.recording import RecordingError, RecordingWriter, file_sha256, read_recording, recover

from .db import Database, now_iso

log = logging.getLogger(__name__)

GAP_GROUPS = {"D1": list(range(0, 8)), "D2": list(range(8, 16))}


def relative_to(path: Path, base: Path) -> str:
    try:
        return str(path.resolve().relative_to(base.resolve()))
    except ValueError:
        return str(path.resolve())


def recording_path(folder: Path, participant: str | None, kind: str, when: datetime | None = None) -> Path:
    """``<folder>/<code>_<kind>_<UTC time>.bdf``: a code and a time, never a name; never an
    existing file."""
    when = when or datetime.now(timezone.utc)
    stamp = when.strftime("%Y%m%dT%H%M%SZ")
    code = participant or "nocode"
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{code}_{kind}_{stamp}.bdf"
    k = 1
    while path.exists():
        k += 1
        path = folder / f"{code}_{kind}_{stamp}-{k}.bdf"
    return path


@dataclass
class RecorderResult:
    recording_id: int
    path: Path
    n_samples: int
    sha256: str
    gaps: list[dict]
    error: str | None


class Recorder:
    """Listens to an :class:`~drivers.eeg.acquisition.Acquisition` and records what it merges."""

    def __init__(self, acquisition, db: Database, data_dir: Path, path: Path, session_id: int | None = None,
                 kind: str = "recording", subject_code: str = "X", on_done=None):
        self.acq = acquisition
        self.db = db
        self.data_dir = Path(data_dir)
        self.path = Path(path)
        self.session_id = session_id
        self.kind = kind
        self.subject_code = subject_code
        self.writer: RecordingWriter | None = None
        self.recording_id: int | None = None
        self.first_slot: int | None = None
        self.error: str | None = None
        self.n_queued = 0
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._target: int | None = None  # samples to end at, once stopping
        self._done = threading.Event()
        self._stop_wait = threading.Event()  # set: stop batching, write at once
        self.drain_s = 0.25
        self._gaps: list[dict] = []
        self._result: RecorderResult | None = None
        #: called (in the recorder thread) with the RecorderResult once the file is closed
        self.on_done = on_done

    # ---- control (GUI / command thread) -----------------------------------------------
    def start(self) -> "Recorder":
        self.writer = RecordingWriter(
            self.path, unicorn.CHANNEL_NAMES, sfreq=unicorn.SFREQ, gap_groups=GAP_GROUPS,
            subject_code=self.subject_code,
        )
        self.recording_id = self.db.add_recording(
            relative_to(self.path, self.data_dir), self.session_id, kind=self.kind,
            channel_names=unicorn.CHANNEL_NAMES, sfreq=unicorn.SFREQ,
        )
        self._thread.start()
        self.acq.add_listener(self)
        return self

    @property
    def seconds_on_disk(self) -> float:
        return self.writer.n_samples_on_disk / unicorn.SFREQ if self.writer else 0.0

    def stop_at(self, n_samples: int) -> None:
        """End the recording after exactly ``n_samples`` (rounded up to a whole 0.5 s record)."""
        spr = self.writer.samples_per_record
        self._queue.put(("limit", math.ceil(n_samples / spr) * spr))

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the file is closed (after ``stop_at`` or an error)."""
        return self._done.wait(timeout)

    def request_stop(self) -> None:
        """Finish on the next record boundary without waiting (``on_done`` reports the end)."""
        self._queue.put(("stop", None))

    @property
    def result(self) -> RecorderResult | None:
        return self._result

    def stop(self, timeout: float = 3.0) -> RecorderResult:
        """Finish on the next 0.5 s record boundary (waiting at most ``timeout`` for the samples
        to get there), close the file and complete its database row."""
        self._queue.put(("stop", None))
        self._done.wait(timeout)
        if not self._done.is_set():
            self._queue.put(("force", None))
            self._done.wait(timeout)
        self.acq.remove_listener(self)
        self._thread.join(timeout)
        if self._result is None:
            raise RecordingError(f"the recorder of {self.path} did not finish within {2 * timeout:.0f} s")
        return self._result

    # ---- acquisition listener (acquisition thread: queue only) ------------------------
    def on_block(self, block: Block, filtered: np.ndarray) -> None:
        if self.first_slot is None:
            self.first_slot = block.start
        self._queue.put(("block", block))

    def on_marker(self, sample_index: int, text: str, lsl_time: float) -> None:
        self._queue.put(("marker", (sample_index, text, lsl_time)))

    # ---- writer thread ----------------------------------------------------------------
    def _run(self) -> None:
        """Drain the queue every ``drain_s`` (one wake-up instead of one per block)."""
        spr = self.writer.samples_per_record
        try:
            while True:
                items = [self._queue.get()]
                self._stop_wait.wait(self.drain_s)
                while True:
                    try:
                        items.append(self._queue.get_nowait())
                    except queue.Empty:
                        break
                if self._handle(items, spr):
                    break
        except RecordingError as e:
            self.error = str(e)
            log.error("%s", e)
        except Exception as e:  # never leave the file without a finished row
            self.error = f"recording stopped: {type(e).__name__}: {e}"
            log.exception("recorder failed")
        finally:
            self._finish()

    def _handle(self, items, spr: int) -> bool:
        """Write a batch of queued items in order; True when the recording is complete."""
        for kind, item in items:
            if kind == "block":
                self._write_block(item)
            elif kind == "marker":
                self._write_marker(*item)
            elif kind == "stop":
                target = math.ceil(self.n_queued / spr) * spr
                self._target = target if self._target is None else min(self._target, target)
                self._stop_wait.set()
            elif kind == "limit":
                self._target = item
            elif kind == "force":
                return True
            if self._target is not None and self.n_queued >= self._target:
                return True
        return False

    def _write_block(self, block: Block) -> None:
        eeg = block.eeg
        if self._target is not None:
            eeg = eeg[: max(0, self._target - self.n_queued)]
        if len(eeg):
            self.writer.append(eeg)
            self.n_queued += len(eeg)
        events = []
        for g in block.gaps:
            s = max(g.start - self.first_slot, 0)
            if g.stop - self.first_slot <= 0:
                continue
            gap = {"device": g.device + 1, "start": s, "length": g.stop - self.first_slot - s, "reason": g.reason}
            self._gaps.append(gap)
            events.append({
                "session_id": self.session_id, "recording_id": self.recording_id, "kind": "gap",
                "value": f"D{g.device + 1} {g.reason}", "sample_index": s, "duration_samples": gap["length"],
            })
        self.db.add_events(events)

    def _write_marker(self, sample_index: int, text: str, lsl_time: float) -> None:
        if self.first_slot is None:
            return
        idx = sample_index - self.first_slot
        if idx < 0:
            return
        self.writer.annotate(idx, 0, text)
        self.db.add_events([{
            "session_id": self.session_id, "recording_id": self.recording_id, "kind": "marker",
            "value": text, "lsl_time": lsl_time, "sample_index": idx,
        }])

    def _finish(self) -> None:
        summary = None
        try:
            summary = self.writer.close()
        except RecordingError as e:
            self.error = self.error or str(e)
        except Exception as e:  # pragma: no cover
            self.error = self.error or f"{type(e).__name__}: {e}"
        n = summary.n_samples if summary else self.writer.n_samples_on_disk
        sha = summary.sha256 if summary else ""
        status = "failed" if self.error else "complete"
        self.db.update_recording(
            self.recording_id, status=status, n_samples=n, sha256=sha, ended_at=now_iso(),
            n_gaps=len(self._gaps), gap_samples=sum(g["length"] for g in self._gaps), gaps=self._gaps,
            first_slot=self.first_slot or 0, message=self.error or "",
            n_clipped=summary.n_clipped if summary else 0,
        )
        self._result = RecorderResult(self.recording_id, self.path, n, sha, list(self._gaps), self.error)
        self.acq.remove_listener(self)
        self._done.set()
        if self.on_done is not None:
            try:
                self.on_done(self._result)
            except Exception:  # pragma: no cover - a callback must not kill the thread silently
                log.exception("recorder on_done callback failed")


def recover_incomplete(db: Database, data_dir: Path) -> list[dict]:
    """Finish every recording a crash left open: cut its partial record, fix the header, and
    complete its row from the file itself. Returns the rows it changed."""
    changed = []
    for row in db.recordings(status="recording"):
        path = Path(row["path"])
        path = path if path.is_absolute() else Path(data_dir) / path
        try:
            res = recover(path)
            rec = read_recording(path)
            gaps = [{"group": g, "start": s, "length": n} for g, spans in rec.gaps.items() for s, n in spans]
            db.update_recording(
                row["id"], status="recovered", n_samples=len(rec.data), sha256=file_sha256(path),
                ended_at=now_iso(), n_gaps=len(gaps), gap_samples=sum(g["length"] for g in gaps), gaps=gaps,
                message=f"recovered after the app stopped unexpectedly: {res.duration:.1f} s on disk",
            )
        except RecordingError as e:
            db.update_recording(row["id"], status="failed", message=f"could not recover: {e}")
        except FileNotFoundError:
            db.update_recording(row["id"], status="failed", message=f"file missing: {path}")
        changed.append(db.recording(row["id"]))
    return changed
