"""Frame time of the 16-channel x 10 s scope (set the newest data + draw), offscreen.

Budget (issue 2): 60 frames/s or more, frame time p99 under 16 ms. Each frame appends 1/60 s of
samples, calls ``ScopeWidget.set_data`` and lets Qt paint the update it scheduled. Side by side in one run: the
same lanes drawn the textbook pyqtgraph way (one PlotDataItem per channel), for the ratio.

    QT_QPA_PLATFORM=offscreen python benchmarks/scope_fps.py [--frames 600] [--size 1000x700] [--json FILE]
"""

from __future__ import annotations

import argparse
import time

import _common  # (offscreen, sys.path)
import numpy as np
import pyqtgraph as pg
from PySide6 import QtWidgets

from drivers.eeg import unicorn
from widgets.scope import ScopeWidget


class PlainScope(ScopeWidget):
    """The textbook pyqtgraph way: one PlotDataItem per channel, setData on each every frame."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        item = self.plot.getPlotItem()
        for c in self.curves:
            item.removeItem(c)
        self.items = [
            item.plot(pen=pg.mkPen(pg.intColor(j, 16), width=1), connect="finite")
            for j in range(len(self.channel_names))
        ]

    def set_data(self, data):
        n = min(len(data), self.n)
        lanes = np.clip(data[len(data) - n :], -50, 50) + self._offsets
        for j, it in enumerate(self.items):
            it.setData(self._t[self.n - n :], lanes[:, j])


def run(widget_cls, frames, size):
    w = widget_cls(unicorn.CHANNEL_NAMES, unicorn.SFREQ, 10.0)
    w.resize(*size)
    w.show()
    app = QtWidgets.QApplication.instance()
    app.processEvents()
    rng = np.random.default_rng(0)
    data = rng.normal(0, 15, (2500, 16)).astype(np.float32)
    times = []
    for i in range(frames + 30):
        new = rng.normal(0, 15, (4, 16)).astype(np.float32)
        data = np.concatenate([data[4:], new])
        t = time.perf_counter()
        w.set_data(data)
        app.processEvents()  # the one repaint that set_data scheduled, as in the event loop
        dt = time.perf_counter() - t
        if i >= 30:
            times.append(dt * 1000)
    w.close()
    return np.array(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--size", default="1000x700")
    _common.add_json_option(ap)
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    pg.setConfigOptions(antialias=False)
    ours = run(ScopeWidget, args.frames, size)
    plain = run(PlainScope, args.frames, size)
    for name, x in (("scope (ours)", ours), ("plain pyqtgraph", plain)):
        print(
            f"{name:16s} frame p50 {np.percentile(x, 50):5.2f} ms  p99 {np.percentile(x, 99):5.2f} ms  "
            f"max {x.max():6.2f} ms  -> {1000 / x.mean():5.0f} frames/s possible"
        )
    print(
        f"p99 ratio plain / ours: {np.percentile(plain, 99) / np.percentile(ours, 99):.2f} "
        f"(budget: >= 60 frames/s, p99 < 16 ms)"
    )
    _common.write_json(
        args.json,
        {
            "size": list(size),
            "ours_frame": _common.distribution_ms(ours) | {"fps_possible": float(1000 / ours.mean())},
            "plain_frame": _common.distribution_ms(plain) | {"fps_possible": float(1000 / plain.mean())},
            "p99_ratio_plain_over_ours": float(np.percentile(plain, 99) / np.percentile(ours, 99)),
            "load_average": _common.load_average(),
        },
    )
    del app


if __name__ == "__main__":
    main()
