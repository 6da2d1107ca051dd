"""Cue onset timing over a whole autopilot study day (issue 13), read back from the study database.

Budget: over a whole day (every phase, the camera, decoding, the training phase) cue onset error
p95 <= 2 ms and none later than one 60 Hz frame (16.7 ms). The real CLI runs the day,
``mi-teleop study --protocol demo --participant P01 --day 0 --sim --autopilot`` (and with
``--days 0,1`` day 1 of demo-dayN, which fine-tunes), offscreen, in a fresh data folder; then the
report's own reading (:func:`app.results.report.collect_study`) gives each run's stored onset
errors (marker LSL time - scheduled onset). Side by side in one run: the same day(s) with the
controller as before the fixes: its spin on ``pylsl.local_clock`` (``MI_TELEOP_CUE_SPIN=lsl``) and
no quiet window before cues (``MI_TELEOP_CUE_QUIET=0``), both read by the controller for benchmarks
only. Each variant's ten latest cues are listed with what the
study's log says about them (how early the cue timer fired).

    python benchmarks/day_timing.py [--days 0|0,1] [--variants fix,baseline] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import _common  # noqa: F401
import numpy as np

from app.results.report import collect_study

REPO = Path(__file__).resolve().parents[1]
FRAME_MS = 1000.0 / 60.0
DAYS = {0: ("demo", 42), 1: ("demo-dayN", 43)}
VARIANTS = {
    "fix": {"MI_TELEOP_CUE_SPIN": "perf", "MI_TELEOP_CUE_QUIET": "1"},
    "baseline": {"MI_TELEOP_CUE_SPIN": "lsl", "MI_TELEOP_CUE_QUIET": "0"},
}
LOG_RE = re.compile(
    r"cue (\d+) of run \((\d+), (\d+), (\d+)\): onset error (-?[\d.]+) ms \(the timer fired (-?[\d.]+) ms"
)


def stats(errors) -> dict:
    a = np.asarray(list(errors), float)
    if not a.size:
        return {"n": 0}
    return {
        "n": int(a.size),
        "median": round(float(np.median(a)), 3),
        "p95": round(float(np.percentile(a, 95)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "max": round(float(a.max()), 3),
        "n_over_frame": int((a > FRAME_MS).sum()),
    }


def run_days(days: list[int], variant: dict, data: Path) -> dict:
    tag = uuid.uuid4().hex[:8]
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", **variant)
    spin = variant["MI_TELEOP_CUE_SPIN"]
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    logs, walls, tails = [], {}, {}
    for day in days:
        protocol, seed = DAYS[day]
        argv = [sys.executable, "-m", "app.cli", "-v", "study", "--protocol", protocol, "--participant", "P01"]
        argv += ["--day", str(day), "--sim", "--autopilot", "--seed", str(seed), "--data-dir", str(data)]
        argv += ["--headsets", f"UN-D{tag}.01,UN-D{tag}.02"]
        t = time.monotonic()
        res = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=1800)
        walls[day] = round(time.monotonic() - t, 1)
        if res.returncode != 0 or "study: done" not in res.stdout:
            raise SystemExit(
                f"day {day} ({spin}) failed, rc {res.returncode}:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
            )
        logs.append((day, res.stderr))
        tails[day] = res.stdout.splitlines()[-15:]  # what the study said at its end (skipped phases, ...)
    fired = {}  # (day, run key, cue) -> ms the timer fired before the onset
    for day, text in logs:
        for m in LOG_RE.finditer(text):
            key = (day, tuple(int(m.group(i)) for i in (2, 3, 4)), int(m.group(1)))
            fired[key] = float(m.group(6))
    results = collect_study(data)
    runs, cues = [], []
    for t in results.timing:
        key = (t.phase_index, t.block, t.run)
        runs.append(
            {"day": t.day_index, "phase": t.phase_kind, "run": list(key), "status": t.status, **stats(t.errors_ms)}
        )
        for i, e in enumerate(t.errors_ms):
            cues.append(
                {
                    "day": t.day_index,
                    "phase": t.phase_kind,
                    "run": list(key),
                    "cue": i + 1,
                    "error_ms": round(e, 3),
                    "timer_fired_ms_before": fired.get((t.day_index, key, i + 1)),
                }
            )
    phases = {}
    for c in cues:
        phases.setdefault(f"day{c['day']} {c['phase']}", []).append(c["error_ms"])
    return {
        "cue_onset_error_ms": stats(c["error_ms"] for c in cues),
        "per_phase": {k: stats(v) for k, v in phases.items()},
        "runs": runs,
        "latest_cues": sorted(cues, key=lambda c: -c["error_ms"])[:10],
        "day_wall_s": walls,
        "study_output_tail": tails,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", default="0", help="0 or 0,1 (day 1 needs day 0's model: it runs after it)")
    ap.add_argument(
        "--variants",
        default="fix,baseline",
        help="fix (the controller as it is), baseline (spin on pylsl, redraws up to the cue)",
    )
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    days = [int(d) for d in args.days.split(",")]
    if days[0] != 0 or any(d not in DAYS for d in days):
        raise SystemExit(f"--days {args.days!r}: use 0 or 0,1")
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in names if v not in VARIANTS]
    if bad or not names:
        raise SystemExit(f"--variants {args.variants!r}: use fix, baseline or both")
    out = {
        "days": days,
        "loadavg_before": Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() else None,
    }
    for name in names:
        with tempfile.TemporaryDirectory() as d:
            res = run_days(days, VARIANTS[name], Path(d) / "data")
        res["loadavg_after"] = Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() else None
        out[name] = res
        s = res["cue_onset_error_ms"]
        print(
            f"{name:8s} n={s['n']} median {s['median']:.3f} ms p95 {s['p95']:.3f} ms p99 {s['p99']:.3f} ms "
            f"max {s['max']:.3f} ms, {s['n_over_frame']} over a frame; load {res['loadavg_after']}"
        )
        for ph, st in res["per_phase"].items():
            print(f"    {ph:22s} n={st['n']:3d} p95 {st['p95']:7.3f} ms max {st['max']:7.3f} ms")
        for c in res["latest_cues"][:5]:
            print(
                f"    latest: day {c['day']} {c['phase']} run {c['run']} cue {c['cue']}: {c['error_ms']:.2f} ms "
                f"(timer fired {c['timer_fired_ms_before']} ms before)"
            )
    out["cue_onset_error_ms"] = out[names[0]]["cue_onset_error_ms"]
    if {"fix", "baseline"} <= set(out):
        f, b = out["fix"]["cue_onset_error_ms"], out["baseline"]["cue_onset_error_ms"]
        out["ratio_baseline_over_fix"] = {k: round(b[k] / f[k], 2) if f[k] else None for k in ("p95", "max")}
        print(
            f"baseline / fix: p95 x{out['ratio_baseline_over_fix']['p95']}, "
            f"max x{out['ratio_baseline_over_fix']['max']}"
        )
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
