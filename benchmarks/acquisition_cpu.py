"""CPU share of acquisition + filtering + recording for 2 x 17 channels at 250 Hz.

Budget (issue 2): under 5 % of one core. Measured side by side in one run, against the floor of
two bare pylsl inlets pulling the same streams (nothing else), so the ratio says what the merge,
filter, ring buffer and recorder add on this shared machine.

    python benchmarks/acquisition_cpu.py [--seconds 30] [--repeat 3] [--json FILE]

The acquisition side runs as in a study: with the app's marker outlet in the process (so the
marker reader connects and, with every stream found, nothing resolves any more).

Measured on the shared 2-core VM on 2026-12-17 with three other helpers' work running (load
average 16-21 on 2 cores, so these are noisy), ``--seconds 15 --repeat 3``: bare inlets 2.0-2.4 %,
ours 5.2-6.0 % (2.3-2.7 x). Before this round (the resolver running all the time, np.mean and
sliding_window_view per chunk) at load 0.2-0.7: 2.3 % vs 7.0 % (3.1 x). Per chunk, outside LSL
(``Acquisition._on_chunk`` alone, 5-sample chunks, in-process): 233 us before, 69-77 us after.

2026-12-18: per-thread CPU (/proc/self/task) showed each headset reader at 1.7-1.9 % of a core, as
much as both bare inlets together: every 5-sample chunk woke a reader for a pull, a merge, a filter
step and a ring write. The readers now wait for :data:`drivers.eeg.acquisition.PULL_MIN_SAMPLES`
(10 samples, 40 ms) per pull; the third line measures the old policy (pull_min_samples=1) in the
same round. ``--seconds 15 --repeat 2`` at load 5.7-6.7 (three helpers training): bare 1.66 / 1.98 %,
ours 2.53 / 2.28 % (1.52 / 1.15 x), every chunk 3.69 / 5.21 % (2.22 / 2.63 x).
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

import _common  # noqa: F401  (sets sys.path)

from app.storage.db import Database
from app.storage.recorder import Recorder, recording_path
from drivers.eeg.acquisition import PULL_MIN_SAMPLES, Acquisition
from drivers.markers import MarkerOutlet


def bare_inlets(serials, seconds):
    inlets = _common.open_inlets(serials)
    stop = threading.Event()

    def pull(inlet):
        while not stop.is_set():
            inlet.pull_chunk(timeout=0.05, min_samples=1, as_numpy=True)

    threads = [threading.Thread(target=pull, args=(i,), daemon=True) for i in inlets]
    for t in threads:
        t.start()
    time.sleep(2)
    pct = _common.cpu_percent_during(seconds)
    stop.set()
    for t in threads:
        t.join()
    return pct


def full_pipeline(serials, seconds, pull_min_samples=PULL_MIN_SAMPLES):
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        db = Database(d / "bench.sqlite")
        # the app's own marker stream, read back by the acquisition as in a study
        markers = MarkerOutlet()
        acq = Acquisition(
            serials, markers=True, marker_source_id=markers.source_id, pull_min_samples=pull_min_samples
        ).start()
        acq.wait_for_samples(500, timeout=20)
        rec = Recorder(acq, db, d, recording_path(d / "recordings", "B01", "bench")).start()
        t_end = time.monotonic() + 10
        while not acq.marker_reader.connected and time.monotonic() < t_end:
            time.sleep(0.05)
        time.sleep(1)
        pct = _common.cpu_percent_during(seconds)
        res = rec.stop()
        st = acq.status()
        acq.stop()
        markers.close()
        db.close()
        return pct, res, st


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--repeat", type=int, default=1, help="measure the pair (bare, ours) this many times")
    _common.add_json_option(ap)
    args = ap.parse_args()
    pub, serials = _common.start_publisher("chunks")
    rounds = []
    try:
        for i in range(args.repeat):
            load = _common.load_average()
            floor = bare_inlets(serials, args.seconds)
            pct, res, st = full_pipeline(serials, args.seconds)
            every_chunk = full_pipeline(serials, args.seconds, pull_min_samples=1)[0]
            rounds.append(
                {
                    "bare_inlets_percent": floor,
                    "acquisition_percent": pct,
                    "ratio": pct / max(floor, 1e-9),
                    "acquisition_every_chunk_percent": every_chunk,
                    "ratio_every_chunk": every_chunk / max(floor, 1e-9),
                    "recorded_samples": res.n_samples,
                    "gaps": len(res.gaps),
                    "rates_hz": [round(s.rate_hz, 1) for s in st],
                    "load_average": load,
                }
            )
            print(f"round {i + 1} (load average {load}):")
            print(f"  two bare pylsl inlets:                        {floor:5.2f} % of one core")
            print(
                f"  acquisition + merge + filter + ring + record: {pct:5.2f} % of one core "
                f"(budget 5 %; {pct / max(floor, 1e-9):.2f} x the bare inlets, budget 1.5 x)"
            )
            print(
                f"  the same, readers woken for every chunk:     {every_chunk:5.2f} % of one core "
                f"({every_chunk / max(floor, 1e-9):.2f} x; before the readers waited for {PULL_MIN_SAMPLES} samples)"
            )
            print(
                f"  recorded {res.n_samples} samples ({res.n_samples / 250:.1f} s), gaps {len(res.gaps)}, "
                f"rates {[round(s.rate_hz, 1) for s in st]} Hz"
            )
    finally:
        _common.stop(pub)
    last = rounds[-1]
    _common.write_json(
        args.json,
        {
            "seconds": args.seconds,
            "bare_inlets_percent": last["bare_inlets_percent"],
            "acquisition_percent": last["acquisition_percent"],
            "ratio": last["ratio"],
            "max_acquisition_percent": max(r["acquisition_percent"] for r in rounds),
            "max_ratio": max(r["ratio"] for r in rounds),
            "rounds": rounds,
        },
    )


if __name__ == "__main__":
    main()
