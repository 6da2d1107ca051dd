"""Euclidean alignment (He & Wu 2019, IEEE TBME 67(2)): whiten a person's EEG with their own
reference so that people (and sessions) share one reference point.

``R`` is the mean of the trials' spatial covariances ``x x^T / T`` and ``A = R^{-1/2}``; the
aligned trials ``A x`` then have a mean covariance of the identity. ``A`` comes from a
participant's calibration trials only, so the same matrix can be applied online, causally, to
every later window (it is a fixed ``C x C`` spatial filter) and stored with the model.

Pure numpy, no Qt, no torch: the benchmark and the app use the same two functions.
"""

from __future__ import annotations

import numpy as np

#: eigenvalues below ``EIG_FLOOR * max eigenvalue`` are raised to it (a rank-deficient reference)
EIG_FLOOR = 1e-10


class AlignmentError(ValueError):
    """The trials cannot give a reference matrix (the message names the problem)."""


def reference_matrix(X) -> np.ndarray:
    """``R^{-1/2}`` of the mean trial covariance of ``X`` (n_trials, n_chans, n_times): (C, C) float64.

    Symmetric positive definite; ``align(X, reference_matrix(X))`` has a mean trial covariance of
    the identity.

    Raises
    ------
    AlignmentError
        ``X`` is not 3-d, has no trials or samples, holds NaN/inf, or is all zero.
    """
    X = np.asarray(X)
    if X.ndim != 3:
        raise AlignmentError(f"trials must be a 3-d array (trials, channels, samples); got shape {X.shape}")
    n, c, t = X.shape
    if n == 0 or c == 0 or t == 0:
        raise AlignmentError(f"no data to align: shape {X.shape}")
    Xd = X.astype(np.float64, copy=False)
    if not np.all(np.isfinite(Xd)):
        raise AlignmentError("trials contain NaN or inf; cannot compute the alignment reference")
    R = np.einsum("nct,ndt->cd", Xd, Xd) / (n * t)
    R = (R + R.T) / 2
    w, V = np.linalg.eigh(R)
    if w.max() <= 0:
        raise AlignmentError("trials are all zero; cannot compute the alignment reference")
    w = np.maximum(w, w.max() * EIG_FLOOR)
    A = (V / np.sqrt(w)) @ V.T
    return (A + A.T) / 2


def align(X, A) -> np.ndarray:
    """``A @ x`` for every trial (n, C, T) or window (C, T) of ``X``; float32 out. ``A`` None: ``X``."""
    X = np.asarray(X)
    if A is None:
        return X
    A = np.asarray(A, dtype=np.float64)
    c = X.shape[-2] if X.ndim >= 2 else -1
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] != c:
        raise AlignmentError(f"alignment matrix of shape {A.shape} does not fit data of shape {X.shape}")
    return np.matmul(A, X.astype(np.float64, copy=False)).astype(np.float32)
