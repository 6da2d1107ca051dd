"""The paper's causal FIR high-pass (SPEC.md, "Signal processing"), applied sample by sample.

Design. The paper designed an order-64 (65-tap) least-squares FIR high-pass with a cutoff of
1.64 Hz in MATLAB's filterDesigner. A least-squares design needs band edges, not a cutoff, so
we read the paper's 1.64 Hz as the edge of the stop band: :func:`scipy.signal.firls` with a stop
band 0-1.64 Hz and a pass band from 1.64 + ``transition`` Hz (default 1.5 Hz, i.e. from
3.14 Hz) to Nyquist, equal weights. With 65 taps at 250 Hz no design can put the -6 dB point at
1.64 Hz and still reject DC (the frequency resolution of 65 taps is 250/65 = 3.8 Hz; the lowest
-6 dB point of a DC-rejecting 65-tap high-pass is about 2.3 Hz), and the Unicorn's DC offsets of
tens of mV must be removed completely for the +-50 uV check to mean anything. So after the
least-squares solve the taps are shifted by their mean, which makes the DC gain exactly zero
(the raw least-squares DC gain is -0.0019; the shift changes the response by at most 0.2 %
above 4 Hz). The resulting response: -6 dB at 2.7 Hz, -3 dB at 3.4 Hz, within +-6.3 % from 8 to
30 Hz (mu and beta), 0.02 at 0.5 Hz, 0 at DC (see ``tests/decoder/test_filters.py`` and
``describe_response``).

Application. :class:`StreamingFIR` keeps the last 64 input samples as its state, so any
chunking of the input gives bit-for-bit the output of one call on the whole signal. The state
starts in the steady state of the first sample, so a channel sitting at a 30 mV offset starts at 0 uV instead of ringing
for the first 0.26 s. NaN samples (dropped samples, a lost headset) make that channel's output
NaN for the 64 samples in which they are still inside the filter's memory, then the output is
the exact filter of the valid samples again: nothing is interpolated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

NUMTAPS = 65
CUTOFF_HZ = 1.64
SFREQ = 250.0
TRANSITION_HZ = 1.5


def design_highpass(
    numtaps: int = NUMTAPS,
    cutoff: float = CUTOFF_HZ,
    fs: float = SFREQ,
    transition: float = TRANSITION_HZ,
) -> np.ndarray:
    """Least-squares linear-phase FIR high-pass taps (odd ``numtaps``), DC gain exactly 0."""
    if numtaps % 2 != 1:
        raise ValueError(f"a linear-phase FIR high-pass needs an odd number of taps, got {numtaps}")
    if not 0 < cutoff < cutoff + transition < fs / 2:
        raise ValueError(f"band edges {cutoff} and {cutoff + transition} Hz must lie in (0, {fs / 2}) Hz")
    taps = signal.firls(numtaps, [0, cutoff, cutoff + transition, fs / 2], [0, 0, 1, 1], fs=fs)
    return taps - taps.mean()


@dataclass(frozen=True)
class Response:
    dc_gain: float
    f_minus6db: float
    f_minus3db: float
    max_deviation_8_30hz: float


def describe_response(taps: np.ndarray, fs: float = SFREQ) -> Response:
    f, h = signal.freqz(taps, worN=1 << 15, fs=fs)
    a = np.abs(h)
    band = (f >= 8) & (f <= 30)
    return Response(
        dc_gain=float(abs(taps.sum())),
        f_minus6db=float(f[np.argmax(a >= 0.5)]),
        f_minus3db=float(f[np.argmax(a >= np.sqrt(0.5))]),
        max_deviation_8_30hz=float(np.abs(a[band] - 1).max()),
    )


class StreamingFIR:
    """Causal FIR filter over ``(n_samples, n_channels)`` chunks with carried state.

    The state is the last ``numtaps - 1`` input samples. Each output sample is the dot product
    of the same 65 inputs with the same taps in the same order whatever the chunking (one
    matrix-vector product per sample over a sliding-window view), so chunked and one-pass
    filtering agree bit for bit.
    """

    def __init__(self, n_channels: int, taps: np.ndarray | None = None):
        self.taps = design_highpass() if taps is None else np.asarray(taps, dtype=np.float64)
        self._reversed = np.ascontiguousarray(self.taps[::-1])
        self.n_channels = n_channels
        self._history: np.ndarray | None = None  # (numtaps - 1, n_channels) past inputs

    @property
    def delay_samples(self) -> float:
        """Group delay of the linear-phase filter."""
        return (len(self.taps) - 1) / 2

    def reset(self) -> None:
        self._history = None

    def process(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_channels:
            raise ValueError(f"expected (n_samples, {self.n_channels}) samples, got {x.shape}")
        n = len(x)
        if n == 0:
            return np.empty((0, self.n_channels))
        m = len(self.taps) - 1
        if self._history is None:
            # steady state of the first sample: as if it had always been there
            self._history = np.repeat(x[:1], m, axis=0)
        ext = np.empty((m + n, self.n_channels))
        ext[:m] = self._history
        ext[m:] = x
        # the (n, n_channels, numtaps) sliding-window view of ``ext``: what
        # ``sliding_window_view(ext, m + 1, axis=0)`` gives, built directly (that function's
        # argument checks cost more than the product for the 5-sample chunks of the live stream)
        s0, s1 = ext.strides
        windows = np.ndarray((n, self.n_channels, m + 1), ext.dtype, ext, 0, (s0, s1, s0))
        y = windows @ self._reversed  # (n, n_channels)
        self._history = ext[-m:].copy()
        return y


def highpass(x: np.ndarray, taps: np.ndarray | None = None) -> np.ndarray:
    """Filter a whole ``(n_samples, n_channels)`` signal at once (the reference for chunked use)."""
    x = np.asarray(x, dtype=np.float64)
    return StreamingFIR(x.shape[1], taps).process(x)
