"""drivers/priority.py in real processes: the decoder process's raise where the OS allows it, a
refusal that changes nothing and says why, and priorities only ever moved the asked way."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.priority import DECODER_NICE, TRAINING_NICE

REPO = Path(__file__).resolve().parents[2]

POSIX = pytest.mark.skipif(sys.platform == "win32", reason="nice values are POSIX; Windows uses priority classes")

SCRIPT = r"""
import json, logging, os, sys
sys.path.insert(0, sys.argv[1])
records = []
logging.basicConfig(level=logging.INFO, handlers=[logging.Handler()])
logging.getLogger().handlers[0].emit = records.append
start, unprivileged, fn, arg = int(sys.argv[2]), sys.argv[3] == "1", sys.argv[4], int(sys.argv[5])
if start:
    os.setpriority(os.PRIO_PROCESS, 0, start)
if unprivileged and os.geteuid() == 0:
    os.setuid(65534)  # nobody: no right to a negative nice
from drivers import priority
ok = getattr(priority, fn)(arg)
print(json.dumps({"ok": ok, "nice": os.getpriority(os.PRIO_PROCESS, 0), "log": [r.getMessage() for r in records]}))
"""


def run(fn: str, arg: int, start: int = 0, unprivileged: bool = False) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(REPO), str(start), "1" if unprivileged else "0", fn, str(arg)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr  # never raises
    return json.loads(out.stdout)


def may_raise() -> bool:
    """Whether this user may give a process a negative nice (root or CAP_SYS_NICE, or RLIMIT_NICE)."""
    probe = subprocess.run(
        [sys.executable, "-c", "import os; os.setpriority(os.PRIO_PROCESS, 0, -1)"], capture_output=True, timeout=60
    )
    return probe.returncode == 0


@POSIX
def test_the_decoder_process_priority_is_raised_where_the_user_may():
    r = run("raise_process_priority", DECODER_NICE)
    if may_raise():
        assert r == {"ok": True, "nice": DECODER_NICE, "log": []}
    else:  # the refusal: as in the next test
        assert r["ok"] is False and r["nice"] == 0


@POSIX
def test_a_refused_raise_changes_nothing_and_names_the_right_it_needs():
    r = run("raise_process_priority", DECODER_NICE, unprivileged=True)
    assert r["ok"] is False
    assert r["nice"] == 0
    assert any("stays at normal priority" in m and "CAP_SYS_NICE" in m for m in r["log"]), r["log"]


@POSIX
def test_priorities_only_move_the_asked_way():
    # a process already lower than the training's stays there; one already higher is not lowered
    assert run("lower_process_priority", TRAINING_NICE, start=15) == {"ok": True, "nice": 15, "log": []}
    assert run("raise_process_priority", 5, start=3)["nice"] == 3
    assert run("lower_process_priority", TRAINING_NICE)["nice"] == TRAINING_NICE
