"""The queries ``mi-teleop report`` reads the study with (:mod:`app.results.report.collect` has no SQL).

:func:`snapshot` opens the database read-only (:func:`app.storage.readonly.connect_readonly`: never
migrated, no lock, nothing created) and reads inside one transaction (``BEGIN`` … ``COMMIT``), so
the report is one consistent snapshot even while a study writes; it checks the schema version first
(the report needs the robot-run decisions of schema 5; an older database gets the message to open it
once with the app; a schema-5 database is read without the stimulus timing of schema 6). Every other
function takes that connection and returns plain dicts
(one per row) or plain values.
"""

from __future__ import annotations

import contextlib
import sqlite3
from collections.abc import Iterable, Iterator
from pathlib import Path

from app.storage.db import sqlite_failure
from app.storage.readonly import connect_readonly, schema_version

#: the oldest schema the report reads (robot-run decisions)
DECISIONS_SCHEMA = 5
#: the schema that stores each run's cue onset errors (``runs.cue_onset_errors_ms``)
CUE_TIMING_SCHEMA = 6


def _rows(conn: sqlite3.Connection, sql: str, args=()) -> list[dict]:
    return [dict(r) for r in conn.execute(sql, list(args))]


@contextlib.contextmanager
def snapshot(db_path: Path) -> Iterator[tuple[sqlite3.Connection, int]]:
    """``(connection, schema version)`` of the database at ``db_path``, read-only and inside one
    read transaction. An SQLite error while reading becomes :func:`app.storage.db.sqlite_failure`'s
    DatabaseError; a newer schema raises SchemaTooNewError, an older one or a foreign file DatabaseError."""
    conn = connect_readonly(db_path)
    try:
        conn.execute("BEGIN")  # one snapshot, even while an app writes
        version = schema_version(conn, db_path, "make the report", needs=DECISIONS_SCHEMA)
        yield conn, version
        conn.execute("COMMIT")
    except sqlite3.Error as e:
        raise sqlite_failure(db_path, e, writing=False) from e
    finally:
        conn.close()


def participant_codes(conn: sqlite3.Connection) -> list[str]:
    """Every participant code of the study, sorted: those with sessions and those registered."""
    return sorted(
        {r["participant"] for r in _rows(conn, "select participant from sessions")}
        | {r["code"] for r in _rows(conn, "select code from participants")}
    )


def models(conn: sqlite3.Connection) -> dict[int, dict]:
    """model id -> its row (all columns), in id order."""
    return {r["id"]: r for r in _rows(conn, "select * from models order by id")}


def recordings(conn: sqlite3.Connection) -> dict[int, dict]:
    """recording id -> ``id, path, status, n_samples, sfreq``."""
    return {r["id"]: r for r in _rows(conn, "select id, path, status, n_samples, sfreq from recordings")}


def sessions_of(conn: sqlite3.Connection, code: str) -> list[dict]:
    """The participant's sessions (all columns), by day, then id."""
    return _rows(conn, "select * from sessions where participant = ? order by day_index, id", [code])


def robot_runs(conn: sqlite3.Connection, session_id: int) -> list[dict]:
    """The session's robot runs of any status (all columns), in run order."""
    return _rows(
        conn,
        "select * from runs where session_id = ? and phase_kind = 'robot' "
        "order by phase_index, block, run, attempt, id",
        [session_id],
    )


def first_cue_samples(conn: sqlite3.Connection, recording_ids: Iterable) -> dict[int, int]:
    """recording id -> the sample index of its first ``cue/`` marker (not ``cue/end``)."""
    ids = [int(i) for i in recording_ids if i is not None]
    if not ids:
        return {}
    q = ",".join("?" * len(ids))
    rows = conn.execute(
        f"select recording_id, min(sample_index) from events where recording_id in ({q}) and kind = 'marker' "
        "and value like 'cue/%' and value != 'cue/end' group by recording_id",
        ids,
    ).fetchall()
    return {int(r[0]): int(r[1]) for r in rows if r[1] is not None}


def decisions(conn: sqlite3.Connection, run_id: int) -> list[dict]:
    """The run's decisions (``k, rec_end_sample, cued, scored, cls``), by window."""
    return _rows(
        conn, "select k, rec_end_sample, cued, scored, cls from decisions where run_id = ? order by k, id", [run_id]
    )


def calibration_runs(conn: sqlite3.Connection, session_ids: list[int]) -> list[dict]:
    """The complete calibration and validation runs of these sessions (all columns), in study order."""
    q = ",".join("?" * len(session_ids))
    return _rows(
        conn,
        f"select * from runs where session_id in ({q}) and status = 'complete' and phase_kind in "
        "('calibration', 'validation') order by session_id, phase_index, block, run",
        session_ids,
    )


def cue_timing_runs(conn: sqlite3.Connection, session_ids: list[int], version: int) -> list[dict]:
    """The runs of these sessions with stored cue onset errors (``id, session_id, phase_index,
    phase_kind, block, run, attempt, status, cue_onset_errors_ms``), in study order; none before
    schema :data:`CUE_TIMING_SCHEMA`."""
    if version < CUE_TIMING_SCHEMA or not session_ids:
        return []
    q = ",".join("?" * len(session_ids))
    return _rows(
        conn,
        "select id, session_id, phase_index, phase_kind, block, run, attempt, status, cue_onset_errors_ms "
        f"from runs where session_id in ({q}) and cue_onset_errors_ms is not null "
        "order by session_id, phase_index, block, run, attempt, id",
        session_ids,
    )
