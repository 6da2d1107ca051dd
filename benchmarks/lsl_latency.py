"""Latency from a sample's push into LSL (in another process) to its arrival in the ring buffer.

Budget (issue 2): under 20 ms at the 99th percentile. The publisher pushes every sample on its
own as soon as it is due and writes its push time (LSL clock) into two EEG channels; a listener
on the acquisition, called right after each block is written into the ring buffer, reads them
back. Side by side in the same run: the same measurement on a bare pylsl inlet (the floor that
LSL itself sets on this machine).

    python benchmarks/lsl_latency.py [--seconds 30] [--json FILE]
"""

from __future__ import annotations

import argparse
import time

import _common
import numpy as np
import pylsl

from drivers.eeg.acquisition import Acquisition


def push_times(rows: np.ndarray) -> np.ndarray:
    """Push time of each row from channels 6 (whole seconds mod 10^4) and 7 (milliseconds)."""
    now = pylsl.local_clock()
    base = np.floor(now) - (np.floor(now) % 10000)
    return base + rows[:, 6].astype(np.float64) + rows[:, 7].astype(np.float64) / 1000


class Probe:
    def __init__(self):
        self.lat = []

    def on_block(self, block, filtered):
        now = pylsl.local_clock()
        eeg = block.eeg[~np.isnan(block.eeg[:, 7])]
        if len(eeg):
            self.lat.extend((now - push_times(eeg)).tolist())

    def on_marker(self, *a):
        pass


def bare(serials, seconds):
    (inlet,) = _common.open_inlets(serials[:1])
    lat = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds + 1:
        rows, _ = inlet.pull_chunk(timeout=0.05, min_samples=1, as_numpy=True)
        now = pylsl.local_clock()
        if len(rows) and time.monotonic() - t0 > 1:
            lat.extend((now - push_times(rows)).tolist())
    return np.array(lat) * 1000


def ours(serials, seconds):
    probe = Probe()
    acq = Acquisition(serials, markers=False)
    acq.add_listener(probe)
    acq.start()
    acq.wait_for_samples(250, 20)
    probe.lat.clear()
    time.sleep(seconds)
    acq.stop()
    return np.array(probe.lat) * 1000


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    _common.add_json_option(ap)
    args = ap.parse_args()
    pub, serials = _common.start_publisher("single")
    try:
        floor = bare(serials, args.seconds)
        lat = ours(serials, args.seconds)
    finally:
        _common.stop(pub)
    for name, x in (("bare pylsl inlet", floor), ("push -> ring buffer", lat)):
        p50, p99, mx = np.percentile(x, 50), np.percentile(x, 99), x.max()
        print(f"{name:22s} n={len(x):6d}  p50 {p50:5.2f} ms  p99 {p99:5.2f} ms  max {mx:6.2f} ms")
    print(f"p99 ratio ours / bare: {np.percentile(lat, 99) / np.percentile(floor, 99):.2f} (budget: p99 < 20 ms)")
    _common.write_json(
        args.json,
        {
            "bare_inlet": _common.distribution_ms(floor),
            "push_to_ring": _common.distribution_ms(lat),
            "p99_ratio_ours_over_bare": float(np.percentile(lat, 99) / np.percentile(floor, 99)),
            "load_average": _common.load_average(),
        },
    )


if __name__ == "__main__":
    main()
