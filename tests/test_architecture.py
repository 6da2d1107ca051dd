"""The architecture as a checked contract: drivers/, decoder/ and protocols/ never import Qt, so they run
and test headless; the packages import one way (app > widgets > decoder > drivers > protocols |
resources); no two modules import each other; the code passes ruff (lint and format)."""

import shutil
import subprocess
import sys
from pathlib import Path

from tests import REPO


def test_import_linter_contracts_are_kept():
    res = subprocess.run(
        [sys.executable, "-c", "from importlinter.cli import lint_imports_command; lint_imports_command()"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0 and "3 kept, 0 broken" in res.stdout, res.stdout + res.stderr


def _ruff(*args):
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    assert ruff, "ruff is not installed: pip install -e '.[test]'"
    return subprocess.run([ruff, *args], cwd=REPO, capture_output=True, text=True)


def test_ruff_lint_is_clean():
    res = _ruff("check", "--no-cache", ".")
    assert res.returncode == 0, res.stdout + res.stderr


def test_ruff_format_is_kept():
    res = _ruff("format", "--no-cache", "--check", ".")
    assert res.returncode == 0, res.stdout + res.stderr


def test_pure_packages_import_without_loading_qt():
    mods = sorted(
        ".".join(p.relative_to(REPO).with_suffix("").parts)
        for pkg in ("drivers", "decoder", "protocols")
        for p in (REPO / pkg).rglob("*.py")
        if p.name not in ("__init__.py", "__main__.py")  # __main__ runs its command
    )
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('PySide6', 'pyqtgraph', 'widgets', 'app')]\n"
        "print(bad); sys.exit(1 if bad else 0)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert len(mods) >= 8
