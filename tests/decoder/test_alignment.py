"""Euclidean alignment (decoder.alignment): the transform the app applies online after calibration."""

import numpy as np
import pytest

from decoder.alignment import AlignmentError, align, reference_matrix


def _trials(seed: int, n: int = 40, c: int = 16, t: int = 500) -> np.ndarray:
    """Correlated multichannel trials: white noise through a random mixing matrix, with a per-person scale."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(c, c)) + 3 * np.eye(c)
    return np.einsum("ij,njt->nit", M, rng.normal(size=(n, c, t))).astype(np.float32) * rng.uniform(5, 50)


def _mean_cov(X: np.ndarray) -> np.ndarray:
    X = X.astype(np.float64)
    return np.einsum("nct,ndt->cd", X, X) / (X.shape[0] * X.shape[2])


def test_two_people_share_the_identity_reference_after_alignment():
    a, b = _trials(1), _trials(2)
    assert not np.allclose(_mean_cov(a), _mean_cov(b), atol=1.0)  # different people look different
    for X in (a, b):
        A = reference_matrix(X)
        assert A.shape == (16, 16)
        np.testing.assert_allclose(A, A.T, atol=1e-12)
        assert np.linalg.eigvalsh(A).min() > 0  # symmetric positive definite
        np.testing.assert_allclose(_mean_cov(align(X, A)), np.eye(16), atol=1e-4)


def test_reference_from_calibration_applies_to_later_data_and_ignores_amplitude():
    X = _trials(3, n=60)
    cal, later = X[:30], X[30:]
    A = reference_matrix(cal)
    # the later trials of the same person are close to white with the calibration's reference
    C = _mean_cov(align(later, A))
    assert np.abs(C - np.eye(16)).max() < 0.35
    # a headset 10x louder gives the same aligned data: the reference absorbs the gain
    np.testing.assert_allclose(align(10 * cal, reference_matrix(10 * cal)), align(cal, A), rtol=1e-4, atol=1e-4)


def test_aligning_window_by_window_equals_aligning_the_whole_trial():
    """Online the app aligns each window as it arrives: the spatial filter has no memory."""
    X = _trials(4, n=5)
    A = reference_matrix(X)
    whole = align(X, A)
    pieces = np.concatenate([align(X[:, :, i : i + 125], A) for i in range(0, 500, 125)], axis=2)
    np.testing.assert_allclose(pieces, whole, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(align(X[0], A), whole[0], rtol=1e-6, atol=1e-5)  # one (C, T) window
    assert whole.dtype == np.float32
    assert align(X, None) is X


def test_rank_deficient_data_gives_a_finite_reference():
    X = _trials(5, c=8)
    X[:, 7] = X[:, 6]  # a bridged electrode: two identical channels
    A = reference_matrix(X)
    assert np.all(np.isfinite(A))
    assert np.all(np.isfinite(align(X, A)))


@pytest.mark.parametrize(
    "X, words",
    [
        (np.zeros((4, 16)), "3-d"),
        (np.zeros((0, 16, 100)), "no data"),
        (np.zeros((3, 16, 100)), "all zero"),
        (np.full((3, 16, 100), np.nan), "NaN"),
    ],
)
def test_bad_trials_are_named(X, words):
    with pytest.raises(AlignmentError, match=words):
        reference_matrix(X)


def test_a_matrix_for_other_channels_is_refused():
    with pytest.raises(AlignmentError, match=r"\(8, 8\).*\(2, 16, 10\)"):
        align(np.ones((2, 16, 10)), np.eye(8))
