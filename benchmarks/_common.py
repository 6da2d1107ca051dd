"""Helpers shared by the benchmarks: a separate process that publishes two Unicorn-like streams,
bare inlets and CPU shares for the baselines, and the ``--json FILE`` option every benchmark takes
(the figures it prints, as one JSON object)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

PUBLISHER = r"""
import sys, time, numpy as np, pylsl
sys.path.insert(0, sys.argv[3])
from drivers.eeg import quiet_liblsl
quiet_liblsl()
from drivers.eeg.outlets import open_unicorn_outlet
serials = sys.argv[1].split(","); mode = sys.argv[2]
outs = [open_unicorn_outlet(s) for s in serials]
print("up", flush=True)
t0 = pylsl.local_clock(); n = 0
rng = np.random.default_rng(0)
while True:
    due = int((pylsl.local_clock() - t0) * 250) - n
    if due <= 0:
        time.sleep(0.0005 if mode == "single" else 0.02); continue
    if mode == "single":
        due = 1
    rows = np.zeros((due, 17), np.float32)
    rows[:, :8] = rng.normal(0, 10, (due, 8)) + 20000
    rows[:, 14] = 100; rows[:, 15] = np.arange(n + 1, n + 1 + due); rows[:, 16] = 1
    now = pylsl.local_clock()
    if mode == "single":  # the push time rides in channels 6-7 (whole s mod 1e4, ms)
        rows[:, 6] = np.floor(now) % 10000; rows[:, 7] = (now - np.floor(now)) * 1000
    stamps = (t0 + (n + np.arange(due)) / 250).tolist()
    for o in outs:
        o.push_chunk(rows, stamps)
    n += due
"""


def wait_in_event_loop(cond, timeout: float, what: str, poll_ms: int = 10) -> None:
    """Run the Qt event loop until ``cond()`` is true, checking it every ``poll_ms``, as the app's own
    ``exec()`` would run it; RuntimeError naming ``what`` after ``timeout`` seconds.

    Not ``while not cond(): app.processEvents(..., 20)``: processEvents returns as soon as no event
    is pending, so that loop spins, and took a whole core of this 2-core machine (and the GIL, in
    Python) from the app it was measuring (``top -H``: the GUI thread at 99.8 %)."""
    from PySide6 import QtCore

    if cond():
        return
    loop = QtCore.QEventLoop()
    t_end = time.monotonic() + timeout
    failed: list[BaseException] = []

    def check() -> None:
        try:
            if cond():
                loop.quit()
            elif time.monotonic() > t_end:
                failed.append(RuntimeError(f"timed out waiting for {what}"))
                loop.quit()
        except BaseException as exc:  # noqa: BLE001 - raised again below, outside the slot
            failed.append(exc)
            loop.quit()

    timer = QtCore.QTimer()
    timer.setInterval(poll_ms)
    timer.timeout.connect(check)
    timer.start()
    try:
        loop.exec()
    finally:
        timer.stop()
    if failed:
        raise failed[0]


def start_publisher(mode: str = "chunks") -> tuple[subprocess.Popen, tuple[str, str]]:
    tag = uuid.uuid4().hex[:6]
    serials = (f"UN-BENCH{tag}.1", f"UN-BENCH{tag}.2")
    p = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER, ",".join(serials), mode, str(REPO)], stdout=subprocess.PIPE, text=True
    )
    assert p.stdout.readline().strip() == "up"
    return p, serials


def stop(p: subprocess.Popen) -> None:
    p.terminate()
    try:
        p.wait(5)
    except subprocess.TimeoutExpired:
        p.kill()


def open_inlets(serials, timeout: float = 20.0):
    """Bare pylsl inlets on the given streams, with the same processing flags as the app's."""
    import pylsl

    from drivers.eeg.acquisition import PROCESSING
    from drivers.eeg.discovery import StreamFinder

    finder = StreamFinder()
    inlets, t0 = {}, time.monotonic()
    while len(inlets) < len(serials):
        if time.monotonic() - t0 > timeout:
            raise RuntimeError(f"streams {serials} not found within {timeout} s")
        for s in serials:
            found = finder.find(source_id=s)
            if s not in inlets and found:
                inlets[s] = pylsl.StreamInlet(found[0], processing_flags=PROCESSING)
        time.sleep(0.1)
    for inlet in inlets.values():
        inlet.open_stream(5)
    return [inlets[s] for s in serials]


def add_json_option(ap: argparse.ArgumentParser) -> None:
    """``--json FILE``: also write the figures the benchmark prints to FILE."""
    ap.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the figures to this JSON file")


def write_json(path: Path | None, figures: dict) -> None:
    """Write ``figures`` (numbers, numpy scalars, nested dicts and lists) to ``path`` if given."""
    if path is None:
        return
    Path(path).write_text(json.dumps(figures, indent=2, default=float))
    print(f"wrote {path}")


def distribution_ms(x) -> dict:
    """n, median, p99 and max of a sample of durations in ms (the keys the benchmarks share)."""
    import numpy as np

    a = np.asarray(x, dtype=float)
    if not a.size:
        return {"n": 0, "median_ms": None, "p99_ms": None, "max_ms": None}
    return {
        "n": int(a.size),
        "median_ms": float(np.median(a)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
    }


def load_average() -> list[float] | None:
    """The 1, 5 and 15 min load averages (None where the OS has none): the figures of a shared
    machine are read against them."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except (AttributeError, OSError):  # Windows
        return None


def cpu_percent_during(seconds: float) -> float:
    """Share of one core this process used over the next ``seconds`` (all its threads)."""
    c0, t0 = time.process_time(), time.monotonic()
    time.sleep(seconds)
    return 100 * (time.process_time() - c0) / (time.monotonic() - t0)


sys.path.insert(0, str(REPO))
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from drivers.eeg import quiet_liblsl  # noqa: E402  (the checkout is on sys.path now)

quiet_liblsl()  # the benchmarks open LSL streams; liblsl would log every connection
