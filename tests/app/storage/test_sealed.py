"""The storage is sealed: nothing outside app/storage touches the database's lock, its connection or
SQL. The app asks :class:`app.storage.db.Database` (and :mod:`app.storage.queries`) for what it needs,
so a change of the schema or of the locking is made in one package.

The check reads the source (AST) of every module of app/ and widgets/ outside app/storage and flags:
another object's ``_lock`` (``x._lock``; a class's own ``self._lock`` is its own business), the
sqlite-utils handle behind a Database (``db.db``, ``x.db.db``) and its tables (``x.db[...]``), any
``.execute`` / ``.executemany`` / ``.executescript`` call, ``sqlite3`` / ``sqlite_utils``, and SQL in
string literals (docstrings aside)."""

import ast
import re
from pathlib import Path

import pytest

from tests import REPO

#: modules outside app/storage that may still hold SQL, each with the reason (keep it short)

SQL_RE = re.compile(
    r"\bselect\s.{0,500}?\sfrom\s+[a-z_]+|\binsert\s+(or\s+\w+\s+)?into\b|\bupdate\s+\w+\s+set\b|\bdelete\s+from\b"
    r"|\bpragma\s+\w+|\bsqlite_master\b|\bcreate\s+(table|index)\b|\bdrop\s+table\b",
    re.IGNORECASE | re.DOTALL,
)
#: transaction statements, as SQL spells them (a button's "begin" is not one)
TXN_RE = re.compile(r"^\s*(BEGIN|COMMIT|ROLLBACK|SAVEPOINT|RELEASE)\b")


def _sql(text: str) -> bool:
    return bool(SQL_RE.search(text) or TXN_RE.search(text))


def _tail(node: ast.AST) -> str | None:
    """The last name of ``a.b.c`` (``c``), or the name itself."""
    if isinstance(node, ast.Attribute):
        return node.attr
    if isinstance(node, ast.Name):
        return node.id
    return None


def _docstrings(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def violations(source: str, name: str = "<src>") -> list[str]:
    """Every place in ``source`` that reaches into the storage, as ``name:line: what``."""
    tree = ast.parse(source, name)
    docs = _docstrings(tree)  # and the pieces of f-strings, checked whole below
    docs |= {id(v) for node in ast.walk(tree) if isinstance(node, ast.JoinedStr) for v in node.values}
    found = []

    def flag(node, what):
        found.append(f"{name}:{node.lineno}: {what}")

    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            if node.attr == "_lock" and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
                flag(node, f"another object's lock ({ast.unparse(node)})")
            elif node.attr in ("execute", "executemany", "executescript"):
                flag(node, f"runs SQL itself ({ast.unparse(node)})")
            elif node.attr in ("db", "conn") and _tail(node.value) == "db":
                flag(node, f"the database's connection ({ast.unparse(node)})")
        elif isinstance(node, ast.Subscript) and _tail(node.value) == "db":
            flag(node, f"a table of the database ({ast.unparse(node)})")
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            if any(m.split(".")[0] in ("sqlite3", "sqlite_utils") for m in mods):
                flag(node, f"imports {', '.join(mods)}")
        elif isinstance(node, ast.Name) and node.id in ("sqlite3", "sqlite_utils"):
            flag(node, f"uses {node.id}")
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            if _sql(node.value):
                flag(node, f"SQL in a string ({node.value[:60]!r})")
        elif isinstance(node, ast.JoinedStr):
            text = "".join(v.value if isinstance(v, ast.Constant) else "x" for v in node.values)
            if _sql(text):
                flag(node, f"SQL in an f-string ({text[:60]!r})")
    return found


def _modules() -> list[Path]:
    files = [p for pkg in ("app", "widgets") for p in sorted((REPO / pkg).rglob("*.py"))]
    return [p for p in files if p.relative_to(REPO).parts[:2] != ("app", "storage")]


def test_nothing_outside_storage_touches_the_database():
    mods = _modules()
    assert len(mods) > 30 and any(p.name == "study_window.py" for p in mods)
    bad = [v for p in mods for v in violations(p.read_text(encoding="utf-8"), p.relative_to(REPO).as_posix())]
    assert bad == [], (
        "reaches into the storage (add a method to app.storage.db.Database or a query to "
        "app.storage.queries instead):\n" + "\n".join(bad)
    )


def test_the_check_catches_each_way_in():
    """Each way into the storage that the app once took is flagged (the lines marked ``# in``), and
    what is not one (docstrings, a class's own lock, prose, a button named begin) is not."""
    src = '''"""A docstring may say select name from sqlite_master."""
import sqlite3  # in
from sqlite_utils import Database  # in
def f(db, acq, self, t, cols, conn):
    """Also here: update runs set x."""
    with db._lock:  # in
        db.db.execute("select * from runs where id = ?", [1])  # in
    with acq._lock:  # in
        pass
    with self._lock:
        pass
    self.live.db.db["runs"].update(1, {})  # in
    db["runs"]  # in
    conn.execute("x")  # in
    db.db.conn  # in
    f"select {cols} from sessions where id = ?"  # in
    "pragma table_info(runs)"  # in
    "BEGIN"  # in
    "insert into runs values (1)"  # in
    "update runs set status = 'x'"  # in
    sqlite3.Error  # in
    "select a finished run in the list first"
    "update the app, then try again"
    enabled = {"begin": True}
'''
    want = [i for i, line in enumerate(src.splitlines(), 1) if line.endswith("# in")]
    found = violations(src)
    assert sorted({int(v.split(":")[1]) for v in found}) == want, found
    assert len(want) == 15


def test_a_snapshot_reads_one_moment_while_another_connection_writes(tmp_path):
    from app.storage.db import Database

    db, other = Database(tmp_path / "s.sqlite"), Database(tmp_path / "s.sqlite")
    try:
        db.add_participant("P01")
        with db.snapshot():
            assert [p["code"] for p in db.participants()] == ["P01"]
            other.add_participant("P02")  # committed meanwhile (WAL: a reader does not block it)
            assert [p["code"] for p in db.participants()] == ["P01"]
        assert [p["code"] for p in db.participants()] == ["P01", "P02"]
        with pytest.raises(KeyError):
            with db.snapshot():
                raise KeyError("x")
        db.add_participant("P03")  # the snapshot ended with the error: the connection writes again
        assert [p["code"] for p in other.participants()] == ["P01", "P02", "P03"]
    finally:
        db.close()
        other.close()


def test_database_failures_have_one_wording(tmp_path):
    import sqlite3

    from app.storage.db import DatabaseError, describe_error, sqlite_failure

    p = tmp_path / "s.sqlite"
    locked = sqlite3.OperationalError("database is locked")
    assert (
        describe_error(p, locked) == f"the database {p} is locked by another program or connection (database is locked)"
    )
    err = sqlite_failure(p, sqlite3.DatabaseError("file is not a database"), writing=False)
    assert (
        isinstance(err, DatabaseError)
        and str(err) == f"{p} is not a mi-teleop database (or is damaged): file is not a database"
    )
    assert describe_error(p, sqlite3.OperationalError("database or disk is full")).startswith(
        f"the disk holding the database {p} is full"
    )
