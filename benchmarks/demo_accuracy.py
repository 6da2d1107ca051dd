"""The demo's robot-control accuracy: ``mi-teleop demo --autopilot`` (offscreen) on a few seeds.

    python benchmarks/demo_accuracy.py [--seeds 0 1 2] [--json FILE]

Each seed is one whole demo day (protocols/demo.yaml, about 5-6 minutes of wall-clock cues): the
simulated participant of that seed (skill 0.8, the default; seed 0 is the default participant of
``mi-teleop demo``), its 2 short calibration runs, the fine-tuning of the shipped demo group model
(resources/demo_group_model.pt), then 2 robot runs. It prints every robot run's accuracy (chance:
25 %), the mean per seed and over all runs, and the validation accuracy of the day's model.
``--no-group`` runs the old path instead (the shipped model hidden: pre-training from scratch,
30 epochs), for the comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RUN_RE = re.compile(r"robot run (\d+)\.(\d+): robot-control accuracy ([\d.]+)%")
VAL_RE = re.compile(r"study: model \d+ \((\w+), \d+ windows\): validation accuracy ([\d.]+)%")


def run_demo(seed: int, data: Path, *, group: bool = True, model: Path | None = None, timeout: float = 1200) -> dict:
    tag = uuid.uuid4().hex[:8]
    cmd = [sys.executable, "-m", "app.cli", "demo", "--autopilot", "--seed", str(seed), "--data-dir", str(data)]
    cmd += ["--headsets", f"UN-B{tag}.01,UN-B{tag}.02"]  # unique: other processes may publish LSL streams
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    if not group:
        env["MI_TELEOP_DEMO_MODEL"] = str(data / "no-such-model.pt")
    elif model is not None:
        env["MI_TELEOP_DEMO_MODEL"] = str(model)
    res = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    runs = [float(m.group(3)) / 100 for m in RUN_RE.finditer(res.stdout)]
    val = VAL_RE.search(res.stdout)
    skipped = []
    if (data / "mi-teleop.sqlite").exists():  # why a phase did not run (read-only)
        import sqlite3

        con = sqlite3.connect(f"file:{data / 'mi-teleop.sqlite'}?mode=ro", uri=True)
        skipped = [f"{k}: {r}" for k, st, r in con.execute("select kind, status, reason from phases") if st != "done"]
        con.close()
    return {
        "seed": seed,
        "ok": res.returncode == 0 and "study: done" in res.stdout,
        "robot_runs": runs,
        "mean": statistics.fmean(runs) if runs else None,
        "model_kind": val.group(1) if val else None,
        "validation": float(val.group(2)) / 100 if val else None,
        "skipped": skipped,
        "tail": (res.stdout + res.stderr)[-1500:] if res.returncode else "",
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--no-group", action="store_true", help="the old demo: pre-training from scratch")
    p.add_argument("--model", type=Path, default=None, help="another demo group model (its .json beside it)")
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    out = []
    with tempfile.TemporaryDirectory(prefix="demo-acc-") as tmp:
        for seed in a.seeds:
            r = run_demo(seed, Path(tmp) / f"seed{seed}", group=not a.no_group, model=a.model)
            out.append(r)
            runs = ", ".join(f"{x:.1%}" for x in r["robot_runs"]) or "none"
            val = "—" if r["validation"] is None else f"{r['validation']:.1%}"
            print(
                f"seed {seed}: robot runs {runs}; mean {r['mean']:.1%}" if r["mean"] is not None else f"seed {seed}: —",
                f"(model {r['model_kind']}, validation {val})"
                + "".join(f"; {x}" for x in r["skipped"])
                + ("" if r["ok"] else " FAILED\n" + r["tail"]),
                flush=True,
            )
    runs = [x for r in out for x in r["robot_runs"]]
    means = [r["mean"] for r in out if r["mean"] is not None]
    if runs:
        sd = statistics.pstdev(means) if len(means) > 1 else 0.0
        print(f"all {len(runs)} robot runs: mean {statistics.fmean(runs):.1%}; seed-to-seed sd of the means {sd:.1%}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0 if out and all(r["ok"] for r in out) else 1


if __name__ == "__main__":
    sys.exit(main())
