"""Online control latency and GUI frame time, in the real study window, while it draws.

Budgets (issue 5): from the arrival of a window's last sample to the robot command leaving the
socket, p99 under 15 ms on this 2-core machine while the GUI draws the scope and the video; GUI
frame time during robot runs p99 under 20 ms (unaffected by decoding).

Set-up: the simulated participant in a separate process (two Unicorn-like LSL streams, as real
headsets), the study window with the scope at 30 frames/s and the participant screen (800x600)
showing the simulated camera at 30 fps, a registered ATCNet (the paper's variant, seeded random
weights: the timing does not depend on what it learnt), the command streamer and the Go1 driver
sending to a fake Go1 on 127.0.0.1 (tests/fakes/go1.py) that timestamps each packet it decodes,
built by :func:`app.session.builder.build_session` as ``mi-teleop study`` builds them (the camera is
the benchmark's own moving view). One practice run (cued commands, no decoding) is the baseline;
then robot runs with the decoder.

Measured per decision: ``ready -> sent``: the window's last sample written to the ring buffer
(merged, high-passed) -> the decoded command handed to the UDP socket (``sendto`` returned);
``ready -> received``: -> the first packet with the new command received by the fake Go1 (for
every decision: the benchmark's policy alternates forward and stand, so each decision changes the
command and the driver sends it at once instead of with its next 50 Hz packet).
GUI: the duration of each scope refresh and each participant-screen paint, and the lateness of
a 16 ms precise timer on the GUI thread (how long the event loop was busy).

    QT_QPA_PLATFORM=offscreen python benchmarks/online_latency.py [--robot-runs 2] [--switch-intervals app]
        [--decision-quiet on,off] [--json out.json]

Side by side in one run: the robot runs take turns with each variant: the GIL switch interval (the
study session's ``app``: 1 ms, :data:`app.session.builder.GIL_SWITCH_S`, or e.g. Python's default 5)
times the views' redraws held around each decision (``on``, the app's
:data:`app.session.controller.DECISION_QUIET`) or not (``off``, the baseline). The JSON's top level
(``ready_to_sent.p99_ms``) is the first variant's, ``by_variant`` has each.

The driver waits in a real event loop (:func:`_common.wait_in_event_loop`), as the app's
``exec()`` does. Until 2026-12-20 it spun on ``processEvents`` and took a whole core from the
app it measured (``top -H``: its GUI thread at 99.8 %); figures from before then are pessimistic.

Measured on this 2-core VM on 2026-12-20 (3 robot runs a variant, n = 123 decisions each; the
baseline column is decision quiet off in the same run):

    the spinning driver        p99 15.99 ms (baseline 20.88)
    the event-loop driver      p99 14.88, 11.82, 25.95, 13.72, 10.20 ms in five runs
                               (baselines 15.49, 15.47, 23.24, 48.90, 32.86 ms); median 4.5-4.9 ms
      the 25.95 ms run: its slowest decisions waited in the decoder process (round trips of
      20.8 and 27.6 ms against a median of 3.9 ms); the host's steal was not recorded then
    later, with the host stealing 23 % of the vCPUs on average (vmstat ``st``, up to 42 %):
                               p99 31.6-43.4 ms, median 7.7-10.0 ms

    decoder process round trip median 3.7-3.9 ms (inference 1.3-1.7 ms warm, ~3 ms after
    20-300 ms idle: benchmarks/decoder_speed.py measures it warm)
    scope paint (pyqtgraph)    median 7.2 ms, p99 12.4 ms
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import uuid
from pathlib import Path

import _common
import numpy as np
import torch
from PySide6 import QtCore, QtWidgets

from app.session.builder import RobotSpec, SessionSpec, SimSpec, build_session
from app.windows.study_window import StudyWindow
from decoder.model_files import save_model
from decoder.models.atcnet import ATCNet
from drivers.eeg import unicorn
from drivers.video.simcam import SimulatedCamera
from protocols.commands import RobotCommand
from protocols.schema import parse_protocol
from tests.fakes.go1 import FakeGo1

REPO = _common.REPO


def protocol_text(robot_runs: int) -> str:
    text = (REPO / "protocols" / "demo.yaml").read_text()
    return text.replace("runs_per_session: 2", f"runs_per_session: {robot_runs}").replace("name: demo", "name: bench")


def pct(a, q):
    a = np.asarray(a, float)
    return float(np.percentile(a, q)) if len(a) else float("nan")


def summary(ms) -> dict:
    return {
        "n": len(ms),
        "median_ms": pct(ms, 50),
        "p99_ms": pct(ms, 99),
        "max_ms": float(np.max(ms)) if len(ms) else None,
    }


def register_model(live, tmp: Path) -> int:
    """An ATCNet with seeded random weights, registered for B01 (the timing does not depend on what it learnt)."""
    torch.manual_seed(0)
    model = ATCNet(n_chans=16, n_outputs=4, n_times=1750)
    sha = save_model(tmp / "models" / "bench.pt", model, channel_names=unicorn.CHANNEL_NAMES)
    return live.db.add_model(
        kind="pretrained",
        path="models/bench.pt",
        sha256=sha,
        arch="ATCNet",
        participants=["B01"],
        days=[0],
        runs=[],
        hyperparameters={},
        metrics={},
        channel_names=unicorn.CHANNEL_NAMES,
        n_windows=0,
    )


class GuiTiming:
    """The duration of each scope refresh and participant-screen paint, and the lateness of a 16 ms
    precise timer on the GUI thread, per phase (``baseline``, ``robot``; nothing while ``setup``)."""

    def __init__(self, win):
        self.phase = "setup"
        self.frames: dict[str, list[float]] = {"baseline": [], "robot": []}
        self.scope_paint: dict[str, list[float]] = {"baseline": [], "robot": []}
        self.late: dict[str, list[float]] = {"baseline": [], "robot": []}
        self._last = None
        win.scope_timer.timeout.disconnect()
        win.scope_timer.timeout.connect(self._timed(win.refresh_scope))
        win.participant.paintEvent = self._timed(win.participant.paintEvent)
        # the scope's own paint (pyqtgraph drawing the curves) comes later than refresh_scope's setData
        win.scope.plot.paintEvent = self._timed(win.scope.plot.paintEvent, self.scope_paint)
        self.probe = QtCore.QTimer()
        self.probe.setTimerType(QtCore.Qt.TimerType.PreciseTimer)
        self.probe.timeout.connect(self._on_probe)
        self.probe.start(16)

    def _timed(self, fn, into=None):
        into = self.frames if into is None else into

        def wrapper(*a, **k):
            t = time.perf_counter()
            out = fn(*a, **k)
            if self.phase in into:
                into[self.phase].append((time.perf_counter() - t) * 1e3)
            return out

        return wrapper

    def _on_probe(self):
        now = time.perf_counter()
        if self._last is not None and self.phase in self.late:
            self.late[self.phase].append(max(0.0, (now - self._last) * 1e3 - 16.0))
        self._last = now


class Alternate:
    """The decoded class -> command policy, except that every decision changes the command
    (forward, stand, forward, ...), so that each one goes out on the socket at once and its
    arrival at the fake Go1 can be timed (a random model decodes one class all the time)."""

    def __init__(self, policy):
        self.policy, self.n = policy, 0

    def reset(self):
        self.policy.reset()

    def __call__(self, decision):
        _cmd, followed = self.policy(decision)
        self.n += 1
        return (RobotCommand.FORWARD if self.n % 2 else RobotCommand.STAND), followed


def open_bench_session(robot_runs: int, tmp: Path, fake: FakeGo1, camera):
    tag = uuid.uuid4().hex[:6]
    serials = (f"UN-B{tag}.1", f"UN-B{tag}.2")
    protocol = parse_protocol(protocol_text(robot_runs), "bench.yaml")
    spec = SessionSpec(
        protocol,
        "B01",
        0,
        serials,
        data_dir=tmp,
        seed=3,
        sim=SimSpec(seed=1, skill=0.8),
        train=False,
        robot=RobotSpec(
            "go1",
            address=("127.0.0.1", fake.port),
            options=dict(local_host="127.0.0.1", local_port=0, standup_time=0.0),
        ),
    )
    session = build_session(spec, view=lambda parts: StudyWindow(parts.live, video=camera, robot=parts.robot))
    register_model(session.live, tmp)
    win = session.view
    win.show()
    win.participant.resize(800, 600)
    win.participant.show()
    return session


def drive(app, session, timing: GuiTiming, robot_runs: int, variants: list | None = None, current=None) -> None:
    """One practice run (the baseline), then the robot runs, in turns with each of ``variants``
    ((GIL switch interval in ms, decision quiet window on, camera hold on); ``current[0]`` says which)."""
    from app.session import controller as ctl

    c, live, markers = session.controller, session.live, session.markers

    said: list[str] = []
    c.message.connect(said.append)

    def wait(cond, timeout):
        try:
            _common.wait_in_event_loop(cond, timeout, "the study")
        except RuntimeError as exc:
            raise RuntimeError(f"{exc} ({c.study.state}); the app said: {said[-5:]}") from None

    wait(
        lambda: (
            all(s.state == "connected" for s in live.acq.status())
            and live.acq.end > 2500
            and live.acq.marker_reader.connected
            and markers.have_consumers()
        ),
        60,
    )
    c.start()
    c.signal_ok()
    assert c.study.current.phase_kind == "practice"
    c.begin()
    wait(lambda: c.study.state == "running", 10)
    timing.phase = "baseline"
    wait(lambda: c.study.state != "running", 120)
    timing.phase = "setup"
    while c.study.current is not None and c.study.current.phase_kind != "robot":
        c.skip_phase("benchmark: straight to the robot runs")
    for k in range(robot_runs):
        if variants:  # side by side: the robot runs take turns with each variant
            ms, quiet, hold = variants[k % len(variants)]
            sys.setswitchinterval(ms / 1000.0)
            ctl.DECISION_QUIET = quiet
            ctl.CAMERA_QUIET = hold
            current[0] = variant_name(ms, quiet, hold)
        wait(lambda: c.study.state in ("ready", "paused", "rest"), 30)
        if c.study.state == "rest":
            c._act(c.study.rest_elapsed)
        c.begin()
        wait(lambda: c.study.state == "running", 90)  # the first once the decoder process is ready
        timing.phase = "robot"
        wait(lambda: c.study.state != "running", 120)
        timing.phase = "setup"
    wait(lambda: not c.robot_control._pending, 5)


def analyse(results, fake: FakeGo1, timing: GuiTiming) -> tuple[dict, int]:
    """The figures, and how many decisions changed the command."""
    sent = [(r.t_sent - r.decision.t_ready) * 1e3 for r in results if r.sent]
    received, changed = [], 0
    prev = None
    for r in results:
        if not r.sent:
            continue
        if prev is not None and r.command != prev:
            changed += 1
            want = r.command.value
            for p in fake.since(r.decision.t_ready):
                mode, vx, yaw = p[1], p[3], p[5]
                ok = {
                    "stand": mode != 2,
                    "forward": mode == 2 and vx > 0,
                    "yaw_left": mode == 2 and yaw > 0,
                    "yaw_right": mode == 2 and yaw < 0,
                }[want]
                if ok:
                    received.append((p[0] - r.decision.t_ready) * 1e3)
                    break
        prev = r.command
    compute = [r.decision.compute_s * 1e3 for r in results if r.decision.cls is not None]
    wake = [(r.decision.t_inference - r.decision.t_ready) * 1e3 for r in results if r.decision.cls is not None]
    infer = [r.decision.inference_s * 1e3 for r in results if r.decision.cls is not None]
    frames, late = timing.frames, timing.late
    # the slowest decisions, split: where a tail comes from (waking the worker, the decoder process, sending)
    worst = sorted(
        (r for r in results if r.sent and r.decision.cls is not None), key=lambda r: r.t_sent - r.decision.t_ready
    )
    slowest = [
        {
            "ready_to_sent_ms": (r.t_sent - r.decision.t_ready) * 1e3,
            "wake_ms": (r.decision.t_inference - r.decision.t_ready) * 1e3,
            "round_trip_ms": r.decision.inference_s * 1e3,
        }
        for r in worst[-5:][::-1]
    ]
    out = {
        "decisions": len(results),
        "no_decision": sum(r.decision.cls is None for r in results),
        "ready_to_sent": summary(sent),
        "ready_to_received": summary(received),
        "inference": summary(compute),
        "ready_to_model": summary(wake),
        "model_round_trip": summary(infer),
        "gui_frame_baseline": summary(frames["baseline"]),
        "gui_frame_robot": summary(frames["robot"]),
        "scope_paint_baseline": summary(timing.scope_paint["baseline"]),
        "scope_paint_robot": summary(timing.scope_paint["robot"]),
        "event_loop_late_baseline": summary(late["baseline"]),
        "event_loop_late_robot": summary(late["robot"]),
        "slowest": slowest,
    }
    return out, changed


def print_report(out: dict, changed: int) -> None:
    print(f"decisions: {out['decisions']} ({out['no_decision']} without a decision), command changes: {changed}")
    for key, label in (
        ("ready_to_sent", "last sample -> command on the socket"),
        ("ready_to_received", "last sample -> packet at the fake Go1"),
        ("inference", "window checks + ATCNet inference"),
        ("ready_to_model", "  of which: wake, copy, checks"),
        ("model_round_trip", "  of which: decoder process round trip"),
        ("gui_frame_baseline", "GUI frame (scope/paint), practice run"),
        ("gui_frame_robot", "GUI frame (scope/paint), robot runs"),
        ("scope_paint_baseline", "scope paint (pyqtgraph), practice run"),
        ("scope_paint_robot", "scope paint (pyqtgraph), robot runs"),
        ("event_loop_late_baseline", "event loop busy, practice run"),
        ("event_loop_late_robot", "event loop busy, robot runs"),
    ):
        s = out[key]
        print(f"  {label:<42} median {s['median_ms']:6.2f} ms   p99 {s['p99_ms']:6.2f} ms   (n={s['n']})")
    for w in out["slowest"]:
        print(
            f"  slow decision: {w['ready_to_sent_ms']:6.2f} ms = wake {w['wake_ms']:5.2f} + decoder process "
            f"{w['round_trip_ms']:5.2f} + the rest {w['ready_to_sent_ms'] - w['wake_ms'] - w['round_trip_ms']:5.2f}"
        )
    b, r = out["gui_frame_baseline"], out["gui_frame_robot"]
    print(f"  GUI frame p99 robot/baseline ratio: {r['p99_ms'] / b['p99_ms']:.2f}")


def variant_name(ms: float, quiet: bool, hold: bool = True) -> str:
    onoff = {True: "on", False: "off"}
    return f"switch {ms:g} ms, decision quiet {onoff[quiet]}" + ("" if hold else ", camera hold off")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot-runs", type=int, default=2, help="robot runs per variant")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--switch-intervals",
        default="app",
        metavar="MS,MS",
        help="Python's GIL switch intervals to compare, in turns over the robot runs: 'app' is the one the "
        "study session sets (app.session.builder.GIL_SWITCH_S), 5 is Python's default (default: app)",
    )
    ap.add_argument(
        "--decision-quiet",
        default="on,off",
        metavar="on,off",
        help="the views' redraws held around each decision (app.session.controller.DECISION_QUIET), in "
        "turns: on is the app's, off the baseline (default: on,off)",
    )
    ap.add_argument(
        "--camera-hold",
        default="on",
        metavar="on,off",
        help="the camera's render/decoding deferred in the same quiet windows "
        "(app.session.controller.CAMERA_QUIET), in turns: on is the app's (default: on)",
    )
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from app.session.builder import GIL_SWITCH_S

    try:
        intervals = [GIL_SWITCH_S * 1e3 if v.strip() == "app" else float(v) for v in args.switch_intervals.split(",")]
    except ValueError:
        raise SystemExit(
            f"--switch-intervals {args.switch_intervals!r}: use numbers of ms or 'app', e.g. app,5"
        ) from None
    if not intervals or any(not 0.05 <= v <= 100 for v in intervals):
        raise SystemExit(f"--switch-intervals {args.switch_intervals!r}: each between 0.05 and 100 ms")
    quiets = [v.strip() for v in args.decision_quiet.split(",")]
    if not quiets or any(v not in ("on", "off") for v in quiets):
        raise SystemExit(f"--decision-quiet {args.decision_quiet!r}: on, off or on,off")
    holds = [v.strip() for v in args.camera_hold.split(",")]
    if not holds or any(v not in ("on", "off") for v in holds):
        raise SystemExit(f"--camera-hold {args.camera_hold!r}: on, off or on,off")
    variants = [(ms, q == "on", h == "on") for ms in intervals for q in quiets for h in holds]
    names = [variant_name(*v) for v in variants]
    print("robot runs in turns: " + "; ".join(names))
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    tmp = Path(tempfile.mkdtemp(prefix="mi-bench-online-"))
    fake = FakeGo1()
    t_start = time.monotonic()
    camera = SimulatedCamera(
        lambda: (3.0 + 0.5 * np.sin(time.monotonic() - t_start), 2.0, 0.3 * (time.monotonic() - t_start))
    )
    camera.start()
    n_runs = args.robot_runs * len(variants)
    session = open_bench_session(n_runs, tmp, fake, camera)
    try:
        timing = GuiTiming(session.view)
        results = []  # (the variant when it was decided, OnlineResult)
        current = [names[0]]
        rc = session.controller.robot_control
        rc.decided.connect(lambda r: results.append((current[0], r)))
        rc.worker.policy = Alternate(rc.worker.policy)
        drive(app, session, timing, n_runs, variants, current)
        out, changed = analyse([r for v, r in results if v == names[0]], fake, timing)
        print(f"== {names[0]} (the first: its figures are the JSON's top level)")
        print_report(out, changed)
        out["variant"] = names[0]
        out["switch_interval_ms"] = variants[0][0]
        out["by_variant"] = {}
        for name in names:
            sub, _ = analyse([r for v, r in results if v == name], fake, timing)
            out["by_variant"][name] = {
                k: sub[k]
                for k in ("decisions", "ready_to_sent", "ready_to_received", "model_round_trip", "ready_to_model")
            }
            s = sub["ready_to_sent"]
            print(
                f"  {name}: last sample -> socket median {s['median_ms']:.2f} ms p99 {s['p99_ms']:.2f} ms (n={s['n']})"
            )
        if len(names) > 1:
            a, b = (out["by_variant"][n]["ready_to_sent"]["p99_ms"] for n in names[:2])
            out["p99_ratio_first_to_second"] = a / b
            print(f"  p99 ratio ({names[0]}) / ({names[1]}): {a / b:.2f}")
        out["loadavg"] = _common.load_average() if hasattr(_common, "load_average") else None
        if args.json:
            args.json.write_text(json.dumps(out, indent=2))
        timing.probe.stop()
    finally:
        session.close()
        camera.stop()
        fake.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
