"""Emergency stop: the Space key on the participant screen -> the damping packet at the robot,
during robot runs, in the real study window while it draws.

Set-up as ``online_latency.py`` (the same session, built by
:func:`app.session.builder.build_session`): the simulated participant in its own process, the
study window with the scope and the participant screen on the simulated camera, a registered
ATCNet decoding every second in its process, the Go1 driver sending at 50 Hz to a fake Go1 on
127.0.0.1 (tests/fakes/go1.py) that timestamps each packet it decodes.

Each trial starts a robot run, waits a random 1-3 s into it (the decoder, the scope and the video
busy), presses Space on the participant screen (``QTest.keyClick``, as the participant's or the
researcher's key press reaches the window) and times the first damping packet (mode 7) that the
fake Go1 receives after the press. The researcher then re-arms and the next trial begins.

    QT_QPA_PLATFORM=offscreen python benchmarks/estop_latency.py [--trials 20] [--json out.json]

JSON: ``{"estop_to_packet": {"median_ms": x, "p99_ms": y, "n": k}}`` (issue 13's budget: p99 <= 20 ms).

Measured on this 2-core VM, 20 trials per run, 2026-12-17 (about 195 s a run, mostly waiting for
each robot run to begin):

    idle machine              median 0.96 / 1.80 ms, p99 4.16 / 13.98 ms (two runs)
    one core kept busy        median 0.64 ms, p99 4.74 ms
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from pathlib import Path

import _common
import numpy as np
import torch
from online_latency import open_bench_session, pct
from PySide6 import QtCore, QtWidgets
from PySide6.QtTest import QTest

from drivers.robot.go1 import MODE_DAMPING
from drivers.video.simcam import SimulatedCamera
from tests.fakes.go1 import FakeGo1


def _wait(app, cond, timeout: float, what: str) -> None:
    _common.wait_in_event_loop(cond, timeout, what)


def _to_robot_runs(app, session) -> None:
    c, live, markers = session.controller, session.live, session.markers
    _wait(
        app,
        lambda: (
            all(s.state == "connected" for s in live.acq.status())
            and live.acq.end > 2500
            and live.acq.marker_reader.connected
            and markers.have_consumers()
        ),
        60,
        "the headsets and the marker stream",
    )
    c.start()
    c.signal_ok()
    while c.study.current is not None and c.study.current.phase_kind != "robot":
        c.skip_phase("benchmark: straight to the robot runs")


def trial(app, session, fake: FakeGo1, rng: random.Random) -> float:
    """One emergency stop during a robot run; returns key press -> damping packet (s)."""
    c, win = session.controller, session.view
    _wait(app, lambda: c.study.state in ("ready", "paused"), 30, "a run to begin")
    c.begin()
    _wait(app, lambda: c.study.state == "running", 90, "the robot run (the decoder process)")
    t_run = time.monotonic()
    _wait(app, lambda: time.monotonic() - t_run > rng.uniform(1.0, 3.0), 5, "the run to be under way")
    t = time.monotonic()
    QTest.keyClick(win.participant, QtCore.Qt.Key.Key_Space)
    _wait(app, lambda: any(p[1] == MODE_DAMPING for p in fake.since(t)), 2, "the damping packet")
    damp = next(p for p in fake.since(t) if p[1] == MODE_DAMPING)
    latency = damp[0] - t
    _wait(app, lambda: win.robot_panel.rearm.isEnabled(), 5, "the re-arm button")
    win.robot_panel.rearm.click()  # the researcher re-arms: the robot stands again
    t2 = time.monotonic()
    _wait(app, lambda: any(p[1] != MODE_DAMPING for p in fake.since(t2)), 5, "the robot to stand after re-arming")
    return latency


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    tmp = Path(tempfile.mkdtemp(prefix="mi-bench-estop-"))
    fake = FakeGo1()
    t_start = time.monotonic()
    camera = SimulatedCamera(
        lambda: (3.0 + 0.5 * np.sin(time.monotonic() - t_start), 2.0, 0.3 * (time.monotonic() - t_start))
    )
    camera.start()
    # every trial's run is stopped, kept as incomplete and redone: one robot run in the protocol suffices
    session = open_bench_session(1, tmp, fake, camera)
    try:
        _to_robot_runs(app, session)
        rng = random.Random(args.seed)
        ms = np.array([1e3 * trial(app, session, fake, rng) for _ in range(args.trials)])
    finally:
        session.close()
        camera.stop()
        fake.close()
    out = {"estop_to_packet": {"median_ms": pct(ms, 50), "p99_ms": pct(ms, 99), "n": int(len(ms))}}
    out["estop_to_packet"]["max_ms"] = float(ms.max())
    print(
        f"emergency stop: Space -> damping packet at the robot, {len(ms)} trials: median {pct(ms, 50):.2f} ms, "
        f"p99 {pct(ms, 99):.2f} ms, max {ms.max():.2f} ms (budget p99 <= 20 ms)"
    )
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
