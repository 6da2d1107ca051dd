"""Classification metrics of the paper and of the field.

* :func:`balanced_accuracy` is the paper's accuracy: ``(1/n) sum_i TP_i / l_i`` over the
  n = 4 classes, the mean per-class recall (SPEC.md "Metric"). It is chance (25 %) for any
  constant or random decoder whatever the class balance, which matters for robot runs,
  where N is cued three times as often as each of R, L, K.
* :func:`cohen_kappa`: agreement beyond chance, ``(p_o - p_e) / (1 - p_e)``.
* :func:`wolpaw_itr`: information transfer rate (Wolpaw et al. 2002) in bits per minute.

Classes whose true count is zero are left out of the mean recall (and reported as NaN),
so a validation set without, say, K windows is not silently scored as if K were missed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from protocols.markers import CLASSES


def confusion_matrix(y_true, y_pred, n_classes: int = 4) -> np.ndarray:
    """Counts ``C[i, j]`` of windows of true class i decoded as class j.

    Parameters
    ----------
    y_true, y_pred : array_like of int
        True and decoded class indices, in ``0 .. n_classes - 1``, the same length.
    n_classes : int
        Number of classes.

    Returns
    -------
    numpy.ndarray
        int64 ``(n_classes, n_classes)``.

    Raises
    ------
    ValueError
        Different lengths, or a label outside the classes.
    """
    y_true = np.asarray(y_true, dtype=np.int64).ravel()
    y_pred = np.asarray(y_pred, dtype=np.int64).ravel()
    if y_true.shape != y_pred.shape:
        raise ValueError(f"{len(y_true)} true labels but {len(y_pred)} predictions")
    for name, y in (("true label", y_true), ("prediction", y_pred)):
        if y.size and (y.min() < 0 or y.max() >= n_classes):
            raise ValueError(f"a {name} is outside 0..{n_classes - 1}")
    cm = np.zeros((n_classes, n_classes), dtype=np.int64)
    np.add.at(cm, (y_true, y_pred), 1)
    return cm


def per_class_recall(cm: np.ndarray) -> np.ndarray:
    """Recall of each class from a confusion matrix (rows: true class); NaN for an absent class."""
    support = cm.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(support > 0, np.diag(cm) / np.maximum(support, 1), np.nan)


def balanced_accuracy(y_true, y_pred, n_classes: int = 4) -> float:
    """The paper's accuracy: mean per-class recall over the classes present.

    Parameters
    ----------
    y_true, y_pred : array_like of int
        True and decoded class indices.
    n_classes : int
        Number of classes.

    Returns
    -------
    float
        In [0, 1]; NaN when there are no windows.
    """
    rec = per_class_recall(confusion_matrix(y_true, y_pred, n_classes))
    if np.all(np.isnan(rec)):
        return float("nan")
    return float(np.nanmean(rec))


def cohen_kappa(y_true, y_pred, n_classes: int = 4) -> float:
    """Cohen's kappa ``(p_o - p_e) / (1 - p_e)`` of true and decoded class indices (NaN without
    windows; 1 or 0 when chance agreement is already 1)."""
    cm = confusion_matrix(y_true, y_pred, n_classes).astype(float)
    n = cm.sum()
    if n == 0:
        return float("nan")
    p_o = np.trace(cm) / n
    p_e = float((cm.sum(0) * cm.sum(1)).sum()) / n**2
    if p_e >= 1.0:
        return 1.0 if p_o >= 1.0 else 0.0
    return float((p_o - p_e) / (1.0 - p_e))


def wolpaw_itr(accuracy: float, n_classes: int = 4, seconds_per_decision: float = 1.0) -> float:
    """Wolpaw ITR in bits/min.

    Assumes what the formula assumes: every decision is equally likely to be any of the
    ``n_classes``, the accuracy is the same for every class, and the errors are spread
    evenly over the other classes. With the sliding window a decision comes every
    ``seconds_per_decision`` (1 s), but consecutive decisions share 6 s of their 7 s of EEG,
    so they are not independent and the figure overstates what a participant can convey;
    it is reported for comparison with the literature, not as a capacity.
    Accuracy at or below chance gives 0.

    Parameters
    ----------
    accuracy : float
        Accuracy in [0, 1].
    n_classes : int
        Number of classes N.
    seconds_per_decision : float
        Seconds between decisions.

    Returns
    -------
    float
        Bits per minute.
    """
    n, p = int(n_classes), float(accuracy)
    if n < 2 or not math.isfinite(p) or p <= 1.0 / n:
        return 0.0
    bits = math.log2(n) + p * math.log2(p)
    if p < 1.0:
        bits += (1 - p) * math.log2((1 - p) / (n - 1))
    return bits * 60.0 / seconds_per_decision


@dataclass
class Evaluation:
    """A decoder's scores on a set of windows (:func:`evaluate`)."""

    n_windows: int
    balanced_accuracy: float  #: the paper's accuracy
    kappa: float
    itr_bits_per_min: float
    recall: dict[str, float]  #: class symbol -> recall (NaN when the class is absent)
    confusion: list[list[int]]  #: rows: true class, columns: decoded class, order ``classes``
    classes: tuple[str, ...] = CLASSES

    def to_dict(self) -> dict:
        d = asdict(self)
        d["classes"] = list(self.classes)
        d["recall"] = {k: (None if math.isnan(v) else v) for k, v in self.recall.items()}
        return d

    def summary(self) -> str:
        rec = ", ".join(f"{k} {v:.0%}" if not math.isnan(v) else f"{k} -" for k, v in self.recall.items())
        return (
            f"accuracy {self.balanced_accuracy:.1%} (mean per-class recall; {rec}), "
            f"kappa {self.kappa:.2f}, ITR {self.itr_bits_per_min:.1f} bits/min, {self.n_windows} windows"
        )


def evaluate(y_true, y_pred, classes: tuple[str, ...] = CLASSES, seconds_per_decision: float = 1.0) -> Evaluation:
    """Every score of true vs decoded class indices.

    Parameters
    ----------
    y_true, y_pred : array_like of int
        True and decoded class indices into ``classes``.
    classes : tuple of str
        The class symbols, in index order.
    seconds_per_decision : float
        Seconds between decisions (for the ITR).

    Returns
    -------
    Evaluation
        Balanced accuracy, kappa, ITR, per-class recall and the confusion matrix.
    """
    n = len(classes)
    cm = confusion_matrix(y_true, y_pred, n)
    rec = per_class_recall(cm)
    acc = float(np.nanmean(rec)) if not np.all(np.isnan(rec)) else float("nan")
    return Evaluation(
        n_windows=int(cm.sum()),
        balanced_accuracy=acc,
        kappa=cohen_kappa(y_true, y_pred, n),
        itr_bits_per_min=wolpaw_itr(acc, n, seconds_per_decision),
        recall={c: float(r) for c, r in zip(classes, rec)},
        confusion=cm.tolist(),
        classes=tuple(classes),
    )
