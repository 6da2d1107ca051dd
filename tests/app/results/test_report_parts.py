"""The report's three parts keep to their jobs (app/results/report/): collect reads through
app.storage.report_queries and holds no SQL, figures draws and holds no SQL, render writes and
draws nothing; the ``mi-teleop`` parser (app/cli/results_cmds.py) loads none of their heavy libraries."""

import ast
import re
import subprocess
import sys

from tests import REPO

PARTS = REPO / "app" / "results" / "report"
SQL = re.compile(
    r"\bselect\b.+\bfrom\b|\binsert\s+into\b|\bupdate\b.+\bset\b|\bdelete\s+from\b|\bpragma\b|"
    r"^\s*(begin|commit|rollback)\b",
    re.IGNORECASE | re.DOTALL,
)


def _code_strings(path) -> list[str]:
    """The module's string constants that are not docstrings."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    docs = {
        id(n.body[0].value)
        for n in ast.walk(tree)
        if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef))
        and n.body
        and isinstance(n.body[0], ast.Expr)
        and isinstance(n.body[0].value, ast.Constant)
    }
    return [
        n.value
        for n in ast.walk(tree)
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs
    ]


def _loaded_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport sys\nprint(' '.join(sorted(sys.modules)))"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    return set(out.stdout.split())


def test_no_part_of_the_report_holds_sql_or_touches_a_connection():
    for name in ("__init__.py", "collect.py", "figures.py", "render.py"):
        src = (PARTS / name).read_text(encoding="utf-8")
        sql = [s for s in _code_strings(PARTS / name) if SQL.search(s)]
        assert not sql, f"{name} has SQL: {sql}"
        assert ".execute(" not in src and "sqlite3" not in src, f"{name} talks to the database itself"
    # the queries are where the storage room keeps them (and the check above finds them there)
    queries = [s for s in _code_strings(REPO / "app" / "storage" / "report_queries.py") if SQL.search(s)]
    assert len(queries) >= 8 and any(q.strip() == "BEGIN" for q in queries)


def test_collect_and_render_draw_nothing_and_the_parser_loads_no_heavy_library():
    loaded = _loaded_after("import app.results.report.collect, app.results.report.render")
    assert "matplotlib" not in loaded and "PySide6" not in loaded
    loaded = _loaded_after("from app.cli.dispatch import build_parser\nbuild_parser()")
    assert not {"matplotlib", "PySide6", "mne", "mne_bids", "app.results.report"} & loaded
