"""The Riemannian decoder: 8-30 Hz band, OAS covariances, tangent space, logistic regression.

:func:`fit_riemann` fits exactly the pipeline of ``benchmarks/decoder_accuracy.py``
(``riemann_ts_lr``): pyriemann ``Covariances("oas")`` -> ``TangentSpace(metric="riemann")`` (at
the Riemannian mean of the training covariances) -> scikit-learn ``LogisticRegression(C=1.0,
max_iter=2000)``, on band-passed windows, and packs the fitted numbers into a :class:`RiemannTS`:
a torch module, so model files, ``decoder.training.predict_proba``, the decoder process,
``evaluate`` and ``replay-decisions`` use it as they use ATCNet.

What the module computes for a window ``x`` (channels x samples, the high-passed µV the app's
windows hold), in float64:

1. band-pass: a linear-phase FIR (``numtaps`` taps, Hamming window, ``band`` Hz; scipy's
   ``firwin``), applied inside the window only ("valid" convolution: the first and last
   ``numtaps - 1`` outputs, which would need samples outside the window, are not computed), so
   the decision uses nothing but the window's own samples; the FIR's constant delay does not
   change a covariance;
2. the OAS-shrunk covariance of the band-passed window, as scikit-learn's ``oas`` computes it
   (channel means removed, ``1 / n`` normalisation, shrinkage ``min((a + mu^2) / ((n + 1)(a -
   mu^2 / p)), 1)`` towards ``mu I``; pyriemann's ``Covariances("oas")`` calls it);
3. the tangent vector ``upper(logm(P C P))`` with ``P`` the inverse square root of the
   reference (Riemannian mean), ``upper`` pyriemann's (row-major upper triangle, off-diagonal
   entries times sqrt(2));
4. logits ``coef @ t + intercept``: the logistic regression's decision function (its softmax is
   scikit-learn's ``predict_proba``; a two-class fit's single row becomes logits ``(0, z)``).

Classes absent from the training labels get logit :data:`ABSENT_LOGIT` (probability 0; never
chosen). ``tests/decoder/test_riemann.py`` checks that the module's softmax equals the fitted
scikit-learn pipeline's ``predict_proba`` on real eegmmidb windows.

The module has no parameters (nothing to train with gradients); every fitted number is a buffer
of its ``state_dict``, and ``hparams`` rebuilds its shapes: ``RiemannTS(**m.hparams)``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

__all__ = ["ABSENT_LOGIT", "RiemannTS", "fit_riemann", "fir_taps"]

#: the logit of a class the training data did not hold (softmax gives it 0)
ABSENT_LOGIT = -1.0e4
BAND = (8.0, 30.0)
NUMTAPS = 251  #: 1 s at 250 Hz: about 3.3 Hz transition bands (Hamming)


def fir_taps(numtaps: int, band, sfreq: float) -> np.ndarray:
    """The band-pass FIR (scipy ``firwin``, Hamming window), float64 ``(numtaps,)``."""
    from scipy.signal import firwin

    lo, hi = float(band[0]), float(band[1])
    if not 0 < lo < hi < sfreq / 2:
        raise ValueError(f"band {lo:g}-{hi:g} Hz must lie within 0-{sfreq / 2:g} Hz (and low < high)")
    return firwin(int(numtaps), [lo, hi], pass_zero=False, fs=float(sfreq), window="hamming")


class RiemannTS(nn.Module):
    """A fitted tangent-space + logistic-regression decoder (see the module docstring).

    Parameters
    ----------
    n_chans, n_times, n_outputs : int
        Channels, samples of the window it was fitted on (what the model file records) and
        classes. Windows of any length of at least ``numtaps`` samples are accepted.
    sfreq : float
        Sampling rate (Hz).
    band : (float, float)
        The pass band (Hz).
    numtaps : int
        FIR length (odd).
    classes_present : list of int, optional
        The outputs the training data held (the others get :data:`ABSENT_LOGIT`); default all.
    """

    def __init__(
        self,
        n_chans: int = 16,
        n_times: int = 1750,
        n_outputs: int = 4,
        sfreq: float = 250.0,
        band=BAND,
        numtaps: int = NUMTAPS,
        classes_present=None,
    ):
        super().__init__()
        band = [float(band[0]), float(band[1])]
        present = list(range(n_outputs)) if classes_present is None else sorted(int(c) for c in classes_present)
        if numtaps % 2 != 1 or numtaps < 3:
            raise ValueError(f"numtaps must be odd and >= 3, not {numtaps}")
        if not present or any(not 0 <= c < n_outputs for c in present):
            raise ValueError(f"classes_present {present} must be outputs 0..{n_outputs - 1}")
        self.hparams = dict(
            n_chans=int(n_chans),
            n_times=int(n_times),
            n_outputs=int(n_outputs),
            sfreq=float(sfreq),
            band=band,
            numtaps=int(numtaps),
            classes_present=present,
        )
        n_feat = n_chans * (n_chans + 1) // 2
        self.register_buffer("taps", torch.from_numpy(fir_taps(numtaps, band, sfreq)))
        self.register_buffer("ref_isqrt", torch.eye(n_chans, dtype=torch.float64))
        self.register_buffer("coef", torch.zeros(n_outputs, n_feat, dtype=torch.float64))
        self.register_buffer("intercept", torch.zeros(n_outputs, dtype=torch.float64))
        absent = torch.full((n_outputs,), ABSENT_LOGIT, dtype=torch.float64)
        absent[present] = 0.0
        self.register_buffer("absent", absent)
        rows, cols = np.triu_indices(n_chans)
        weights = np.where(rows == cols, 1.0, np.sqrt(2.0))
        self.register_buffer("_rows", torch.from_numpy(rows), persistent=False)
        self.register_buffer("_cols", torch.from_numpy(cols), persistent=False)
        self.register_buffer("_upper_w", torch.from_numpy(weights), persistent=False)

    # ---- the pipeline's steps (float64) -----------------------------------------------------
    def bandpass(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, T)`` -> ``(B, C, T - numtaps + 1)`` float64: the FIR within each window
        (an FFT convolution, "valid" part)."""
        x = x.to(torch.float64)
        T, k = x.shape[-1], self.taps.shape[0]
        if T < k:
            raise ValueError(f"a window of {T} samples is shorter than the band-pass filter ({k} taps)")
        n = T + k - 1
        y = torch.fft.irfft(torch.fft.rfft(x, n=n) * torch.fft.rfft(self.taps, n=n), n=n)
        return y[..., k - 1 : T]

    @staticmethod
    def oas_covariance(x: torch.Tensor) -> torch.Tensor:
        """``(B, C, T)`` float64 -> ``(B, C, C)``: scikit-learn's ``oas`` of each window."""
        n, p = x.shape[-1], x.shape[-2]
        xc = x - x.mean(dim=-1, keepdim=True)
        emp = xc @ xc.transpose(-1, -2) / n
        alpha = (emp**2).mean(dim=(-1, -2))
        mu = torch.diagonal(emp, dim1=-2, dim2=-1).sum(-1) / p
        num = alpha + mu**2
        den = (n + 1) * (alpha - mu**2 / p)
        shrink = torch.where(den == 0, torch.ones_like(den), torch.clamp(num / den, max=1.0))
        eye = torch.eye(p, dtype=x.dtype, device=x.device)
        return (1.0 - shrink)[:, None, None] * emp + (shrink * mu)[:, None, None] * eye

    def tangent(self, cov: torch.Tensor) -> torch.Tensor:
        """``(B, C, C)`` -> ``(B, C (C + 1) / 2)``: ``upper(logm(P C P))``."""
        m = self.ref_isqrt @ cov @ self.ref_isqrt
        m = (m + m.transpose(-1, -2)) / 2
        w, v = torch.linalg.eigh(m)
        logm = (v * torch.log(w)[..., None, :]) @ v.transpose(-1, -2)
        return logm[..., self._rows, self._cols] * self._upper_w

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Tangent vectors of raw windows ``(B, C, T)`` (float64)."""
        return self.tangent(self.oas_covariance(self.bandpass(x)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits ``(B, n_outputs)`` float32 of windows ``(B, C, T)``."""
        t = self.features(x)
        return (t @ self.coef.T + self.intercept + self.absent).to(torch.float32)


def fit_riemann(
    X,
    y,
    *,
    n_outputs: int = 4,
    sfreq: float = 250.0,
    band=BAND,
    C: float = 1.0,
    seed: int = 0,
    numtaps: int = NUMTAPS,
) -> RiemannTS:
    """Fit the pipeline on windows and pack it into a :class:`RiemannTS`.

    Parameters
    ----------
    X : array_like
        Windows ``(n, C, T)`` of the high-passed signal (µV).
    y : array_like
        Labels ``(n,)`` in ``0 .. n_outputs - 1``; at least two distinct classes. Classes absent
        from ``y`` are never decoded.
    n_outputs : int
        Classes of the model's output.
    sfreq, band, numtaps
        The band-pass (see :class:`RiemannTS`).
    C : float
        The logistic regression's inverse regularisation strength.
    seed : int
        The logistic regression's ``random_state`` (lbfgs is deterministic; kept for symmetry).

    Returns
    -------
    RiemannTS
        In eval mode, on the CPU.

    Raises
    ------
    ValueError
        Windows or labels that cannot be fitted (the message names the problem).
    """
    from pyriemann.estimation import Covariances
    from pyriemann.geometry.base import invsqrtm
    from pyriemann.tangentspace import TangentSpace
    from sklearn.linear_model import LogisticRegression

    X = np.asarray(X)
    y = np.asarray(y).astype(np.int64)
    if X.ndim != 3:
        raise ValueError(f"windows must be (windows, channels, samples); got shape {X.shape}")
    if len(X) != len(y):
        raise ValueError(f"{len(X)} windows but {len(y)} labels")
    if len(y) and (y.min() < 0 or y.max() >= n_outputs):
        raise ValueError(f"labels must lie in 0..{n_outputs - 1}")
    present = sorted(set(y.tolist()))
    if len(present) < 2:
        raise ValueError(f"the Riemannian decoder needs windows of at least two classes; got classes {present}")
    if not np.all(np.isfinite(X)):
        raise ValueError("the windows hold NaN or infinite samples")
    model = RiemannTS(
        n_chans=X.shape[1],
        n_times=X.shape[2],
        n_outputs=n_outputs,
        sfreq=sfreq,
        band=band,
        numtaps=numtaps,
        classes_present=present,
    )
    with torch.no_grad():
        Xf = torch.cat([model.bandpass(torch.from_numpy(X[i : i + 256])) for i in range(0, len(X), 256)]).numpy()
    covs = Covariances("oas").fit_transform(Xf)
    ts = TangentSpace(metric="riemann").fit(covs)
    lr = LogisticRegression(C=C, max_iter=2000, random_state=seed).fit(ts.transform(covs), y)
    coef, intercept = np.asarray(lr.coef_, np.float64), np.asarray(lr.intercept_, np.float64)
    classes = [int(c) for c in lr.classes_]
    if len(classes) == 2:  # one row z: P(classes[1]) = sigmoid(z) = softmax((0, z))[1]
        coef = np.vstack([np.zeros_like(coef), coef])
        intercept = np.concatenate([[0.0], intercept])
    with torch.no_grad():
        model.ref_isqrt.copy_(torch.from_numpy(np.asarray(invsqrtm(ts.reference_), np.float64)))
        model.coef[classes] = torch.from_numpy(coef)
        model.intercept[classes] = torch.from_numpy(intercept)
    model.sklearn_pipeline = (Covariances("oas"), ts, lr)  # not saved: for checks in this process
    return model.eval()
