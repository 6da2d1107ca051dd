"""Per-electrode signal quality over the last 2 s of the high-passed signal.

The paper's acceptance rule (SPEC.md, "Hardware"): an electrode is accepted when its signal stays
within +-50 uV. Besides that rule the check flags what a researcher fixes at the headset: a flat
line (electrode or channel dead), line-noise dominance (poor contact picks up the mains), and
gaps (dropped samples or a lost headset). One verdict per electrode, worst first:
``gaps`` > ``flat`` > ``out_of_range`` > ``line_noise`` > ``good``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

WINDOW_S = 2.0
LIMIT_UV = 50.0
FLAT_STD_UV = 0.5
LINE_RATIO_LIMIT = 1.0
VERDICTS = ("good", "line_noise", "out_of_range", "flat", "gaps")
_MESSAGES = {
    "good": "within +-50 uV",
    "line_noise": "mains noise dominates: check the contact",
    "out_of_range": "exceeds +-50 uV: add gel or reseat",
    "flat": "flat line: electrode or channel dead",
    "gaps": "samples missing: headset dropouts or lost",
}


@dataclass(frozen=True)
class ChannelQuality:
    channel: str
    verdict: str
    peak_uv: float
    rms_uv: float
    line_ratio: float
    nan_fraction: float

    @property
    def good(self) -> bool:
        return self.verdict == "good"

    @property
    def message(self) -> str:
        return _MESSAGES[self.verdict]

    def as_row(self) -> dict:
        return asdict(self)


def _line_ratio(x: np.ndarray, sfreq: float, line_freqs=(50.0, 60.0)) -> float:
    """Power within +-2 Hz of the mains over power in 1-40 Hz (Hann-windowed spectrum)."""
    n = len(x)
    spec = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(n))) ** 2
    f = np.fft.rfftfreq(n, 1 / sfreq)
    eeg = spec[(f >= 1) & (f <= 40)].sum()
    line = max(spec[(f >= lf - 2) & (f <= lf + 2)].sum() for lf in line_freqs if lf + 2 < sfreq / 2)
    return float(line / eeg) if eeg > 0 else float("inf")


def assess(filtered: np.ndarray, channel_names, sfreq: float = 250.0) -> list[ChannelQuality]:
    """Judge each column of ``filtered`` (the newest ``WINDOW_S`` of high-passed signal, uV)."""
    x = np.asarray(filtered, dtype=np.float64)
    need = int(WINDOW_S * sfreq)
    out = []
    for j, name in enumerate(channel_names):
        col = x[-need:, j] if len(x) else np.empty(0)
        nan_fraction = 1.0 if len(col) < need else float(np.isnan(col).mean())
        valid = col[~np.isnan(col)]
        if len(valid) < 2:
            out.append(ChannelQuality(name, "gaps", float("nan"), float("nan"), float("nan"), 1.0))
            continue
        peak = float(np.abs(valid).max())
        rms = float(np.sqrt(np.mean(valid**2)))
        std = float(valid.std())
        ratio = _line_ratio(valid, sfreq) if std > 0 else 0.0
        if nan_fraction > 0:
            verdict = "gaps"
        elif std < FLAT_STD_UV:
            verdict = "flat"
        elif peak > LIMIT_UV:
            verdict = "out_of_range"
        elif ratio > LINE_RATIO_LIMIT:
            verdict = "line_noise"
        else:
            verdict = "good"
        out.append(ChannelQuality(name, verdict, peak, rms, ratio, nan_fraction))
    return out


def bad_channels(report: list[ChannelQuality]) -> list[ChannelQuality]:
    return [q for q in report if not q.good]
