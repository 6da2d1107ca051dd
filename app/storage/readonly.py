"""Reading a study database without ever writing it: every command that only reads (report,
browse, models, evaluate, replay-decisions, export-bids). None of them takes the data folder's
writer lock, so they work while a study runs, and on a read-only copy of a data folder.

:class:`app.storage.db.Database` migrates a database when it opens it, which changes the file;
a finished study must stay byte-identical when it is only looked at. :func:`connect_readonly`
opens it ``mode=ro`` with ``PRAGMA query_only``. SQLite's read-only connections to a WAL database
create ``-wal``/``-shm`` files when none are there (or write the ``-shm``), and the last one to close
deletes them, so a WAL database that no app has open (no live writer holds the data folder, see
:func:`app.storage.lock.writer_active`, and its ``-wal`` is missing or empty) is opened
``immutable=1``: the file is the whole database and nothing is created or removed. With a live
writer or a non-empty ``-wal`` it is read through that WAL, so a session in progress
shows its latest committed rows; if that open fails (a ``-wal`` without its ``-shm`` in a folder we
may not write), the file is read as it is. :func:`open_readonly` wraps such a connection in the
:class:`~app.storage.db.Database` queries (one set of queries for reading and writing), after
checking the schema version: a newer one is refused, an older one is read when it has what the
command needs and otherwise gets a message that says how to update it. :func:`reading` is one
such look that ends with its ``with`` block (the study browser opens one per query, so it follows a
session that goes on); :func:`open_current` reads an older schema from a migrated copy elsewhere.

What cannot be read is said as it is: a permission problem as "cannot read X: permission
denied", a file that is not SQLite or is damaged as such (:func:`app.storage.db.sqlite_failure`).
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
import urllib.parse
from pathlib import Path

from app.storage.db import SCHEMA_VERSION, Database, DatabaseError, SchemaTooNewError, sqlite_failure
from app.storage.lock import writer_active


def _uri(db_path: Path, immutable: bool) -> str:
    return f"file:{urllib.parse.quote(str(db_path.resolve()))}?mode=ro" + ("&immutable=1" if immutable else "")


def _open(uri: str) -> sqlite3.Connection:
    conn = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=10, check_same_thread=False)
    try:
        conn.row_factory = sqlite3.Row
        conn.execute("PRAGMA query_only=ON")
        conn.execute("select count(*) from sqlite_master").fetchone()
    except BaseException:
        conn.close()
        raise
    return conn


def _size(path: Path) -> int | None:
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return None


def connect_readonly(db_path: str | Path) -> sqlite3.Connection:
    """A read-only connection (see the module docstring); DatabaseError with a clear message for
    a missing file, one that cannot be read, one that is not SQLite, or one that cannot be opened."""
    db_path = Path(db_path)
    try:
        if not db_path.is_file():
            raise DatabaseError(
                f"no study database at {db_path}: is {db_path.parent} the study's data folder (--data-dir)?"
            )
        with open(db_path, "rb") as f:
            header = f.read(100)
        wal, shm = (_size(db_path.with_name(db_path.name + s)) for s in ("-wal", "-shm"))
    except PermissionError:
        raise DatabaseError(f"cannot read {db_path}: permission denied") from None
    except OSError as e:
        raise DatabaseError(f"cannot read {db_path}: {e.strerror or e}") from None
    if not header.startswith(b"SQLite format 3\x00"):
        raise DatabaseError(f"{db_path} is not a mi-teleop database (not an SQLite file)")
    # an empty WAL and no writer: the file is the whole database. Read through the WAL instead
    # and the closing read-only connection, the last one, would delete the -wal and -shm files
    immutable = len(header) >= 20 and header[18] == 2 and not wal and not writer_active(db_path.parent)
    try:
        try:
            return _open(_uri(db_path, immutable))
        except sqlite3.OperationalError:
            if immutable:
                raise
            return _open(_uri(db_path, True))
    except sqlite3.Error as e:
        raise sqlite_failure(db_path, e, writing=False) from e


def open_readonly(db_path: str | Path, what: str = "read it", needs: int = 1) -> Database:
    """The study database as a :class:`~app.storage.db.Database` that only reads (its writes fail):
    never migrated, no lock taken, nothing created. ``needs``: the oldest schema version that has
    what the caller reads (older ones get :func:`schema_version`'s message how to update)."""
    conn = connect_readonly(db_path)
    try:
        schema_version(conn, db_path, what, needs=needs)
    except sqlite3.Error as e:
        conn.close()
        raise sqlite_failure(db_path, e, writing=False) from e
    except BaseException:
        conn.close()
        raise
    conn.row_factory = None  # sqlite-utils builds its own rows
    return Database.over_connection(db_path, conn)


@contextlib.contextmanager
def reading(db_path: str | Path):
    """One read-only look at the database (a :class:`~app.storage.db.Database` over
    :func:`connect_readonly`, its schema not checked: see :func:`checked_version`), closed at the
    end of the ``with`` block. An SQLite error inside it becomes a :class:`DatabaseError` that
    says what went wrong (:func:`app.storage.db.sqlite_failure`)."""
    conn = connect_readonly(db_path)
    try:
        conn.row_factory = None
        yield Database.over_connection(db_path, conn)
    except sqlite3.Error as e:
        raise sqlite_failure(db_path, e, writing=False) from e
    finally:
        conn.close()


def checked_version(db: Database, what: str = "read it", needs: int = 0) -> int:
    """:func:`schema_version` of a database that :func:`reading` opened."""
    return schema_version(db.db.conn, db.path, what, needs=needs)


def open_current(db_path: str | Path, tmp: str | Path, what: str = "read it") -> Database:
    """The database at this app's schema, read-only: :func:`open_readonly` when it has that
    schema; one of an older schema is copied into the folder ``tmp`` (outside the data folder:
    the study's own file is never changed) and the copy migrated."""
    db_path, tmp = Path(db_path), Path(tmp)
    db = open_readonly(db_path, what)  # DatabaseError: unreadable, damaged, foreign, newer
    if db.schema_version() >= SCHEMA_VERSION:
        return db
    db.close()
    copy = tmp / db_path.name
    try:
        with contextlib.closing(connect_readonly(db_path)) as src, contextlib.closing(sqlite3.connect(copy)) as dst:
            src.backup(dst)  # a consistent copy, also of what is still in the -wal
    except sqlite3.Error as e:
        raise sqlite_failure(db_path, e, writing=False) from None
    try:
        return Database(copy)  # runs the missing migrations on the copy
    except DatabaseError as e:
        raise DatabaseError(str(e).replace(str(copy), str(db_path))) from None


def json_field(text, default):
    """A JSON column's value, or ``default`` when it is empty or unreadable (a report or a
    browser shows what it can of an old or damaged row instead of failing)."""
    if not text:
        return default
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return default


def schema_version(conn: sqlite3.Connection, db_path: str | Path, what: str = "read it", needs: int = 0) -> int:
    """The database's schema version; DatabaseError when it has none or one older than ``needs``
    (it says to open it once with the app), SchemaTooNewError when a newer app wrote it (``what``
    says what the update would allow, e.g. "make the report")."""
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
            f"versions up to {SCHEMA_VERSION}. Update the app to {what}; the file was not changed."
        )
    if version < needs:
        raise DatabaseError(
            f"{db_path} has schema version {version}, from an older mi-teleop (this needs schema {needs}); "
            f"it is only read here, never changed: open it once with the app (mi-teleop gui or study; on a copy "
            f"if you prefer) to update it, then {what}."
        )
    return version
