"""The simulated study day of the ``autopilot_study`` fixture (tests/conftest.py), run in the background.

``python -m tests.autopilot_run ROOT`` runs the real application twice, ``mi-teleop study --sim
--autopilot`` offscreen: the simulated participant P01 through day 0 of demo.yaml (pre-training,
2 robot runs) and day 1 of demo-dayN.yaml (fine-tuning, 2 robot runs), into ``ROOT/data``, with each
day's stdout in ``ROOT/day{0,1}.stdout`` and ``ROOT/day{0,1}.stderr``. It ends by writing
``ROOT/result.json`` (atomically: a temporary file renamed): ``{"ok": bool, "message": str}``, where
``message`` says which day failed and how. It is a process of its own so that the test session can
start it first and run the other tests while its (mostly wall-clock: 7 s cues) 9-11 minutes pass;
the fixture waits for ``result.json``. Terminated (SIGTERM, or Ctrl-C), it stops the running day's
``mi-teleop study`` first.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DAYS = (("demo", 0, 42), ("demo-dayN", 1, 43))  # protocol, day, participant seed
DAY_TIMEOUT = 900  # seconds per day; the fixture fails with this file's message after that


def _write_result(root: Path, ok: bool, message: str) -> None:
    tmp = root / "result.json.tmp"
    tmp.write_text(json.dumps({"ok": ok, "message": message}))
    os.replace(tmp, root / "result.json")


def run(root: Path) -> bool:
    data = root / "data"
    tag = uuid.uuid4().hex[:8]
    headsets = f"UN-A{tag}.01,UN-A{tag}.02"  # unique: other test processes publish LSL streams too
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    child: list[subprocess.Popen] = []

    def stop(signum, frame):
        for p in child:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    p.kill()
        _write_result(root, False, f"the autopilot study was stopped (signal {signum})")
        sys.exit(1)

    signal.signal(signal.SIGTERM, stop)
    for protocol, day, seed in DAYS:
        cmd = [
            sys.executable,
            "-m",
            "app.cli",
            "study",
            "--protocol",
            protocol,
            "--participant",
            "P01",
            "--day",
            str(day),
            "--sim",
            "--autopilot",
            "--seed",
            str(seed),
            "--data-dir",
            str(data),
            "--headsets",
            headsets,
        ]
        out, err = root / f"day{day}.stdout", root / f"day{day}.stderr"
        with open(out, "w") as fo, open(err, "w") as fe:
            p = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=fo, stderr=fe, text=True)
            child[:] = [p]
            try:
                rc = p.wait(DAY_TIMEOUT)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                rc = f"killed after {DAY_TIMEOUT} s"
        stdout, stderr = out.read_text(), err.read_text()
        if rc != 0 or "study: done" not in stdout:
            tail = (stdout + stderr)[-4000:]  # the whole output is in ROOT/day*.stdout, day*.stderr
            _write_result(root, False, f"day {day} ({' '.join(cmd[2:])}): exit {rc}; {out}, {err} end:\n{tail}")
            return False
    _write_result(root, True, "")
    return True


if __name__ == "__main__":
    root = Path(sys.argv[1])
    try:
        sys.exit(0 if run(root) else 1)
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group: `mi-teleop study` stops on its own
        _write_result(root, False, "the autopilot study was interrupted (Ctrl-C)")
        sys.exit(1)
