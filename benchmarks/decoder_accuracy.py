"""Decoder accuracy on real EEG: ATCNet (the app's decoder) against its peers, eegmmidb layout.

    python benchmarks/decoder_accuracy.py --data ../shared/data/eegmmidb --subjects S001 S002 S003 S004
        [--json FILE] [--epochs N] [--quick] [--dev] [--cache DIR]

Data (PhysioNet EEG Motor Movement/Imagery, any ``<folder>/Sxxx/SxxxRyy.edf``), per subject:
four classes as in the paper: L = imagined left fist (T1 of runs 4/8/12), R = imagined right
fist (T2 of 4/8/12), K = imagined both feet (T2 of runs 6/10/14), N = rest (T0 of all those
runs); T1 of runs 6/10/14 (both fists) is not used. The 16 channels of the app's montage are
picked by name and resampled 160 -> 250 Hz (:func:`decoder.edf_import.read_labelled_edf`),
then high-passed with the app's causal FIR (:func:`drivers.eeg.filters.highpass`) over each whole
run, exactly as live. One epoch per cue: ``--epoch-s`` seconds (default 4.0 s = 1000 samples)
from the cue onset (cues last 4.1-4.2 s).

Split: train on runs 4, 6, 8, 10; test on runs 12 and 14. The training set is balanced (N
epochs subsampled, seeded, to the size of the largest other class: about 15 epochs per class);
the test set keeps every epoch (about 7 per task class and 30 N; balanced accuracy is
insensitive to the imbalance, kappa is computed on all epochs). The test runs are read only
for the final scores: no training, early stopping or model choice sees them.

``--dev`` (how the settings were chosen) never reads runs 12 and 14 of any subject: two folds
within the training runs, runs 4 + 6 -> 8 + 10 and 8 + 10 -> 4 + 6 (each fold trains on one run
of each kind), predictions of both folds pooled; pre-training uses the other subjects' runs
4-10. The choices it led to (mean balanced accuracy over S001-S004 on --dev, every number
there carries about +-0.03 of seed-to-seed noise): fine-tuning for 60 epochs instead of the
paper's 15 (15: 0.41, 60: 0.52, 100: 0.54 with 5 networks; our data sets are ten times
smaller than the paper's, so 15 epochs are very few optimizer steps); an ensemble of 5
networks (seeds 0-4; single network 0.44-0.46, five 0.52); 40 pre-training epochs (100 epochs
overfit the other subjects: 0.43 vs 0.46); whole 4 s epochs rather than crops (3 s crops every
0.25/0.5 s or 2 s crops gave no gain, 0.41-0.46, at 3-5 times the cost); no Euclidean alignment
(``--align``: 0.53 vs 0.52, within noise, and not in the app); no 8-30 Hz band-pass for the
networks (``--net-band``: no gain).

Methods, same epochs and split:

1. ``ATCNet (subject only)``: the app's ATCNet (paper settings: F1 = 8, D = 2, Kc = 266 taps,
   pooling 8 and 7, TCN depth 3 with 12 filters, 2 attention heads, max-norm 0.25, Adam lr
   1e-3, weight decay 5e-4, batch 32) with ``n_times`` = the network input length. The paper's
   7 s windows give Tc = 31 steps after pooling and 15 sliding windows of Tw = 17; a shorter
   input keeps the paper's ratio Tw / Tc = 17/31: ``Tw = round(Tc * 17 / 31)``,
   ``n_windows = Tc - Tw + 1`` (4 s: Tc = 17, 9 windows of Tw = 9; printed).
2. ``ATCNet pre-trained + fine-tuned`` (the paper's recipe, :func:`decoder.training.pretrain` /
   :func:`decoder.training.finetune`): pre-trained on the other listed subjects (all their
   imagery runs 4-14, balanced per subject), then fine-tuned on this subject's training runs
   as the paper does (only the conv block and the heads trained, BatchNorms outside the conv
   block frozen, Adam lr 1e-3, weight decay 5e-4, batch 32), for ``--finetune-epochs``.
3. ``CSP+LDA``: 8-30 Hz band-pass (zero-phase FIR, MNE's defaults, on the high-passed run), MNE's
   multi-class CSP (8 components, log-variance features, mutual-information order) +
   scikit-learn's LDA (lsqr, Ledoit-Wolf shrinkage).
4. ``Riemann TS+LR``: same 8-30 Hz band, pyriemann ``Covariances("oas")`` ->
   ``TangentSpace`` (Riemannian mean) -> ``LogisticRegression``. Skipped (said so) when pyriemann
   is not importable.
   ``RiemannTS (app's decoder)`` (``--methods ts-app``, not in the default set): the same
   pipeline as the app runs it (``decoder.models.riemann``, on the whole epoch), its 8-30 Hz FIR
   (251 taps) applied inside each epoch rather than over the whole run. S001-S004, same split (mean balanced
   accuracy): 0.645, 0.613, 0.244, 0.666 (mean 0.542) against TS+LR's 0.607, 0.642, 0.244,
   0.697 (0.548): the same within noise.
5. ``EEGNet (subject only)``: EEGNet-v4 (F1 = 8, D = 2, F2 = 16, 64 taps, dropout 0.25),
   trained exactly like (1).

Every network method is an ensemble of ``--ensemble`` networks (seeds seed .. seed+k-1; for (2)
each has its own pre-training), class probabilities averaged. Optional crops (what the app's
sliding window does online): ``--crop-s`` shorter than ``--epoch-s`` trains on crops every
``--crop-step-s`` and averages a test epoch's probabilities over its crops; the classical
peers always use the whole epoch.

Result (full run, defaults, S001-S004, 2-core CPU shared with other jobs: 976 s), balanced
accuracy / kappa on runs 12 + 14:

    method                            S001        S002        S003        S004        mean
    ATCNet pre-trained + fine-tuned   0.612/+0.31 0.666/+0.32 0.486/+0.29 0.523/+0.42 0.572/+0.33
    ATCNet (subject only)             0.698/+0.44 0.557/+0.26 0.463/+0.20 0.680/+0.65 0.600/+0.39
    EEGNet (subject only)             0.480/+0.32 0.423/+0.17 0.461/+0.14 0.601/+0.56 0.491/+0.30
    CSP+LDA                           0.607/+0.46 0.573/+0.31 0.204/-0.04 0.724/+0.70 0.527/+0.36
    Riemann TS+LR                     0.607/+0.46 0.642/+0.43 0.244/+0.02 0.697/+0.69 0.548/+0.40

About 53 test epochs per subject (7-8 per task class): one subject's balanced accuracy carries
a standard error of about 0.07, the mean over four about 0.035, so the ranking of the top three
is not significant. The networks' kappa trails their balanced accuracy because they call
rest (N, 30 of the 53 test epochs) a task more often than the classical peers do.

Benchmark-only dependencies: scikit-learn and pyriemann (imported here, never by the decoder).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks._common import write_json  # noqa: E402
from decoder.alignment import align, reference_matrix  # noqa: E402
from decoder.edf_import import eegmmidb_describe, eegmmidb_event_map, eegmmidb_runs, read_labelled_edf  # noqa: E402
from drivers.eeg.filters import highpass  # noqa: E402
from protocols.markers import CLASSES  # noqa: E402

SFREQ = 250.0
CLASS_INDEX = {c: i for i, c in enumerate(CLASSES)}  # R, L, K, N -> 0..3
IMAGERY_RUNS = (4, 6, 8, 10, 12, 14)
TRAIN_RUNS = (4, 6, 8, 10)
TEST_RUNS = (12, 14)
#: --dev: two validation folds within the training runs (each holds one run of each kind)
DEV_FOLDS = [((4, 6), (8, 10)), ((8, 10), (4, 6))]
BAND = (8.0, 30.0)

M_ATC = "ATCNet (subject only)"
M_ATC_FT = "ATCNet pre-trained + fine-tuned"
M_CSP = "CSP+LDA"
M_TS = "Riemann TS+LR"
M_EEGNET = "EEGNet (subject only)"
M_TS_APP = "RiemannTS (app's decoder)"
METHODS = (M_ATC_FT, M_ATC, M_EEGNET, M_CSP, M_TS)
SHORT = {"atcnet-ft": M_ATC_FT, "atcnet": M_ATC, "eegnet": M_EEGNET, "csp": M_CSP, "ts": M_TS, "ts-app": M_TS_APP}


@dataclass
class Settings:
    """Defaults chosen on ``--dev`` (see the module docstring)."""

    epoch_s: float = 4.0
    crop_s: float = 4.0  # = epoch_s: no crops
    crop_step_s: float = 0.5
    epochs: int = 150  # subject-only networks (ATCNet, EEGNet)
    pretrain_epochs: int = 40
    finetune_epochs: int = 60  # paper: 15 on ten times more data
    lr: float = 1e-3  # paper
    weight_decay: float = 5e-4  # paper
    batch_size: int = 32  # paper
    seed: int = 0
    threads: int | None = None
    align: bool = False  # Euclidean alignment of the networks' input (not in the app)
    net_band: bool = False  # feed the networks the peers' 8-30 Hz band too (not in the app)
    ensemble: int = 5  # networks per method (seeds seed..seed+k-1), probabilities averaged

    @property
    def epoch_len(self) -> int:
        return int(round(self.epoch_s * SFREQ))

    @property
    def crop_len(self) -> int:
        return min(int(round(self.crop_s * SFREQ)), self.epoch_len)

    @property
    def crop_starts(self) -> list[int]:
        step = max(1, int(round(self.crop_step_s * SFREQ)))
        return list(range(0, self.epoch_len - self.crop_len + 1, step))


# ----------------------------------------------------------------------------- data


@dataclass
class RunData:
    run: int
    hp: np.ndarray  # (n_samples, 16) high-passed µV
    cues: list[tuple[int, int, str]] = field(default_factory=list)  # (start, stop, class)
    band: np.ndarray | None = None  # (n_samples, 16) 8-30 Hz, made on demand


def load_subject(folder: Path, subject: str, runs) -> dict[int, RunData]:
    files = eegmmidb_runs(folder, subject)
    out = {}
    for run in runs:
        if run not in files:
            raise SystemExit(f"{subject}: run {run} missing in {folder / subject}")
        imp = read_labelled_edf(files[run], eegmmidb_event_map(run), describe=eegmmidb_describe(run))
        hp = highpass(imp.data)
        cues = [(int(round(on * SFREQ)), int(round((on + dur) * SFREQ)), cls) for on, dur, cls in imp.cues()]
        out[run] = RunData(run, hp, cues)
    return out


def band_of(rd: RunData) -> np.ndarray:
    if rd.band is None:
        import mne

        rd.band = mne.filter.filter_data(rd.hp.T, SFREQ, BAND[0], BAND[1], verbose="error").T
    return rd.band


def epochs(runs: dict[int, RunData], which, length: int, band: bool = False):
    """X (n, 16, length) float32, y (n,), run (n,) of every cue of the given runs that is long enough."""
    X, y, r = [], [], []
    for run in which:
        rd = runs[run]
        sig = band_of(rd) if band else rd.hp
        for start, _stop, cls in rd.cues:
            if start + length <= len(sig):
                X.append(sig[start : start + length].T)
                y.append(CLASS_INDEX[cls])
                r.append(run)
    return np.asarray(X, np.float32), np.asarray(y, np.int64), np.asarray(r)


def balanced_indices(y: np.ndarray, seed: int) -> np.ndarray:
    """All epochs of R, L, K; N subsampled (seeded) to the largest of their counts."""
    n_idx = np.flatnonzero(y == CLASS_INDEX["N"])
    others = np.flatnonzero(y != CLASS_INDEX["N"])
    keep = max(np.bincount(y[others], minlength=4).max(), 1)
    rng = np.random.default_rng(seed)
    chosen = rng.choice(n_idx, size=min(keep, len(n_idx)), replace=False)
    return np.sort(np.concatenate([others, chosen]))


def crops(X: np.ndarray, starts, length: int) -> np.ndarray:
    """(n, C, T) -> (n * len(starts), C, length), crops of an epoch adjacent."""
    return np.ascontiguousarray(
        np.stack([X[:, :, s : s + length] for s in starts], axis=1).reshape(-1, X.shape[1], length)
    )


# ----------------------------------------------------------------------------- methods


def atcnet_hparams(n_times: int) -> dict:
    """The paper's ATCNet for an input of ``n_times`` samples (n_windows keeps Tw / Tc = 17 / 31)."""
    tc = n_times // 8 // 7
    tw = max(1, round(tc * 17 / 31))
    return dict(n_chans=16, n_outputs=4, n_times=n_times, n_windows=tc - tw + 1)


def _config(s: Settings, epochs: int, seed_offset: int = 0):
    from decoder.training import TrainConfig

    return TrainConfig(
        epochs=epochs,
        lr=s.lr,
        weight_decay=s.weight_decay,
        batch_size=s.batch_size,
        seed=s.seed + seed_offset,
        device="cpu",
        num_threads=s.threads,
    )


def _progress(tag: str, every: int):
    def cb(p):
        if p.epoch % every == 0 or p.epoch == p.epochs:
            print(f"    {tag}: {p.line()}", flush=True)

    return cb


def train_net(kind: str, X, y, s: Settings, epochs: int, tag: str, verbose: bool, seed: int):
    import torch

    from decoder.models.atcnet import ATCNet
    from decoder.models.eegnet import EEGNet
    from decoder.training import train

    torch.manual_seed(seed)
    model = (
        ATCNet(**atcnet_hparams(X.shape[2]))
        if kind == "atcnet"
        else EEGNet(n_chans=16, n_outputs=4, n_times=X.shape[2])
    )
    res = train(
        model,
        X,
        y,
        config=_config(s, epochs, seed - s.seed),
        phase=tag,
        progress=_progress(tag, max(1, epochs // 5)) if verbose else None,
    )
    return res.model


def predict_epochs(models, X: np.ndarray, s: Settings) -> np.ndarray:
    """Mean class probabilities over each epoch's crops (and over the models) -> class per epoch."""
    from decoder.training import predict_proba

    starts = s.crop_starts
    Xc = crops(X, starts, s.crop_len)
    p = np.mean([predict_proba(m, Xc) for m in models], axis=0)
    return p.reshape(len(X), len(starts), -1).mean(1).argmax(1)


def csp_lda(Xtr, ytr, Xte):
    from mne.decoding import CSP
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
    from sklearn.pipeline import make_pipeline

    clf = make_pipeline(
        CSP(n_components=8, reg=None, log=True, norm_trace=False),
        LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto"),
    )
    clf.fit(Xtr.astype(np.float64), ytr)
    return clf.predict(Xte.astype(np.float64))


def ts_lr_pipeline():
    """pyriemann ``Covariances("oas")`` -> ``TangentSpace`` (Riemannian mean) -> ``LogisticRegression``."""
    from pyriemann.estimation import Covariances
    from pyriemann.tangentspace import TangentSpace
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline

    return make_pipeline(Covariances("oas"), TangentSpace(metric="riemann"), LogisticRegression(C=1.0, max_iter=2000))


def riemann_ts_lr(Xtr, ytr, Xte):
    clf = ts_lr_pipeline()
    clf.fit(Xtr.astype(np.float64), ytr)
    return clf.predict(Xte.astype(np.float64))


def riemann_app(Xtr, ytr, Xte):
    """The app's Riemannian decoder (decoder/models/riemann.py) on the whole epoch: the same
    pipeline as :func:`riemann_ts_lr`, but its 8-30 Hz FIR runs inside each epoch (as online, in
    the window) instead of over the whole run; fed the high-passed epochs. (In the app it uses the
    last 2 s of its 7 s window, ``cov_samples``; here the whole 4 s epoch from the cue onset is
    the cue, so the whole epoch is used, as the other methods do.)"""
    from decoder.models.riemann import fit_riemann
    from decoder.training import predict_proba

    return predict_proba(fit_riemann(Xtr, ytr, cov_samples=None), Xte).argmax(1)


def have_pyriemann() -> bool:
    import importlib.util

    return importlib.util.find_spec("pyriemann") is not None


# ----------------------------------------------------------------------------- main


def score(y_true, y_pred) -> dict:
    from decoder.metrics import balanced_accuracy, cohen_kappa

    return {
        "balanced_accuracy": balanced_accuracy(y_true, y_pred, n_classes=4),
        "kappa": cohen_kappa(y_true, y_pred, n_classes=4),
    }


def pretrained_base(sub: str, subjects, data, used_runs, s: Settings, cache: Path | None, verbose: bool, seed: int):
    """ATCNet pre-trained on every subject but ``sub`` (their runs ``used_runs``, balanced per subject)."""
    import hashlib

    import torch

    from decoder.models.atcnet import ATCNet
    from decoder.training import pretrain

    others = [o for o in subjects if o != sub]
    hp = atcnet_hparams(s.crop_len)
    key = hashlib.sha1(
        repr(
            (
                others,
                used_runs,
                hp,
                s.epoch_len,
                s.crop_starts,
                s.pretrain_epochs,
                s.lr,
                s.weight_decay,
                s.batch_size,
                seed,
            )
            + ((s.align,) if s.align else ())
            + (("band",) if s.net_band else ())
        ).encode()
    ).hexdigest()[:16]
    path = cache / f"pretrain-{'-'.join(others)}-{key}.pt" if cache is not None else None
    if path is not None and path.exists():
        base = ATCNet(**hp)
        base.load_state_dict(torch.load(path, weights_only=True))
        print(f"    pre-trained model for {sub} loaded from {path}")
        return base.eval()
    Xo, yo = [], []
    for i, other in enumerate(others):
        Xa, ya, _ = epochs(data[other], used_runs, s.epoch_len, band=s.net_band)
        if s.align:
            Xa = align(Xa, reference_matrix(Xa))
        k = balanced_indices(ya, s.seed + 1 + i)
        Xo.append(crops(Xa[k], s.crop_starts, s.crop_len))
        yo.append(np.repeat(ya[k], len(s.crop_starts)))
    Xo, yo = np.concatenate(Xo), np.concatenate(yo)
    torch.manual_seed(seed)
    tag = f"{sub} pretrain on {'+'.join(others)}"
    base = pretrain(
        Xo,
        yo,
        config=_config(s, s.pretrain_epochs, seed - s.seed),
        model=ATCNet(**hp),
        progress=_progress(tag, max(1, s.pretrain_epochs // 5)) if verbose else None,
    ).model
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(base.state_dict(), path)
    return base


def run(args) -> dict:
    import mne

    s = args.settings
    folder = Path(args.data)
    subjects = [f"S{int(x.upper().lstrip('S')):03d}" for x in args.subjects]
    folds = DEV_FOLDS if args.dev else [(TRAIN_RUNS, TEST_RUNS)]
    methods = [SHORT[m] for m in args.methods] if args.methods else list(METHODS)
    for m in (M_TS, M_TS_APP):
        if m in methods and not have_pyriemann():
            print(f"pyriemann is not importable: {m} skipped (pip install pyriemann)")
            methods.remove(m)
    if M_ATC_FT in methods and len(subjects) < 2:
        print(f"{M_ATC_FT} needs at least two subjects (pre-training on the others): skipped")
        methods.remove(M_ATC_FT)
    cache = Path(args.cache) if args.cache else None

    mne.set_log_level("error")
    t0 = time.perf_counter()
    # --dev never reads runs 12 and 14 of any subject (pre-training then uses runs 4-10)
    used_runs = tuple(r for r in IMAGERY_RUNS if not (args.dev and r in TEST_RUNS))
    data = {sub: load_subject(folder, sub, used_runs) for sub in subjects}
    print(f"loaded {len(subjects)} subject(s) in {time.perf_counter() - t0:.1f} s")

    L, W = s.epoch_len, s.crop_len
    if W < L:
        crop = f"network crops {W / SFREQ:g} s ({W} samples) every {s.crop_step_s:g} s: {len(s.crop_starts)} per epoch"
    else:
        crop = "networks see the whole epoch (no crops)"
    print(f"epochs: {s.epoch_s:g} s ({L} samples at 250 Hz) from each cue onset; {crop}")
    hp = atcnet_hparams(W)
    tc = W // 56
    print(
        f"ATCNet n_times={W}: Tc={tc}, n_windows={hp['n_windows']}, Tw={tc - hp['n_windows'] + 1} "
        f"(paper: 1750 samples, Tc=31, 15 windows, Tw=17)"
    )
    split = " and ".join(f"train runs {tr} -> test runs {te}" for tr, te in folds)
    print(
        f"{split}{' (--dev: validation folds, runs 12 and 14 unread)' if args.dev else ''}; "
        f"epochs {s.epochs} (subject-only nets), pre-train {s.pretrain_epochs}, fine-tune {s.finetune_epochs}, "
        f"ensembles of {s.ensemble}{', Euclidean alignment' if s.align else ''}"
        f"{', 8-30 Hz band for the networks' if s.net_band else ''}"
    )

    results: dict[str, dict[str, dict]] = {}
    timings: dict[str, float] = {m: 0.0 for m in methods}
    for sub in subjects:
        runs = data[sub]
        truth: list[np.ndarray] = []
        preds: dict[str, list[np.ndarray]] = {m: [] for m in methods}
        bases = None
        print(f"\n{sub}:", flush=True)
        for train_runs, test_runs in folds:
            Xtr, ytr, _ = epochs(runs, train_runs, L, band=s.net_band)
            keep = balanced_indices(ytr, s.seed)
            Xtr, ytr = Xtr[keep], ytr[keep]
            Xte, yte, _ = epochs(runs, test_runs, L, band=s.net_band)
            A = reference_matrix(Xtr) if s.align else None  # from this subject's training epochs only
            truth.append(yte)
            counts_tr = dict(zip(CLASSES, np.bincount(ytr, minlength=4).tolist()))
            counts_te = dict(zip(CLASSES, np.bincount(yte, minlength=4).tolist()))
            print(
                f"  train runs {train_runs}: {len(ytr)} epochs {counts_tr}; test runs {test_runs}: "
                f"{len(yte)} epochs {counts_te}",
                flush=True,
            )
            Xtr_c = crops(align(Xtr, A), s.crop_starts, W)
            ytr_c = np.repeat(ytr, len(s.crop_starts))
            for m in methods:
                tm = time.perf_counter()
                if m in (M_CSP, M_TS):
                    Xb_tr, yb_tr, _ = epochs(runs, train_runs, L, band=True)
                    Xb_te, _, _ = epochs(runs, test_runs, L, band=True)
                    pred = (csp_lda if m == M_CSP else riemann_ts_lr)(Xb_tr[keep], yb_tr[keep], Xb_te)
                elif m == M_TS_APP:
                    Xh_tr, yh_tr, _ = epochs(runs, train_runs, L)
                    Xh_te, _, _ = epochs(runs, test_runs, L)
                    pred = riemann_app(Xh_tr[keep], yh_tr[keep], Xh_te)
                elif m in (M_ATC, M_EEGNET):
                    kind = "atcnet" if m == M_ATC else "eegnet"
                    models = [
                        train_net(kind, Xtr_c, ytr_c, s, s.epochs, f"{sub} {kind}", args.verbose, s.seed + k)
                        for k in range(s.ensemble)
                    ]
                    pred = predict_epochs(models, align(Xte, A), s)
                else:  # pre-trained on the others + fine-tuned (the paper's recipe)
                    from decoder.training import finetune

                    if bases is None:  # depend on the other subjects only: shared by the folds
                        bases = [
                            pretrained_base(sub, subjects, data, used_runs, s, cache, args.verbose, s.seed + k)
                            for k in range(s.ensemble)
                        ]
                    tag = f"{sub} finetune"
                    models = [
                        finetune(
                            base,
                            Xtr_c,
                            ytr_c,
                            config=_config(s, s.finetune_epochs, k),
                            progress=_progress(tag, max(1, s.finetune_epochs // 3)) if args.verbose else None,
                        ).model
                        for k, base in enumerate(bases)
                    ]
                    pred = predict_epochs(models, align(Xte, A), s)
                preds[m].append(pred)
                dt = time.perf_counter() - tm
                timings[m] += dt
                if args.verbose or len(folds) > 1:
                    r = score(yte, pred)
                    print(
                        f"    {m:34s} bacc {r['balanced_accuracy']:.3f}  kappa {r['kappa']:+.3f}  ({dt:.0f} s)",
                        flush=True,
                    )
        results[sub] = {}
        y_all = np.concatenate(truth)
        for m in methods:
            results[sub][m] = r = score(y_all, np.concatenate(preds[m]))
            print(
                f"  {m:34s} bacc {r['balanced_accuracy']:.3f}  kappa {r['kappa']:+.3f}"
                + ("  (both folds pooled)" if len(folds) > 1 else ""),
                flush=True,
            )

    print_table(results, methods)
    print("\ntime per method (all subjects): " + ", ".join(f"{m} {t:.0f} s" for m, t in timings.items()))
    print(f"elapsed {time.perf_counter() - t0:.1f} s")
    return results


def print_table(results: dict, methods) -> None:
    subs = list(results)
    w = max(len(m) for m in methods)
    print(f"\n{'balanced accuracy / kappa':{w}s} " + " ".join(f"{s:>13s}" for s in subs) + f" {'mean':>13s}")
    for m in methods:
        cells, bs, ks = [], [], []
        for sub in subs:
            r = results[sub][m]
            bs.append(r["balanced_accuracy"])
            ks.append(r["kappa"])
            cells.append(f"{r['balanced_accuracy']:.3f}/{r['kappa']:+.2f}")
        cells.append(f"{np.mean(bs):.3f}/{np.mean(ks):+.2f}")
        print(f"{m:{w}s} " + " ".join(f"{c:>13s}" for c in cells))
    print("(chance: balanced accuracy 0.250, kappa 0)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", required=True, help="eegmmidb-layout folder (<DIR>/S001/S001R04.edf)")
    ap.add_argument("--subjects", nargs="+", required=True, help="e.g. S001 S002 S003 S004")
    ap.add_argument("--json", help="write {subject: {method: {balanced_accuracy, kappa}}} here")
    d = Settings()
    ap.add_argument(
        "--epochs", type=int, help=f"training epochs of the subject-only networks (default {d.epochs}; --quick 8)"
    )
    ap.add_argument("--pretrain-epochs", type=int, help=f"pre-training epochs (default {d.pretrain_epochs}; --quick 8)")
    ap.add_argument(
        "--finetune-epochs", type=int, help=f"fine-tuning epochs (default {d.finetune_epochs}, paper 15; --quick 8)"
    )
    ap.add_argument(
        "--ensemble", type=int, help=f"networks per method, probabilities averaged (default {d.ensemble}; --quick 1)"
    )
    ap.add_argument("--epoch-s", type=float, default=d.epoch_s, help="epoch length from the cue onset (s)")
    ap.add_argument("--crop-s", type=float, help="network input length (s; default: the epoch, no crops)")
    ap.add_argument("--crop-step-s", type=float, default=d.crop_step_s, help="crop spacing (s)")
    ap.add_argument("--lr", type=float, default=Settings.lr)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    ap.add_argument("--methods", nargs="+", choices=sorted(SHORT), help="subset of methods")
    ap.add_argument("--align", action="store_true", help="Euclidean alignment of the networks' input")
    ap.add_argument("--net-band", action="store_true", help="8-30 Hz band-pass for the networks too")
    ap.add_argument("--quick", action="store_true", help="few epochs, for a smoke test (minutes)")
    ap.add_argument(
        "--dev", action="store_true", help="validation mode: folds 4,6 -> 8,10 and 8,10 -> 4,6 (runs 12, 14 never read)"
    )
    ap.add_argument("--cache", help="folder to keep pre-trained models in (reused when settings match)")
    ap.add_argument("--verbose", "-v", action="store_true", help="print training progress")
    args = ap.parse_args(argv)

    def pick(value, default, quick):
        return value if value is not None else (quick if args.quick else default)

    args.settings = Settings(
        epoch_s=args.epoch_s,
        crop_s=args.crop_s if args.crop_s is not None else args.epoch_s,
        crop_step_s=args.crop_step_s,
        epochs=pick(args.epochs, d.epochs, 8),
        pretrain_epochs=pick(args.pretrain_epochs, d.pretrain_epochs, 8),
        finetune_epochs=pick(args.finetune_epochs, d.finetune_epochs, 8),
        lr=args.lr,
        seed=args.seed,
        threads=args.threads,
        align=args.align,
        net_band=args.net_band,
        ensemble=pick(args.ensemble, d.ensemble, 1),
    )
    results = run(args)
    write_json(args.json, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
