"""The read-only result queries the app needs beyond one table's rows: joins across the study's
tables for training, the study window's accuracy curve, the BIDS export and the study browser.

Each function takes a :class:`~app.storage.db.Database` (a writer's, or a read-only one from
:mod:`app.storage.readonly`) and returns plain dicts, one per row, in a stated order. They hold the
SQL so that nothing outside ``app/storage`` does (see :mod:`app.storage.db`). Column lists that a
caller passes (the browser reads older schemas too) are the caller's own constants, never user input.
"""

from __future__ import annotations

from collections.abc import Iterable

from app.storage.db import Database


# ---- training (app.training.job) ------------------------------------------------------------
def done_runs(
    db: Database,
    participant: str,
    *,
    day_index: int | None = None,
    phase_kind: str = "calibration",
    session_id: int | None = None,
) -> list[dict]:
    """Complete runs of one participant and phase kind (optionally of one day or session), in study
    order: ``run_id``, ``session_id``, ``phase_index``, ``phase_kind``, ``block``, ``run``, ``attempt``,
    ``recording_id``, ``day_index``, ``participant``, ``path`` and ``sha256`` (of the recording)."""
    sql = (
        "select runs.id as run_id, runs.session_id, runs.phase_index, runs.phase_kind, runs.block, "
        "runs.run, runs.attempt, runs.recording_id, sessions.day_index, sessions.participant, "
        "recordings.path as path, recordings.sha256 as sha256 "
        "from runs join sessions on runs.session_id = sessions.id "
        "left join recordings on runs.recording_id = recordings.id "
        "where sessions.participant = ? and runs.phase_kind = ? and runs.status = 'complete'"
    )
    args: list = [participant, phase_kind]
    if day_index is not None:
        sql += " and sessions.day_index = ?"
        args.append(int(day_index))
    if session_id is not None:
        sql += " and runs.session_id = ?"
        args.append(int(session_id))
    sql += " order by runs.session_id, runs.phase_index, runs.block, runs.run, runs.attempt"
    return db._rows(sql, args)


# ---- the study window (app.windows.study_window) --------------------------------------------
def robot_accuracies(db: Database, participant: str) -> list[dict]:
    """Every complete robot run of the participant, of every day: ``day_index``, ``phase_index``,
    ``block``, ``run``, ``robot_accuracy`` (0-1 or None), in order (day, block, run, attempt)."""
    return db._rows(
        "select s.day_index, r.phase_index, r.block, r.run, r.robot_accuracy from runs r "
        "join sessions s on r.session_id = s.id where s.participant = ? and r.phase_kind = 'robot' "
        "and r.status = 'complete' order by s.day_index, r.block, r.run, r.attempt",
        [participant],
    )


# ---- the BIDS export (app.results.bids_export) ----------------------------------------------
def sessions_by_day(db: Database) -> list[dict]:
    """Every session row, in order (day, start, id)."""
    return db._rows("select * from sessions order by day_index, started_at, id")


def runs_with_recordings(db: Database, session_id: int) -> list[dict]:
    """The session's run rows in id order, each with its recording's ``rec_path``, ``rec_status``,
    ``rec_sha256`` and ``rec_message`` (None without one)."""
    return db._rows(
        "select r.*, rec.path as rec_path, rec.status as rec_status, rec.sha256 as rec_sha256, "
        "rec.message as rec_message from runs r left join recordings rec on rec.id = r.recording_id "
        "where r.session_id = ? order by r.id",
        [session_id],
    )


def quality_checks(db: Database, recording_id: int) -> list[dict]:
    """The signal checks linked to the recording (``channel``, ``verdict``, ``peak_uv``, ``rms_uv``,
    ``accepted``, ``checked_at``), in order (check time, id)."""
    return db._rows(
        "select channel, verdict, peak_uv, rms_uv, accepted, checked_at from quality_checks "
        "where recording_id = ? order by checked_at, id",
        [recording_id],
    )


# ---- the study browser (app.results.browser_model), which reads older schemas too -----------
def tables(db: Database) -> set[str]:
    """The names of the database's tables."""
    return {r["name"] for r in db._rows("select name from sqlite_master where type = 'table'")}


def columns(db: Database, table: str) -> set[str]:
    """The column names of ``table`` (one of :func:`tables`)."""
    return {r["name"] for r in db._rows(f"pragma table_info({table})")}


def participant_rows(db: Database) -> list[dict]:
    """``code``, ``created_at`` of every participant, by code."""
    return db._rows("select code, created_at from participants order by code")


def session_rows(db: Database, cols: Iterable[str], participant: str | None = None) -> list[dict]:
    """Columns ``cols`` of the sessions (of one participant), in order (participant, day, id)."""
    where, args = ("where participant = ?", [participant]) if participant is not None else ("", [])
    return db._rows(f"select {', '.join(cols)} from sessions {where} order by participant, day_index, id", args)


def run_rows(db: Database, session_id: int, cols: Iterable[str]) -> list[dict]:
    """Columns ``cols`` of the session's runs with their recording's ``recording_path``,
    ``recording_status``, ``n_samples``, ``sfreq``, ``n_gaps``, in order (phase, block, run, attempt, id)."""
    picked = ", ".join(f"r.{c}" for c in cols)
    return db._rows(
        f"select {picked}, rec.path as recording_path, rec.status as recording_status, rec.n_samples, rec.sfreq, "
        "rec.n_gaps from runs r left join recordings rec on rec.id = r.recording_id "
        "where r.session_id = ? order by r.phase_index, r.block, r.run, r.attempt, r.id",
        [session_id],
    )


def model_rows(db: Database) -> list[dict]:
    """Every ``models`` row as stored (its JSON columns as text), by id."""
    return db._rows("select * from models order by id")


def note_rows(db: Database, session_id: int, leave_out: Iterable[str] = ()) -> list[dict]:
    """``kind``, ``value``, ``wall_time`` of the session's events whose kind is not in ``leave_out``,
    in time order."""
    leave_out = list(leave_out)
    marks = ", ".join("?" * len(leave_out))
    return db._rows(
        f"select kind, value, wall_time from events where session_id = ? and kind not in ({marks}) "
        "order by wall_time, id",
        [session_id, *leave_out],
    )
