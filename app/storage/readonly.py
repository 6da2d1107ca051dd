"""Reading a study database without ever writing it (the report, the study browser).

:class:`app.storage.db.Database` migrates a database when it opens it, which changes the file;
a finished study must stay byte-identical when it is only looked at. :func:`connect_readonly`
opens it ``mode=ro`` with ``PRAGMA query_only``. SQLite's read-only connections to a WAL database
create ``-wal``/``-shm`` files when none are there (or write the ``-shm``), so a WAL database
whose ``-wal`` is missing or empty (no app has it open, or one has only just opened it) is
opened ``immutable=1``: the file is the whole database and nothing is created. With a non-empty
``-wal`` (an app is writing it) it is read through that WAL, so a session in progress shows its
latest committed rows; if that open fails (a ``-wal`` without its ``-shm`` in a folder we may not
write), the file is read as it is.
"""
from __future__ import annotations

import json
import sqlite3
import urllib.parse
from pathlib import Path

from .db import SCHEMA_VERSION, DatabaseError, SchemaTooNewError


def _uri(db_path: Path, immutable: bool) -> str:
    return f"file:{urllib.parse.quote(str(db_path.resolve()))}?mode=ro" + ("&immutable=1" if immutable else "")


def _open(uri: str) -> sqlite3.Connection:
    conn = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=10)
    try:
        conn.row_factory = sqlite3.Row
        conn.execute("PRAGMA query_only=ON")
        conn.execute("select count(*) from sqlite_master").fetchone()
    except BaseException:
        conn.close()
        raise
    return conn


def connect_readonly(db_path: str | Path) -> sqlite3.Connection:
    """A read-only connection (see the module docstring); DatabaseError with a clear message for
    a missing file, a file that is not SQLite, or one that cannot be opened."""
    db_path = Path(db_path)
    if not db_path.is_file():
        raise DatabaseError(f"no study database at {db_path}: is {db_path.parent} the study's data folder (--data-dir)?")
    with open(db_path, "rb") as f:
        header = f.read(100)
    if not header.startswith(b"SQLite format 3\x00"):
        raise DatabaseError(f"{db_path} is not a mi-teleop database (not an SQLite file)")
    wal = db_path.with_name(db_path.name + "-wal")
    immutable = len(header) >= 20 and header[18] == 2 and (not wal.exists() or wal.stat().st_size == 0)
    try:
        try:
            return _open(_uri(db_path, immutable))
        except sqlite3.OperationalError:
            if immutable:
                raise
            return _open(_uri(db_path, True))
    except sqlite3.Error as e:
        raise DatabaseError(f"cannot open {db_path} read-only: {e}") from e


def json_field(text, default):
    """A JSON column's value, or ``default`` when it is empty or unreadable (a report or a
    browser shows what it can of an old or damaged row instead of failing)."""
    if not text:
        return default
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return default


def schema_version(conn: sqlite3.Connection, db_path: str | Path, what: str = "read it") -> int:
    """The database's schema version; DatabaseError when it has none, SchemaTooNewError when a
    newer app wrote it (``what`` says what the update would allow, e.g. "make the report")."""
    tables = {r[0] for r in conn.execute("select name from sqlite_master where type = 'table'")}
    if "meta" not in tables:
        raise DatabaseError(f"{db_path} is not a mi-teleop database (it has no schema version)")
    row = conn.execute("select value from meta where key = 'schema_version'").fetchone()
    try:
        version = int(row[0]) if row else 0
    except (TypeError, ValueError):
        raise DatabaseError(f"{db_path} has an unreadable schema version {row[0]!r}") from None
    if version > SCHEMA_VERSION:
        raise SchemaTooNewError(
            f"{db_path} has schema version {version}, written by a newer mi-teleop; this app reads schema "
            f"versions up to {SCHEMA_VERSION}. Update the app to {what}; the file was not changed.")
    return version
