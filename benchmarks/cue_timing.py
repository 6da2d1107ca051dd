"""Cue marker timing against the scheduled onsets, while the researcher window draws the scope.

Budget (issue 3): jitter p99 under 2 ms. The real study window and controller run a practice
phase of short cues (0.5 s, 60 cues a run) on the in-process simulated participant, with the
scope redrawn at 60 frames/s and the participant screen showing the simulated camera (the session
built by :func:`app.session.builder.build_session`). Each cue's marker timestamp (the moment it was
drawn) is compared with its scheduled onset. Side by side in one run: the same with the
controller's lead-and-spin switched off (a plain precise QTimer).

    QT_QPA_PLATFORM=offscreen python benchmarks/cue_timing.py [--runs 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import tempfile
import uuid
from pathlib import Path

import _common
import numpy as np
from PySide6 import QtCore, QtWidgets

import app.session.controller as sc
from app.session.builder import RobotSpec, SessionSpec, build_session
from app.windows.study_window import StudyWindow
from drivers.eeg.simulator import SimSettings, SimulatedHeadsets
from protocols.schema import parse_protocol

PROTOCOL = """
schema: 1
name: timing
day_kind: first
cue_seconds: 0.5
sequences_per_class: 10
get_ready_seconds: 1
classes:
  R: {imagery: right hand, command: yaw_left, symbol: right}
  L: {imagery: left hand, command: yaw_right, symbol: left}
  K: {imagery: kicking, command: forward, symbol: down}
  N: {imagery: no movement, command: stand, symbol: none}
phases:
  - {kind: practice, runs: RUNS, rest_between_runs_s: 1}
  - {kind: calibration, datasets: 1, runs_per_dataset: 1}
  - {kind: training, mode: pretrain}
  - {kind: robot, sessions: 1, runs_per_session: 1}
"""


def measure(runs: int, lead: float) -> np.ndarray:
    sc.LEAD_S = lead
    tag = uuid.uuid4().hex[:6]
    serials = (f"UN-CT{tag}.1", f"UN-CT{tag}.2")
    app = QtWidgets.QApplication.instance()
    with tempfile.TemporaryDirectory() as d:
        sim = SimulatedHeadsets(SimSettings(serials=serials), follow_markers=False).start()
        protocol = parse_protocol(PROTOCOL.replace("RUNS", str(runs)), "timing.yaml")
        spec = SessionSpec(
            protocol, "B01", 0, serials, data_dir=Path(d), seed=1, train=False, robot=RobotSpec("sim", camera="sim")
        )  # the simulated robot and its camera

        def window(parts):
            win = StudyWindow(parts.live, video=parts.camera)
            win.scope_timer.start(16)  # the scope at 60 frames/s
            return win

        session = build_session(spec, view=window)
        live, win, c = session.live, session.view, session.controller
        win.resize(1400, 850)
        win.show()
        win.participant.resize(1280, 720)
        win.participant.show()
        loop = QtCore.QEventLoop()
        live.acq.wait_for_samples(750, 20)

        def step():
            if c.study.state == "idle":
                c.start()
            elif c.study.state in ("ready", "paused") and c.study.current.phase_kind == "practice":
                c.begin()
            elif c.study.state not in ("get_ready", "running", "rest"):
                loop.quit()
                return
            QtCore.QTimer.singleShot(100, step)

        QtCore.QTimer.singleShot(500, step)
        loop.exec()
        jitter = np.array(c.cue_jitter) * 1000
        session.close()
        sim.stop()
        app.processEvents()
    return jitter


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    _common.add_json_option(ap)
    args = ap.parse_args()
    QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    ours = measure(args.runs, 0.040)
    plain = measure(args.runs, 0.0)
    for name, x in (("lead 40 ms + spin (ours)", ours), ("plain precise QTimer", plain)):
        a = np.abs(x)
        print(
            f"{name:26s} n={len(x):4d}  |jitter| p50 {np.percentile(a, 50):6.3f} ms  "
            f"p99 {np.percentile(a, 99):6.3f} ms  max {a.max():6.3f} ms"
        )
    print(
        f"p99 ratio plain / ours: {np.percentile(np.abs(plain), 99) / max(np.percentile(np.abs(ours), 99), 1e-6):.0f}"
        " (budget: p99 < 2 ms)"
    )
    figures = {}
    for key, x in (("ours", ours), ("plain", plain)):
        d = _common.distribution_ms(np.abs(x))
        figures[key] = {
            "n": d["n"],
            "abs_jitter_p50_ms": d["median_ms"],
            "abs_jitter_p99_ms": d["p99_ms"],
            "abs_jitter_max_ms": d["max_ms"],
        }
    figures["p99_ratio_plain_over_ours"] = float(
        np.percentile(np.abs(plain), 99) / max(np.percentile(np.abs(ours), 99), 1e-6)
    )
    figures["load_average"] = _common.load_average()
    _common.write_json(args.json, figures)


if __name__ == "__main__":
    main()
