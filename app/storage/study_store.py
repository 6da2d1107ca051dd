"""Persisting a study day: the session's protocol and seed, every run attempt, every phase.

:class:`StudyStore` is the study's listener: each change of the state machine becomes a row
(written at once, so a crash loses nothing that happened), and :meth:`StudyStore.load` gives the
records back so that a reopened session continues at its first incomplete run.
"""

from __future__ import annotations

import json
import secrets
from dataclasses import asdict

from app.storage.db import Database, now_iso
from protocols.schedule import build_run
from protocols.schema import Protocol
from protocols.study import PhaseRecord, RunRecord, Study


class ProtocolChangedError(RuntimeError):
    pass


def open_session(
    db: Database,
    participant: str,
    day_index: int,
    protocol: Protocol,
    headsets,
    seed: int | None = None,
    new: bool = False,
) -> tuple[int, int, bool]:
    """The open session of this participant, day and protocol (resumed), or a new one.
    Returns (session_id, seed, resumed). A session whose protocol file has changed since it was
    started is not resumed silently: its schedule would no longer be the stored one."""
    code = db.add_participant(participant)
    if not new:
        rows = list(
            db.db["sessions"].rows_where(
                "participant = ? and day_index = ? and protocol = ? and status = 'open'",
                [code, day_index, protocol.name],
                order_by="id desc",
                limit=1,
            )
        )
        if rows:
            row = rows[0]
            if row["protocol_sha256"] and row["protocol_sha256"] != protocol.sha256:
                raise ProtocolChangedError(
                    f"session {row['id']} of {code}, day {day_index} was started with a different version of "
                    f"protocol {protocol.name!r} ({row['protocol_sha256'][:12]}, now {protocol.sha256[:12]}); "
                    "restore the original file or start a new session"
                )
            return row["id"], int(row["seed"]), True
    seed = secrets.randbelow(2**31) if seed is None else int(seed)
    sid = db.start_session(code, day_index, headsets, protocol=protocol.name)
    db.db["sessions"].update(
        sid, {"seed": seed, "protocol_sha256": protocol.sha256, "protocol_text": protocol.text, "state": "idle"}
    )
    return sid, seed, False


class StudyStore:
    def __init__(self, db: Database, session_id: int):
        self.db = db
        self.session_id = session_id

    # ---- loading ------------------------------------------------------------------------
    def load(self) -> tuple[list[RunRecord], list[PhaseRecord]]:
        """The stored runs and phases. A run still marked running was interrupted (the app
        stopped during it): it is marked incomplete here, kept, and will be redone."""
        with self.db._lock:
            self.db.db.execute(
                "update runs set status = 'incomplete', ended_at = ?, "
                "note = coalesce(nullif(note, ''), 'the app stopped during the run') "
                "where session_id = ? and status = 'running'",
                [now_iso(), self.session_id],
            )
        runs = [
            RunRecord((r["phase_index"], r["block"], r["run"]), r["attempt"], r["status"], r["seed"], r["note"] or "")
            for r in self.db.db["runs"].rows_where("session_id = ?", [self.session_id], order_by="id")
        ]
        phases = [
            PhaseRecord(r["phase_index"], r["status"], r["reason"] or "")
            for r in self.db.db["phases"].rows_where("session_id = ?", [self.session_id], order_by="id")
        ]
        return runs, phases

    def runs(self) -> list[dict]:
        return list(self.db.db["runs"].rows_where("session_id = ?", [self.session_id], order_by="id"))

    def run_row(self, key, attempt) -> dict | None:
        rows = list(
            self.db.db["runs"].rows_where(
                "session_id = ? and phase_index = ? and block = ? and run = ? and attempt = ?",
                [self.session_id, *key, attempt],
            )
        )
        return rows[0] if rows else None

    # ---- study listener ---------------------------------------------------------------------
    def on_state(self, study: Study, old: str, new: str) -> None:
        fields = {"state": new}
        if new in ("done", "ended"):
            fields.update(status=new, ended_at=now_iso())
        with self.db._lock:
            self.db.db["sessions"].update(self.session_id, fields)

    def on_run(self, study: Study, rec: RunRecord, cue_onset_errors_ms: list[float] | None = None) -> None:
        """``cue_onset_errors_ms``: the run's cue onset errors (marker time - scheduled onset, ms, in
        cue order), stored with the row's update when the run ends (one write per run)."""
        row = self.run_row(rec.key, rec.attempt)
        with self.db._lock:
            if row is None:
                pr = study.plan.find(*rec.key)
                schedule = build_run(study.protocol, rec.seed)
                self.db.db["runs"].insert(
                    {
                        "session_id": self.session_id,
                        "phase_index": rec.key[0],
                        "phase_kind": pr.phase_kind,
                        "block": rec.key[1],
                        "run": rec.key[2],
                        "attempt": rec.attempt,
                        "status": rec.status,
                        "seed": rec.seed,
                        "schedule": json.dumps([asdict(c) for c in schedule.cues]),
                        "started_at": now_iso(),
                        "note": rec.note,
                    }
                )
            else:
                fields = {"status": rec.status, "note": rec.note}
                if cue_onset_errors_ms is not None:
                    fields["cue_onset_errors_ms"] = json.dumps([round(float(x), 4) for x in cue_onset_errors_ms])
                if rec.status != "bad":
                    fields["ended_at"] = now_iso()
                self.db.db["runs"].update(row["id"], fields)

    def on_phase(self, study: Study, rec: PhaseRecord) -> None:
        kind = study.protocol.phases[rec.index].kind
        with self.db._lock:
            self.db.db["phases"].upsert(
                {
                    "session_id": self.session_id,
                    "phase_index": rec.index,
                    "kind": kind,
                    "status": rec.status,
                    "reason": rec.reason,
                    "at": now_iso(),
                },
                pk=("session_id", "phase_index"),
            )

    def on_phase_reopened(self, study: Study, index: int) -> None:
        with self.db._lock:
            self.db.db.execute("delete from phases where session_id = ? and phase_index = ?", [self.session_id, index])

    # ---- extras -------------------------------------------------------------------------
    def attach(self, key, attempt, **fields) -> None:
        """Add the recording id, the quality summary... to a run attempt's row."""
        row = self.run_row(key, attempt)
        if row is not None:
            with self.db._lock:
                self.db.db["runs"].update(row["id"], fields)

    def add_note(self, text: str, kind: str = "note") -> None:
        self.db.add_events([{"session_id": self.session_id, "kind": kind, "value": text}])
