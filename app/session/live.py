"""The live session behind the researcher window and ``mi-teleop record``: acquisition,
signal quality, recording and the database, with no Qt (the window only polls it).

It writes the data folder, so it holds the folder's writer lock (:mod:`app.storage.lock`) from
before it opens the database and recovers interrupted recordings until :meth:`LiveSession.close`:
recovery only ever touches recordings that no live process is writing."""

from __future__ import annotations

import logging
from pathlib import Path

from app.paths import DB_NAME
from app.storage.db import Database
from app.storage.lock import DataLock, lock_data_dir
from app.storage.recorder import Recorder, RecorderResult, recording_path, recover_incomplete
from drivers.eeg import unicorn
from drivers.eeg.acquisition import Acquisition
from drivers.eeg.quality import ChannelQuality, assess, bad_channels

log = logging.getLogger(__name__)

#: busy timeout (s) of the live session's database connection, which the GUI thread uses
GUI_DB_TIMEOUT_S = 1.0


class LiveSession:
    def __init__(
        self,
        serials=unicorn.DEFAULT_SIM_SERIALS,
        data_dir=None,
        markers: bool = True,
        out_dir: Path | None = None,
        marker_source_id: str | None = None,
        lock: DataLock | None = None,
        command: str = "mi-teleop",
    ):
        """``lock``: the data folder's writer lock, already taken by the caller (who releases it);
        without one the session takes it for ``command`` (DataDirError / DataFolderInUse when it
        cannot) and releases it on close."""
        self.serials = tuple(serials)
        self._own_lock = lock is None
        self.lock = lock_data_dir(data_dir, command) if lock is None else lock
        self.data_dir = self.lock.data_dir
        self.out_dir = Path(out_dir) if out_dir else None
        self.db = None
        try:
            # the GUI thread writes through this connection: a locked database (another program)
            # makes a write fail after GUI_DB_TIMEOUT_S (the study keeps the change and retries)
            # instead of freezing the window for the default 10 s
            self.db = Database(self.data_dir / DB_NAME, timeout=GUI_DB_TIMEOUT_S)
            self.recovered = recover_incomplete(self.db, self.data_dir)
            for row in self.recovered:
                log.warning("recording %s: %s", row["path"], row["message"])
            self.acq = Acquisition(self.serials, markers=markers, marker_source_id=marker_source_id)
        except BaseException:
            if self.db is not None:
                self.db.close()
            self._release_lock()
            raise
        self.recorder: Recorder | None = None
        self.last_result: RecorderResult | None = None
        self.session_id: int | None = None

    def start(self) -> LiveSession:
        self.acq.start()
        return self

    def close(self) -> None:
        if self.recorder is not None:
            self.stop_recording()
        self.acq.stop()
        self.db.close()
        self._release_lock()

    def _release_lock(self) -> None:
        if self._own_lock:
            self.lock.release()

    # ---- quality ------------------------------------------------------------------------
    def quality(self) -> list[ChannelQuality]:
        data, _ = self.acq.latest(int(2 * unicorn.SFREQ))
        return assess(data, unicorn.CHANNEL_NAMES, unicorn.SFREQ)

    # ---- recording ----------------------------------------------------------------------
    @property
    def recording(self) -> bool:
        return self.recorder is not None

    def start_recording(
        self,
        participant: str | None = None,
        day_index: int = 0,
        kind: str = "recording",
        report: list[ChannelQuality] | None = None,
        on_done=None,
    ) -> Recorder:
        """Start recording; the signal-quality verdict of every electrode at this moment is
        stored with the recording (``accepted`` = 1: the researcher went ahead)."""
        if self.recorder is not None:
            raise RuntimeError("a recording is already running")
        if participant:
            participant = self.db.add_participant(participant)
            if self.session_id is None:
                self.session_id = self.db.start_session(participant, day_index, self.serials)
        report = report if report is not None else self.quality()
        folder = self.out_dir or self.data_dir / "recordings" / (participant or "nocode")
        path = recording_path(folder, participant, kind)
        rec = Recorder(
            self.acq,
            self.db,
            self.data_dir,
            path,
            session_id=self.session_id,
            kind=kind,
            subject_code=participant or "X",
            on_done=on_done,
        ).start()
        self.db.add_quality_check(report, session_id=self.session_id, recording_id=rec.recording_id, accepted=True)
        if bad_channels(report):
            self.db.add_events(
                [
                    {
                        "session_id": self.session_id,
                        "recording_id": rec.recording_id,
                        "kind": "quality_override",
                        "value": ", ".join(f"{q.channel}:{q.verdict}" for q in bad_channels(report)),
                        "sample_index": 0,
                    }
                ]
            )
        self.recorder = rec
        return rec

    def finish_recording(self) -> Recorder | None:
        """Let the running recording end on its next record boundary without waiting for it
        (its ``on_done`` callback reports the result)."""
        rec, self.recorder = self.recorder, None
        if rec is not None:
            rec.request_stop()
        return rec

    def stop_recording(self) -> RecorderResult:
        rec, self.recorder = self.recorder, None
        if rec is None:
            raise RuntimeError("no recording is running")
        self.last_result = rec.stop()
        return self.last_result
