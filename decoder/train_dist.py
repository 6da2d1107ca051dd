"""Data-parallel pre-training of ATCNet with torch.distributed (one process per GPU or CPU share).

Usage::

    torchrun --nproc_per_node 2 -m decoder.train_dist --windows windows.npz --out model.pt \\
        [--epochs 500 --seed 0 --batch-size 32 --lr 1e-3 --weight-decay 5e-4 \\
         --hparams '{"n_windows": 15}' --num-threads 1 --device cpu]

(``python -m torch.distributed.run ...`` is the same launcher; started without a launcher it
runs as a single process.) ``windows.npz`` holds ``X`` (n, C, T) float32 and ``y`` (n,) int64,
optionally ``X_val`` / ``y_val``.

* Backend: NCCL when CUDA is used (each process on ``cuda:LOCAL_RANK``), gloo on CPU.
* Batches: ``--batch-size`` is the GLOBAL batch (default 32, the paper's). Each of the W
  processes takes ``batch_size // W`` windows per step, and DDP averages the gradients, so one
  optimizer step sees ``(batch_size // W) * W`` windows, the paper's 32 with W = 1, 2, 4, 8, 16.
  (BatchNorm statistics are per process, over its share of the batch; the running statistics
  are rank 0's, broadcast by DDP at every forward pass.)
* Shuffling: :class:`~torch.utils.data.DistributedSampler` seeded with ``--seed`` and
  ``set_epoch`` every epoch; every rank gets the same number of windows (the sampler pads by
  repeating a few). The model is built from ``--seed`` identically on every rank; dropout is
  seeded per rank.
* The epoch itself is :func:`decoder.training.run_epoch`, the one :func:`decoder.training.train`
  uses; loss and balanced accuracy are summed over all ranks.
* Every rank prints its share of windows; rank 0 prints one progress line per epoch and writes
  ``--out`` as a model file (:func:`decoder.model_files.save_model`: architecture, weights,
  channel names, sampling rate; history, config and world size in its metadata), loadable
  with :func:`decoder.model_files.load_model`.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel as DDP
from torch.utils.data import DistributedSampler

from decoder.metrics import balanced_accuracy
from decoder.training import (
    MIN_PER_CLASS,
    N_CLASSES,
    EpochStats,
    Progress,
    TrainConfig,
    TrainingError,
    _predict_logits,
    build_model,
    check_training_data,
    forward_module,
    index_batches,
    make_optimizer,
    run_epoch,
)


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m decoder.train_dist", description=__doc__.split("\n")[0])
    ap.add_argument("--windows", required=True, help=".npz with X (n,C,T) float32, y (n,) int64 [, X_val, y_val]")
    ap.add_argument("--out", required=True, help="output model file (.pt)")
    ap.add_argument(
        "--channel-names",
        default=None,
        metavar="A,B,...",
        help="input channel names in order (default: the 16-channel montage for 16 channels)",
    )
    ap.add_argument("--epochs", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch-size", type=int, default=32, help="global batch over all processes (default 32)")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--weight-decay", type=float, default=5e-4)
    ap.add_argument("--n-classes", type=int, default=N_CLASSES)
    ap.add_argument("--min-per-class", type=int, default=MIN_PER_CLASS)
    ap.add_argument("--hparams", default="{}", help="JSON of extra ATCNet constructor arguments")
    ap.add_argument("--num-threads", type=int, default=None, help="torch threads per process")
    ap.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    return ap.parse_args(argv)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _init(device_arg: str | None) -> tuple[int, int, int, torch.device]:
    if "RANK" not in os.environ:  # not started by torchrun: a world of one
        os.environ.update(
            RANK="0", WORLD_SIZE="1", LOCAL_RANK="0", MASTER_ADDR="127.0.0.1", MASTER_PORT=str(_free_port())
        )
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local = int(os.environ.get("LOCAL_RANK", rank))
    use_cuda = (device_arg or ("cuda" if torch.cuda.is_available() else "cpu")).startswith("cuda")
    if use_cuda:
        torch.cuda.set_device(local)
        device = torch.device("cuda", local)
    else:
        device = torch.device("cpu")
    dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    return rank, world, local, device


def _load(path: str):
    with np.load(path) as f:
        X, y = f["X"], f["y"]
        X_val = f["X_val"] if "X_val" in f else None
        y_val = f["y_val"] if "y_val" in f else None
    return X, y, X_val, y_val


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.num_threads:
        torch.set_num_threads(args.num_threads)
    try:
        hparams = json.loads(args.hparams)
        if not isinstance(hparams, dict):
            raise ValueError("not a JSON object")
    except ValueError as e:
        print(f"error: --hparams must be a JSON object: {e}", file=sys.stderr)
        return 2
    try:
        X, y, X_val, y_val = _load(args.windows)
        check_training_data(X, y, n_classes=args.n_classes, min_per_class=args.min_per_class)
        if X_val is not None:
            check_training_data(X_val, y_val, n_classes=args.n_classes, min_per_class=1, what="validation")
    except (OSError, KeyError, TrainingError) as e:
        print(f"error: {args.windows}: {e}", file=sys.stderr)
        return 2

    rank, world, _local, device = _init(args.device)
    try:
        return _train(args, hparams, X, y, X_val, y_val, rank, world, device)
    finally:
        dist.destroy_process_group()


def _train(args, hparams, X, y, X_val, y_val, rank, world, device) -> int:
    n_classes = args.n_classes
    config = TrainConfig(
        epochs=args.epochs,
        lr=args.lr,
        weight_decay=args.weight_decay,
        batch_size=args.batch_size,
        seed=args.seed,
        device=str(device),
        num_threads=args.num_threads,
    )
    Xt = torch.from_numpy(np.ascontiguousarray(X, dtype=np.float32))
    yt = torch.from_numpy(np.ascontiguousarray(y, dtype=np.int64))
    model = build_model(X.shape[1], X.shape[2], n_classes, seed=args.seed, **hparams).to(device)
    torch.manual_seed(args.seed + 1_000_003 * (rank + 1))  # dropout differs between ranks
    forward = DDP(forward_module(model), device_ids=[device.index] if device.type == "cuda" else None)
    optimizer = make_optimizer(model.parameters(), config)
    sampler = DistributedSampler(
        range(len(Xt)), num_replicas=world, rank=rank, shuffle=True, seed=args.seed, drop_last=False
    )
    per_batch = max(1, args.batch_size // world)
    print(
        f"rank {rank}/{world}: {len(sampler)} of {len(Xt)} windows per epoch on {device}, "
        f"{per_batch} per step (global batch {per_batch * world})",
        flush=True,
    )

    history: list[Progress] = []
    t0 = time.perf_counter()
    epoch_times = []
    for epoch in range(args.epochs):
        te = time.perf_counter()
        sampler.set_epoch(epoch)
        batches = index_batches(list(sampler), per_batch)
        stats = run_epoch(model, optimizer, Xt, yt, batches, device=device, n_classes=n_classes, forward=forward)
        tot = stats.as_tensor().to(device)
        dist.all_reduce(tot)
        stats = EpochStats.from_tensor(tot, n_classes)
        if rank == 0:
            val = None
            if X_val is not None:
                logits = _predict_logits(model, forward.module, X_val, 256, device)
                val = balanced_accuracy(y_val, logits.argmax(1).numpy(), n_classes=n_classes)
            epoch_times.append(time.perf_counter() - te)
            p = Progress(
                epoch=epoch + 1,
                epochs=args.epochs,
                loss=stats.loss,
                train_accuracy=stats.balanced_accuracy,
                val_accuracy=val,
                elapsed_s=time.perf_counter() - t0,
                eta_s=float(np.mean(epoch_times)) * (args.epochs - epoch - 1),
                phase="pretrain",
            )
            history.append(p)
            print(p.line(), flush=True)
    if rank == 0:
        model.eval()
        from drivers.eeg.unicorn import CHANNEL_NAMES

        from .model_files import save_model

        n_chans = int(model.hparams["n_chans"])
        names = (
            args.channel_names.split(",")
            if args.channel_names
            else list(CHANNEL_NAMES)
            if n_chans == len(CHANNEL_NAMES)
            else [f"ch{i + 1}" for i in range(n_chans)]
        )
        save_model(
            Path(args.out),
            model,
            channel_names=names,
            meta={"history": [h.to_dict() for h in history], "config": config.to_dict(), "world_size": world},
        )
        print(
            f"wrote {args.out} ({args.epochs} epochs, {world} processes, {time.perf_counter() - t0:.1f} s)", flush=True
        )
    dist.barrier()
    return 0


if __name__ == "__main__":
    sys.exit(main())
