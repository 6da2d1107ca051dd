"""Sliding windows and their labels (SPEC.md "Signal processing").

A window is 7 s (1750 samples) of the high-passed 16-channel signal; the window "ending at
sample t" covers t-1749..t and the next one ends 250 samples (1 s) later. Its label is the
cue shown at its last sample. For training and validation the first window of every cue is
left out (the participant's delayed response), and a window that reaches into a gap (NaN),
before the recording's first sample, or past a cue into rest is not used.

The grid of window ends in a recording is anchored at its first cue onset: ends fall at
``onset + 250 k + 249``. A 7 s cue therefore holds exactly 7 window ends whatever the
sub-sample timing jitter of the onset markers (< 1 s), and 6 after the first is excluded.
Online the grid is the stream's own (a window every 250 samples); labels follow the same rule.

Balancing: N is cued three times as often as each of R, L and K; :func:`balance` keeps, within
each run, as many windows of every class as the rarest class has (seeded choice). On the
paper's protocol this gives its counts: 432 windows per dataset (4 classes x 18 cues x 6
windows), 8640 for two participants' 10 datasets, 1296 for one participant's 3 datasets
(:func:`paper_counts` reproduces them from the protocol files).

Splits are by run, dataset or day (:meth:`WindowSet.split`), never by window: overlapping
windows share 6 s of EEG, so a window-level split would put the same EEG on both sides.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocols import markers as mk

SFREQ = 250.0
WINDOW = 1750  #: samples per window (7 s)
STEP = 250  #: samples between consecutive window ends (1 s)
CLASS_INDEX = {c: i for i, c in enumerate(mk.CLASSES)}


class WindowError(ValueError):
    """Input that cannot give labelled windows (no markers, too short, ...)."""


@dataclass(frozen=True)
class Cue:
    """One cue span of a recording: samples ``start`` .. ``stop - 1`` showed class ``cls``."""

    start: int  #: first sample of the cue
    stop: int  #: one past its last sample
    cls: str


def cues_from_annotations(annotations, sfreq: float, n_samples: int) -> list[Cue]:
    """Cue spans from a recording's markers.

    ``cue/X`` opens a cue; ``cue/end``, the next ``cue/X``, ``rest``, ``run/end`` or
    ``run/abort`` closes it; an unclosed cue ends with the recording.

    Parameters
    ----------
    annotations : iterable of (float, float, str)
        ``(onset s, duration s, text)`` from the start of the recording; other texts are ignored.
    sfreq : float
        Sampling rate (Hz) that turns onsets into sample indices.
    n_samples : int
        Length of the recording: cues are cut there.

    Returns
    -------
    list of Cue
        In time order.
    """
    closers = {mk.CUE_END, mk.REST, mk.RUN_END, "run/abort"}
    # at one sample a closer comes before an opener (``cue/end`` then ``cue/R``)
    events = sorted(
        ((int(round(onset * sfreq)), mk.parse_cue(text) is not None, text) for onset, _dur, text in annotations),
        key=lambda e: e[:2],
    )
    cues: list[Cue] = []
    open_cls, open_at = None, 0
    for sample, _opener, text in events:
        cls = mk.parse_cue(text)
        if cls is None and text not in closers:
            continue
        if open_cls is not None and sample > open_at:
            cues.append(Cue(open_at, min(sample, n_samples), open_cls))
        open_cls, open_at = (cls, sample) if cls is not None else (None, 0)
    if open_cls is not None and n_samples > open_at:
        cues.append(Cue(open_at, n_samples, open_cls))
    return cues


@dataclass
class ExtractReport:
    """What :func:`extract` found and left out (window counts)."""

    n_cues: int = 0
    n_windows: int = 0
    excluded_first: int = 0
    no_history: int = 0  #: windows starting before the recording
    with_gaps: int = 0  #: windows reaching into missing samples


def window_ends(cues: list[Cue], n_samples: int, length: int = WINDOW, step: int = STEP):
    """Every grid window whose last sample lies in a cue (the grid is anchored at the first cue).

    Parameters
    ----------
    cues : list of Cue
        The recording's cues (:func:`cues_from_annotations`).
    n_samples : int
        Length of the recording.
    length : int
        Window length in samples (not used by the grid itself).
    step : int
        Samples between consecutive window ends.

    Returns
    -------
    ends, cue_index : numpy.ndarray
        int64: the last sample of each window and the index of its cue in ``cues``.
    """
    if not cues:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    anchor = cues[0].start
    ends, owner = [], []
    for i, cue in enumerate(cues):
        k0 = -((anchor + step - 1 - cue.start) // step)  # first k with anchor+step*k+step-1 >= start
        e = anchor + step * k0 + step - 1
        while e < min(cue.stop, n_samples):
            ends.append(e)
            owner.append(i)
            e += step
    return np.asarray(ends, np.int64), np.asarray(owner, np.int64)


def extract(
    filtered: np.ndarray,
    annotations,
    sfreq: float = SFREQ,
    *,
    length: int = WINDOW,
    step: int = STEP,
    exclude_first: bool = True,
):
    """Labelled windows of one recording's high-passed signal.

    Parameters
    ----------
    filtered : numpy.ndarray
        ``(n_samples, n_channels)``, NaN where samples are missing.
    annotations : iterable of (float, float, str)
        The recording's markers (onset s, duration s, text).
    sfreq : float
        Sampling rate (Hz).
    length, step : int
        Window length and the samples between window ends (1750, 250).
    exclude_first : bool
        Leave out the first window of every cue (the delayed response; True for training and
        validation).

    Returns
    -------
    X : numpy.ndarray
        float32 ``(n, n_channels, length)``.
    y : numpy.ndarray
        int64 class indices into ``protocols.markers.CLASSES``.
    ends, cue_index : numpy.ndarray
        The last sample of each window and the index of its cue.
    report : ExtractReport
        The windows left out and why.

    Raises
    ------
    WindowError
        A signal that is not 2-d, or a recording without cue markers.
    """
    filtered = np.asarray(filtered)
    if filtered.ndim != 2:
        raise WindowError(f"expected (samples, channels), got shape {filtered.shape}")
    n = filtered.shape[0]
    cues = cues_from_annotations(annotations, sfreq, n)
    if not cues:
        raise WindowError("the recording has no cue markers (cue/R, cue/L, cue/K, cue/N), so no window has a label")
    ends, owner = window_ends(cues, n, length, step)
    rep = ExtractReport(n_cues=len(cues))
    keep = np.ones(len(ends), bool)
    if exclude_first and len(ends):
        first = np.r_[True, owner[1:] != owner[:-1]]
        rep.excluded_first = int(first.sum())
        keep &= ~first
    no_hist = ends - length + 1 < 0
    rep.no_history = int((no_hist & keep).sum())
    keep &= ~no_hist
    bad = ~np.isfinite(filtered).all(axis=1)
    if bad.any():
        cum = np.r_[0, np.cumsum(bad)]
        e = ends[keep]
        n_bad = cum[e + 1] - cum[np.maximum(e - length + 1, 0)]
        gap = np.zeros(len(ends), bool)
        gap[np.flatnonzero(keep)] = n_bad > 0
        rep.with_gaps = int(gap.sum())
        keep &= ~gap
    ends, owner = ends[keep], owner[keep]
    rep.n_windows = len(ends)
    if len(ends):
        view = np.lib.stride_tricks.sliding_window_view(filtered, length, axis=0)  # (n-L+1, C, L)
        X = view[ends - length + 1].astype(np.float32)
    else:
        X = np.zeros((0, filtered.shape[1], length), np.float32)
    y = np.array([CLASS_INDEX[cues[i].cls] for i in owner], np.int64)
    return X, y, ends, owner, rep


@dataclass
class WindowSet:
    """Windows with their labels and where each came from (for splits by run/dataset/day)."""

    X: np.ndarray  #: float32 (n, channels, samples)
    y: np.ndarray  #: int64 class index into ``protocols.markers.CLASSES``
    groups: dict[str, np.ndarray] = field(default_factory=dict)  #: "run", "dataset", "day", ... per window
    ends: np.ndarray | None = None  #: last sample of each window in its recording
    channel_names: list[str] | None = None

    def __len__(self) -> int:
        return len(self.y)

    def counts(self) -> dict[str, int]:
        """Windows per class symbol."""
        return {c: int((self.y == i).sum()) for i, c in enumerate(mk.CLASSES)}

    def select(self, mask) -> WindowSet:
        """The windows picked by a boolean mask or an index array."""
        idx = np.flatnonzero(mask) if np.asarray(mask).dtype == bool else np.asarray(mask)
        return WindowSet(
            self.X[idx],
            self.y[idx],
            {k: v[idx] for k, v in self.groups.items()},
            None if self.ends is None else self.ends[idx],
            self.channel_names,
        )

    def split(self, by: str, test_values) -> tuple[WindowSet, WindowSet]:
        """(train, test): test holds the windows whose ``by`` group is in ``test_values``."""
        if by not in self.groups:
            raise KeyError(f"windows carry no {by!r} group (have {', '.join(self.groups) or 'none'})")
        test = np.isin(self.groups[by], list(test_values))
        return self.select(~test), self.select(test)

    @staticmethod
    def concat(sets: list[WindowSet]) -> WindowSet:
        """One set of the windows of ``sets`` (the groups they all carry); WindowError if empty."""
        sets = [s for s in sets if len(s)]
        if not sets:
            raise WindowError("no windows")
        keys = set.intersection(*(set(s.groups) for s in sets))
        return WindowSet(
            np.concatenate([s.X for s in sets]),
            np.concatenate([s.y for s in sets]),
            {k: np.concatenate([s.groups[k] for s in sets]) for k in sorted(keys)},
            None if any(s.ends is None for s in sets) else np.concatenate([s.ends for s in sets]),
            sets[0].channel_names,
        )


def balance_indices(y: np.ndarray, groups: np.ndarray | None, seed: int = 0) -> np.ndarray:
    """Indices keeping, within each group, the rarest present class's count of every class.

    Parameters
    ----------
    y : numpy.ndarray
        Class of each window.
    groups : numpy.ndarray or None
        Group of each window (run, dataset, ...); None: one group.
    seed : int
        Seeds the choice of the windows kept.

    Returns
    -------
    numpy.ndarray
        Sorted indices into ``y``.
    """
    rng = np.random.default_rng(seed)
    y = np.asarray(y)
    groups = np.zeros(len(y), np.int64) if groups is None else np.asarray(groups)
    keep = []
    for g in np.unique(groups):
        in_g = np.flatnonzero(groups == g)
        per = [in_g[y[in_g] == c] for c in np.unique(y[in_g])]
        m = min(len(p) for p in per)
        for p in per:
            keep.append(np.sort(rng.choice(p, m, replace=False)) if len(p) > m else p)
    return np.sort(np.concatenate(keep)) if keep else np.zeros(0, np.int64)


def balance(ws: WindowSet, by: str | None = "run", seed: int = 0) -> WindowSet:
    """``ws`` balanced within each ``by`` group (None: over all windows); see :func:`balance_indices`."""
    return ws.select(balance_indices(ws.y, ws.groups.get(by) if by else None, seed))


# ---------------------------------------------------------------- the paper's counts


def planned_annotations(run, sfreq: float = SFREQ, lead_s: float = 5.0) -> tuple[list, int]:
    """The markers a recording of a planned run carries (onsets as scheduled), and its length.

    The recording starts at get-ready, ``lead_s`` before the first cue, as in the app.
    """
    ann, t = [], lead_s
    for cue in run.schedule.cues:
        ann.append((lead_s + cue.onset, 0.0, mk.cue_marker(cue.cls)))
        t = lead_s + cue.onset + cue.duration
        ann.append((t, 0.0, mk.CUE_END))
    return ann, int(round((t + 1.0) * sfreq))


def count_planned(runs, sfreq: float = SFREQ, seed: int = 0) -> dict:
    """Balanced window counts for planned runs, as :func:`extract` + :func:`balance` give them."""
    ys, groups = [], []
    for i, run in enumerate(runs):
        ann, n = planned_annotations(run, sfreq)
        _X, y, *_ = extract(np.zeros((n, 1), np.float32), ann, sfreq)
        ys.append(y)
        groups.append(np.full(len(y), i))
    y, g = np.concatenate(ys), np.concatenate(groups)
    kept = y[balance_indices(y, g, seed)]
    return {"total": int(len(kept)), **{c: int((kept == i).sum()) for i, c in enumerate(mk.CLASSES)}}


def paper_counts(seed: int = 0) -> dict[str, int]:
    """Window counts on the paper's protocol files: per dataset, pre-training, fine-tuning."""
    from protocols.schedule import build_day
    from protocols.schema import load_named

    day0 = build_day(load_named("paper-day0"), seed=seed)
    dayn = build_day(load_named("paper-dayN"), seed=seed)
    calib0 = [r for r in day0.runs if r.phase_kind == "calibration"]
    calibn = [r for r in dayn.runs if r.phase_kind == "calibration"]
    first_block = [r for r in calib0 if r.block == calib0[0].block]
    return {
        "per_dataset": count_planned(first_block)["total"],
        "pretrain_two_participants": 2 * count_planned(calib0)["total"],
        "finetune_day_n": count_planned(calibn)["total"],
    }
