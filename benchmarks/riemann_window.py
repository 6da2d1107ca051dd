"""Which part of the app's 7 s window the Riemannian decoder should use, on real EEG.

    python benchmarks/riemann_window.py --data ../shared/data/eegmmidb --subjects S001 ... S012
        [--cov-samples all 1000 750 500 375] [--json FILE]

Windows exactly as the app cuts them (:func:`decoder.windows.extract`: 7 s, labelled with the cue
at the last sample, one every second, the first of each cue left out) from the eegmmidb imagery
runs 4, 6, 8, 10 (runs 12 and 14 are never read: they stay for the final benchmarks). Two folds
within a subject: runs 4 + 6 -> 8 + 10 and 8 + 10 -> 4 + 6 (subjects without feet runs, such as
S009-S024 of ``../shared``: 4 -> 8 and 8 -> 4), training windows balanced; predictions of both
folds pooled; balanced accuracy over the classes present (three classes: chance 1/3, four: 1/4).

For each ``--cov-samples`` value ("all": the whole window) :func:`decoder.models.riemann.fit_riemann`
uses only the window's last that many samples for the covariance. The default
(``COV_SAMPLES`` = 500, 2 s) was chosen on S001-S012 and checked on S013-S024 (numbers in
``decoder/models/riemann.py``). Any eegmmidb-layout folder and subject list work.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from decoder import windows as W  # noqa: E402
from decoder.edf_import import eegmmidb_event_map, eegmmidb_runs, read_labelled_edf  # noqa: E402
from decoder.metrics import balanced_accuracy  # noqa: E402
from decoder.models.riemann import fit_riemann  # noqa: E402
from decoder.training import predict_proba  # noqa: E402
from drivers.eeg.filters import highpass  # noqa: E402


def run_windows(folder: Path, subject: str, run: int):
    imp = read_labelled_edf(eegmmidb_runs(folder, subject)[run], eegmmidb_event_map(run))
    X, y, *_ = W.extract(highpass(imp.data), imp.annotations, imp.sfreq)
    return X, y


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "eegmmidb")
    ap.add_argument("--subjects", nargs="+", required=True)
    ap.add_argument("--cov-samples", nargs="+", default=["all", "1000", "750", "500", "375"])
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    lengths = [None if v == "all" else int(v) for v in args.cov_samples]
    names = ["all" if v is None else str(v) for v in lengths]
    results: dict[str, dict[str, float]] = {}
    for sub in args.subjects:
        files = eegmmidb_runs(args.data, sub)
        runs = [r for r in (4, 6, 8, 10) if r in files]
        data = {r: run_windows(args.data, sub, r) for r in runs}
        folds = [((4, 6), (8, 10)), ((8, 10), (4, 6))] if {4, 6, 8, 10} <= set(runs) else [((4,), (8,)), ((8,), (4,))]
        results[sub] = {}
        for name, length in zip(names, lengths):
            truth, pred = [], []
            for tr, te in folds:
                Xtr = np.concatenate([data[r][0] for r in tr])
                ytr = np.concatenate([data[r][1] for r in tr])
                keep = W.balance_indices(ytr, None, 0)
                model = fit_riemann(Xtr[keep], ytr[keep], cov_samples=length)
                Xte = np.concatenate([data[r][0] for r in te])
                truth.append(np.concatenate([data[r][1] for r in te]))
                pred.append(predict_proba(model, Xte).argmax(1))
            results[sub][name] = balanced_accuracy(np.concatenate(truth), np.concatenate(pred))
        print(sub, "  ".join(f"{n}: {results[sub][n]:.3f}" for n in names), flush=True)
    means = {n: float(np.mean([results[s][n] for s in results])) for n in names}
    print("mean", "  ".join(f"{n}: {means[n]:.3f}" for n in names))
    if args.json:
        args.json.write_text(json.dumps({"subjects": results, "mean": means}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
