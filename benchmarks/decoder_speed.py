"""ATCNet speed, side by side in one run: direct eager PyTorch vs the accelerated path (vs braindecode).

    python benchmarks/decoder_speed.py [--quick] [--json FILE] [--threads auto|N]

(a) "direct": the plain ``decoder.models.ATCNet`` module run eagerly, the way a straightforward
    implementation runs it; (b) "accelerated": ``decoder.models.fast_atcnet.accelerate(model)``, which
    shares that model's weights, fed ``X[idx]`` every batch (the previous path, the baseline column);
    (c) "accel.+cache": the same with the per-window input cache (``fast.prepare(X)``), what
    ``decoder.training.train`` uses; (d) braindecode's ATCNet with the nearest settings, if importable.
Training is timed through ``decoder.training``'s own functions (``set_trainable``,
``frozen_batchnorms``, ``make_optimizer``, ``run_epoch``), so the figures are the app's.

Measured on random data of the right shape (16 channels x 1750 samples, 4 classes):
  * single-window inference latency (median, p99) under torch.inference_mode, after warm-up;
  * fine-tuning time for the paper's day-N set: 1296 windows x 15 epochs, batch 32, Adam, only
    conv_block.* and max_norm_linears.* trainable, the frozen parts' BatchNorm in eval mode
    (the direct path is timed on part of the run and extrapolated, and says so);
  * pre-training throughput: train mode, all parameters, batch 32, Adam, windows/s (over
    distinct windows, as an epoch sees them);
  * the largest |difference| between the two paths' eval-mode logits.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from decoder import training as T  # noqa: E402
from decoder.models import ATCNet  # noqa: E402
from decoder.models.fast_atcnet import accelerate  # noqa: E402

warnings.filterwarnings("ignore", message="Using padding='same' with even kernel lengths")

N_CHANS, N_TIMES, N_CLASSES = 16, 1750, 4
FT_WINDOWS, FT_EPOCHS, BATCH = 1296, 15, 32
TARGETS = {
    "latency_median_ms": 3.0,
    "latency_p99_ms": 10.0,
    "finetune_s": 10.0,
    "pretrain_wps": 1200.0,
    "pretrain_ratio": 5.0,
}


def pick_threads(arg: str) -> int:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if arg != "auto":
        return max(1, int(arg))
    # intra-op threads that have to share cores with other busy processes make every op wait for the
    # slowest thread (2 threads on 2 busy cores ran ~15x slower here), so use 1 on a loaded machine
    return cores if os.getloadavg()[0] < 0.5 else 1


def latency(net, n_calls: int, warmup: int = 20) -> tuple[float, float]:
    x = torch.randn(1, N_CHANS, N_TIMES)
    with torch.inference_mode():
        for _ in range(warmup):
            net(x)
        ts = np.empty(n_calls)
        for i in range(n_calls):
            t0 = time.perf_counter()
            net(x)
            ts[i] = time.perf_counter() - t0
    return float(np.median(ts) * 1e3), float(np.percentile(ts, 99) * 1e3)


def _epoch(model, net, data, labels, batches, frozen_bn, opt, prepared=None):
    """One decoder.training.run_epoch over ``batches``: the loop the app's trainer runs."""
    T.run_epoch(
        model,
        opt,
        data,
        labels,
        batches,
        device=torch.device("cpu"),
        n_classes=N_CLASSES,
        forward=net,
        frozen_bn=frozen_bn,
        prepared=prepared,
    )


def _setup(model, trainable, config):
    """decoder.training.train's set-up: trainable parameters, frozen BatchNorms, the paper's Adam."""
    T.set_trainable(model, trainable)
    frozen = T.frozen_batchnorms(model, trainable)
    opt = T.make_optimizer([p for p in model.parameters() if p.requires_grad], config)
    return frozen, opt


def pretrain_throughput(model, net, n_steps: int, cached: bool = False, warmup: int = 2) -> tuple[float, float]:
    """Windows/s for train-mode steps over all parameters (forward, backward, Adam, max-norm),
    through decoder.training.run_epoch; with ``cached`` the windows' input cache is built first
    (its seconds are returned apart: pre-training builds it once for its 500 epochs)."""
    torch.manual_seed(1)
    data = torch.randn((n_steps + warmup) * BATCH, N_CHANS, N_TIMES)
    labels = torch.randint(0, N_CLASSES, (len(data),))
    frozen, opt = _setup(model, None, T.PRETRAIN)
    t0 = time.perf_counter()
    prepared = net.prepare(data) if cached else None
    prep_s = time.perf_counter() - t0
    batches = T.index_batches(torch.randperm(len(data)), BATCH)
    _epoch(model, net, data, labels, batches[:warmup], frozen, opt, prepared)
    t0 = time.perf_counter()
    _epoch(model, net, data, labels, batches[warmup:], frozen, opt, prepared)
    return n_steps * BATCH / (time.perf_counter() - t0), prep_s


def finetune_time(
    model, net, data, labels, n_epochs: int, max_batches: int | None = None, cached: bool = False
) -> tuple[float, int, float]:
    """Seconds for n_epochs over the set (or for max_batches batches), the number of batches run and
    the seconds of building the input cache (part of the first figure; 0 without the cache),
    through decoder.training's fine-tuning set-up and run_epoch (only conv_block.* and max_norm_linears.*
    trainable, the BatchNorms outside conv_block in eval mode, fused Adam with weight decay). With
    ``cached`` the time includes building the windows' input cache."""
    frozen, opt = _setup(model, T.FINETUNE_TRAINABLE, T.FINETUNE)
    gen = torch.Generator().manual_seed(0)
    _epoch(model, net, data, labels, [torch.arange(BATCH)], frozen, opt)  # warm-up step (not timed)
    done = 0
    t0 = time.perf_counter()
    prepared = net.prepare(data) if cached else None
    prep_s = time.perf_counter() - t0
    for _ in range(n_epochs):
        batches = T.index_batches(torch.randperm(len(data), generator=gen), BATCH)
        if max_batches is not None:
            batches = batches[: max_batches - done]
        _epoch(model, net, data, labels, batches, frozen, opt, prepared)
        done += len(batches)
        if max_batches is not None and done >= max_batches:
            break
    return time.perf_counter() - t0, done, prep_s


def braindecode_model():
    try:
        from braindecode.models import ATCNet as BDATCNet  # noqa: N811
    except Exception:  # noqa: BLE001 - any import failure means "not available"
        return None, "not installed"
    wanted = dict(
        n_chans=N_CHANS,
        n_outputs=N_CLASSES,
        n_times=N_TIMES,
        sfreq=250,
        input_window_seconds=N_TIMES / 250,
        conv_block_n_filters=8,
        conv_block_kernel_length_1=266,
        conv_block_kernel_length_2=16,
        conv_block_pool_size_1=8,
        conv_block_pool_size_2=7,
        conv_block_depth_mult=2,
        conv_block_dropout=0.3,
        n_windows=15,
        att_head_dim=8,
        att_num_heads=2,
        att_dropout=0.5,
        att_drop_prob=0.5,
        tcn_depth=3,
        tcn_kernel_size=3,
        tcn_n_filters=12,
        tcn_dropout=0.3,
        tcn_drop_prob=0.3,
        max_norm_const=0.25,
    )
    accepted = inspect.signature(BDATCNet).parameters
    try:
        return BDATCNet(**{k: v for k, v in wanted.items() if k in accepted}), "installed"
    except Exception as exc:  # noqa: BLE001
        return None, f"could not build ({exc})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer calls/steps; fine-tuning extrapolated for both")
    ap.add_argument("--json", type=Path, help="also write the figures to this file")
    ap.add_argument("--threads", default="auto", help="torch intra-op threads (auto: all cores if idle, else 1)")
    args = ap.parse_args(argv)

    threads = pick_threads(args.threads)
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    load = os.getloadavg()
    print(
        f"torch {torch.__version__}, {threads} thread(s), {os.cpu_count()} CPUs, "
        f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
        + ("  (other processes are busy: timings are noisy)" if load[0] >= 0.5 else "")
    )

    n_lat = 100 if args.quick else 300
    n_lat_direct = 50 if args.quick else 300
    n_pre_direct, n_pre_fast = (2, 6) if args.quick else (5, 20)

    direct = ATCNet()
    fast = accelerate(direct)
    res: dict = {"threads": threads, "loadavg": load, "quick": args.quick}

    # ---- equality check
    direct.eval()
    x = torch.randn(8, N_CHANS, N_TIMES) * 3 + 1
    with torch.inference_mode():
        diff = float((direct(x) - fast(x)).abs().max())
        diff1 = float((direct(x[:1]) - fast(x[:1])).abs().max())
    res["max_abs_diff_eval"] = max(diff, diff1)
    print(f"max |direct - accelerated| on eval logits: {res['max_abs_diff_eval']:.2e} (batch 8 and single window)")

    # ---- inference latency
    res["latency_direct_ms"] = latency(direct, n_lat_direct)
    res["latency_fast_ms"] = latency(fast, n_lat)
    bd, bd_status = braindecode_model()
    res["braindecode"] = bd_status
    if bd is not None:
        bd.eval()
        res["latency_braindecode_ms"] = latency(bd, n_lat_direct)
    print("latency done", flush=True)

    # ---- pre-training throughput (fresh models so fine-tuning freezes don't leak in)
    m = ATCNet()
    res["pretrain_direct_wps"] = pretrain_throughput(m, m, n_pre_direct)[0]
    m = ATCNet()
    res["pretrain_fast_nocache_wps"] = pretrain_throughput(m, accelerate(m), n_pre_fast)[0]
    m = ATCNet()
    res["pretrain_fast_wps"], res["pretrain_prepare_s"] = pretrain_throughput(m, accelerate(m), n_pre_fast, True)
    if bd is not None:
        res["pretrain_braindecode_wps"] = pretrain_throughput(bd, bd, n_pre_direct)[0]
    print("pre-training done", flush=True)

    # ---- fine-tuning: 1296 windows x 15 epochs
    data = torch.randn(FT_WINDOWS, N_CHANS, N_TIMES)
    labels = torch.randint(0, N_CLASSES, (FT_WINDOWS,))
    total_batches = FT_EPOCHS * len(T.index_batches(torch.arange(FT_WINDOWS), BATCH))
    m = ATCNet()
    n_direct = 10 if args.quick else total_batches // FT_EPOCHS  # a few batches, or one epoch
    t, done, _ = finetune_time(m, m, data, labels, 1, max_batches=n_direct)
    res["finetune_direct_s"] = t * total_batches / done
    res["finetune_direct_note"] = f"extrapolated from {done} of {total_batches} batches"
    for key, cached in (("finetune_fast_nocache", False), ("finetune_fast", True)):
        m = ATCNet()
        if args.quick:
            t, done, prep_s = finetune_time(m, accelerate(m), data, labels, 2, cached=cached)
            res[f"{key}_s"] = prep_s + (t - prep_s) * total_batches / done  # the cache is built once
            res[f"{key}_note"] = f"extrapolated from {done} of {total_batches} batches"
        else:
            t, done, prep_s = finetune_time(m, accelerate(m), data, labels, FT_EPOCHS, cached=cached)
            res[f"{key}_s"] = t
            res[f"{key}_note"] = f"measured, all {done} batches"
        if cached:
            res["finetune_prepare_s"] = prep_s
    print("fine-tuning done", flush=True)

    # ---- report
    ld, lf = res["latency_direct_ms"], res["latency_fast_ms"]
    ratio_pre = res["pretrain_fast_wps"] / res["pretrain_direct_wps"]
    res["pretrain_ratio"] = ratio_pre
    met = {
        "latency_median_ms": lf[0] <= TARGETS["latency_median_ms"],
        "latency_p99_ms": lf[1] <= TARGETS["latency_p99_ms"],
        "finetune_s": res["finetune_fast_s"] <= TARGETS["finetune_s"],
        "pretrain_wps": res["pretrain_fast_wps"] >= TARGETS["pretrain_wps"],
        "pretrain_ratio": ratio_pre >= TARGETS["pretrain_ratio"],
        "max_abs_diff_eval": res["max_abs_diff_eval"] <= 1e-5,
    }
    res["targets"] = TARGETS
    res["met"] = met
    bdl = res.get("latency_braindecode_ms")
    bdp = res.get("pretrain_braindecode_wps")
    yes = {True: "yes", False: "NO"}
    fd, fn, ff = res["finetune_direct_s"], res["finetune_fast_nocache_s"], res["finetune_fast_s"]
    pd, pn, pf = res["pretrain_direct_wps"], res["pretrain_fast_nocache_wps"], res["pretrain_fast_wps"]
    q = "*" if args.quick else ""
    rows = [
        (
            "inference latency median (ms)",
            f"{ld[0]:.2f}",
            f"{lf[0]:.2f}",
            "",
            f"{bdl[0]:.2f}" if bdl else bd_status,
            f"{ld[0] / lf[0]:.1f}x",
            f"<= {TARGETS['latency_median_ms']:g}: {yes[met['latency_median_ms']]}",
        ),
        (
            "inference latency p99 (ms)",
            f"{ld[1]:.2f}",
            f"{lf[1]:.2f}",
            "",
            f"{bdl[1]:.2f}" if bdl else "",
            f"{ld[1] / lf[1]:.1f}x",
            f"<= {TARGETS['latency_p99_ms']:g}: {yes[met['latency_p99_ms']]}",
        ),
        (
            "fine-tune 1296 x 15 ep (s)",
            f"{fd:.1f}*",
            f"{fn:.1f}{q}",
            f"{ff:.1f}{q}",
            "",
            f"{fd / ff:.1f}x / {fn / ff:.1f}x",
            f"<= {TARGETS['finetune_s']:g}: {yes[met['finetune_s']]}",
        ),
        (
            "pre-training (windows/s)",
            f"{pd:.1f}",
            f"{pn:.1f}",
            f"{pf:.1f}",
            f"{bdp:.1f}" if bdp else "",
            f"{pf / pd:.1f}x / {pf / pn:.1f}x",
            f">= {TARGETS['pretrain_wps']:g}: {yes[met['pretrain_wps']]}",
        ),
    ]
    head = ("", "direct", "accelerated", "accel.+cache", "braindecode", "ratio vs direct / vs accel.", "target met")
    widths = [max(len(str(r[i])) for r in rows + [head]) for i in range(len(head))]
    line = "  ".join("-" * w for w in widths)
    print()
    print("  ".join(str(h).ljust(w) for h, w in zip(head, widths)))
    print(line)
    for r in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths)))
    print(line)
    print(
        f"* direct fine-tuning: {res['finetune_direct_note']}; accelerated: {res['finetune_fast_nocache_note']}; "
        f"with the input cache: {res['finetune_fast_note']} (building the cache included: "
        f"{res['finetune_prepare_s']:.2f} s)."
    )
    print(
        f"pre-training with the input cache: its build took {res['pretrain_prepare_s']:.2f} s for "
        f"{(n_pre_fast + 2) * BATCH} windows (once per run, not counted in windows/s)."
    )
    print(
        f"eval logits agree to {res['max_abs_diff_eval']:.1e} (target 1e-5: {yes[met['max_abs_diff_eval']]}); "
        f"{threads} thread(s); every path trains through decoder.training.run_epoch with its fused Adam."
    )
    if args.json:
        args.json.write_text(json.dumps(res, indent=2, default=float))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
