"""CPU share of acquisition + filtering + recording for 2 x 17 channels at 250 Hz.

Budget (issue 2): under 5 % of one core. Measured side by side in one run, against the floor of
two bare pylsl inlets pulling the same streams (nothing else), so the ratio says what the merge,
filter, ring buffer and recorder add on this shared machine.

    python benchmarks/acquisition_cpu.py [--seconds 30]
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
from drivers.eeg.acquisition import Acquisition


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


def full_pipeline(serials, seconds):
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        db = Database(d / "bench.sqlite")
        acq = Acquisition(serials, markers=True).start()
        acq.wait_for_samples(500, timeout=20)
        rec = Recorder(acq, db, d, recording_path(d / "recordings", "B01", "bench")).start()
        time.sleep(1)
        pct = _common.cpu_percent_during(seconds)
        res = rec.stop()
        st = acq.status()
        acq.stop()
        db.close()
        return pct, res, st


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    pub, serials = _common.start_publisher("chunks")
    try:
        floor = bare_inlets(serials, args.seconds)
        pct, res, st = full_pipeline(serials, args.seconds)
    finally:
        _common.stop(pub)
    print(f"two bare pylsl inlets:                      {floor:5.2f} % of one core")
    print(
        f"acquisition + merge + filter + ring + record: {pct:5.2f} % of one core "
        f"(budget 5 %; {pct / max(floor, 1e-9):.1f} x the bare inlets)"
    )
    print(
        f"recorded {res.n_samples} samples ({res.n_samples / 250:.1f} s), gaps {len(res.gaps)}, "
        f"rates {[round(s.rate_hz, 1) for s in st]} Hz"
    )


if __name__ == "__main__":
    main()
