"""The Riemannian decoder's speed against ATCNet's: online latency, and its fitting time.

    python benchmarks/riemann_speed.py [--data DIR] [--subjects S001 S002 S003] [--calls N] [--json FILE]

Latency of one 7 s window (16 x 1750 samples), for ATCNet (the app's network, accelerated as
online: ``decoder.training.forward_module``), ``RiemannTS`` and the ``ProbEnsemble`` of both:

* "in process": the forward pass alone under ``torch.inference_mode`` with one torch thread
  (what the decoder process runs), median and p99 over ``--calls`` windows after warm-up;
* "decoder process": the app's whole path, :class:`decoder.inference_process.InferenceProcess`
  serving the model file (window into shared memory, request, child computes, answer), median
  and p99 over ``--calls`` requests. The latency budget is the network's
  (``benchmarks/decoder_speed.py``: median 3 ms and p99 10 ms for the forward pass).

Fitting: :func:`decoder.models.riemann.fit_riemann` on the real windows of the listed eegmmidb
subjects (7 s windows of runs 4-14 as the app cuts them, about 480 per subject: three subjects
give about the 1296 windows of a paper day N), wall-clock seconds, one torch thread.

The windows are real eegmmidb EEG (the model is fitted on them), so the latencies are for real
input. Any eegmmidb-layout folder and any subjects work.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from decoder import windows as W  # noqa: E402
from decoder.edf_import import eegmmidb_event_map, eegmmidb_runs, read_labelled_edf  # noqa: E402
from decoder.inference_process import InferenceProcess  # noqa: E402
from decoder.model_files import save_model  # noqa: E402
from decoder.models.atcnet import ATCNet  # noqa: E402
from decoder.models.ensemble import ProbEnsemble  # noqa: E402
from decoder.models.riemann import fit_riemann  # noqa: E402
from decoder.training import forward_module  # noqa: E402
from drivers.eeg.filters import highpass  # noqa: E402
from drivers.eeg.unicorn import CHANNEL_NAMES  # noqa: E402

RUNS = (4, 6, 8, 10, 12, 14)


def load(folder: Path, subjects) -> tuple[np.ndarray, np.ndarray]:
    Xs, ys = [], []
    for sub in subjects:
        files = eegmmidb_runs(folder, sub)
        for run in RUNS:
            if run not in files:
                continue
            imp = read_labelled_edf(files[run], eegmmidb_event_map(run))
            X, y, *_ = W.extract(highpass(imp.data), imp.annotations, imp.sfreq)
            Xs.append(X)
            ys.append(y)
    if not Xs:
        raise SystemExit(f"no imagery runs of {', '.join(subjects)} in {folder}")
    return np.concatenate(Xs), np.concatenate(ys)


def in_process(model, windows: np.ndarray, calls: int, warmup: int = 20) -> tuple[float, float]:
    forward = forward_module(model.eval())
    xs = [torch.from_numpy(np.ascontiguousarray(windows[i % len(windows)]))[None] for i in range(calls + warmup)]
    ts = np.empty(calls)
    with torch.inference_mode():
        for i, x in enumerate(xs):
            t0 = time.perf_counter()
            forward(x)
            if i >= warmup:
                ts[i - warmup] = time.perf_counter() - t0
    return float(np.median(ts) * 1e3), float(np.percentile(ts, 99) * 1e3)


def through_process(path: Path, sha: str, windows: np.ndarray, calls: int, warmup: int = 20) -> tuple[float, float]:
    backend = InferenceProcess(path, expected_sha256=sha, channel_names=CHANNEL_NAMES, timeout=5.0)
    try:
        backend.wait_ready(180.0)
        ts = np.empty(calls)
        for i in range(calls + warmup):
            w = np.ascontiguousarray(windows[i % len(windows)].T)  # (samples, channels), as online
            t0 = time.perf_counter()
            backend.probabilities(w)
            if i >= warmup:
                ts[i - warmup] = time.perf_counter() - t0
    finally:
        backend.close()
    return float(np.median(ts) * 1e3), float(np.percentile(ts, 99) * 1e3)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "eegmmidb")
    ap.add_argument("--subjects", nargs="+", default=["S001", "S002", "S003"])
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    print(f"load average {os.getloadavg()[0]:.1f}; one torch thread", flush=True)
    X, y = load(args.data, args.subjects)
    keep = W.balance_indices(y, None, 0)
    t0 = time.perf_counter()
    riemann = fit_riemann(X, y)
    fit_all = time.perf_counter() - t0
    print(f"fit_riemann on {len(X)} windows ({', '.join(args.subjects)}): {fit_all:.1f} s", flush=True)
    t0 = time.perf_counter()
    fit_riemann(X[keep], y[keep])
    fit_bal = time.perf_counter() - t0
    print(f"fit_riemann on {len(keep)} balanced windows: {fit_bal:.1f} s", flush=True)
    torch.manual_seed(0)
    net = ATCNet(n_chans=16, n_outputs=4, n_times=1750).eval()
    models = {"ATCNet": net, "RiemannTS": riemann, "ATCNet + RiemannTS ensemble": ProbEnsemble([net, riemann]).eval()}
    out = {"n_windows_fit": len(X), "fit_s": fit_all, "n_windows_fit_balanced": len(keep), "fit_balanced_s": fit_bal}
    with tempfile.TemporaryDirectory() as tmp:
        for name, model in models.items():
            med, p99 = in_process(model, X, args.calls)
            path = Path(tmp) / f"{type(model).__name__}.pt"
            sha = save_model(path, model, channel_names=CHANNEL_NAMES)
            pmed, pp99 = through_process(path, sha, X, args.calls)
            out[name] = {"in_process_median_ms": med, "in_process_p99_ms": p99, "process_median_ms": pmed}
            out[name]["process_p99_ms"] = pp99
            print(
                f"{name:<28} in process: median {med:6.2f} ms, p99 {p99:6.2f} ms;  "
                f"decoder process: median {pmed:6.2f} ms, p99 {pp99:6.2f} ms",
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
