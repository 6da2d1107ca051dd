"""The 16-channel scope: one lane per channel scaled to +-50 uV, the newest 10 s.

Plot items are created once; ``set_data`` only calls ``setData`` (float32, NaN breaks the line).
Values beyond a lane's +-50 uV are drawn clipped at the lane edge, so one bad electrode never
covers its neighbours; the lane's label turns red while it is clipped.
"""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

LANE_UV = 50.0


class ScopeWidget(QtWidgets.QWidget):
    def __init__(self, channel_names, sfreq: float = 250.0, seconds: float = 10.0, parent=None):
        super().__init__(parent)
        self.channel_names = list(channel_names)
        self.sfreq = sfreq
        self.seconds = seconds
        self.n = int(seconds * sfreq)
        n_ch = len(self.channel_names)
        self.plot = pg.PlotWidget(background="#101418")
        self.plot.setMenuEnabled(False)
        self.plot.setMouseEnabled(x=False, y=False)
        self.plot.hideButtons()
        item = self.plot.getPlotItem()
        item.setClipToView(True)
        item.setDownsampling(auto=True, mode="peak")
        item.showGrid(x=True, y=False, alpha=0.25)
        item.setLabel("bottom", "time", units="s")
        item.setXRange(-seconds, 0, padding=0)
        item.setYRange(-n_ch * 2 * LANE_UV + LANE_UV, LANE_UV, padding=0.01)
        self._t = (np.arange(self.n, dtype=np.float32) - self.n + 1) / np.float32(sfreq)
        self._offsets = -np.arange(n_ch, dtype=np.float32) * 2 * LANE_UV
        axis = item.getAxis("left")
        axis.setTicks([[(float(o), name) for o, name in zip(self._offsets, self.channel_names)]])
        axis.setWidth(44)
        self.curves = []
        for k in range(n_ch):
            color = pg.intColor(k % 8, hues=8, values=1, maxValue=230, minValue=170)
            curve = pg.PlotDataItem(pen=pg.mkPen(color, width=1), connect="finite", skipFiniteCheck=False)
            item.addItem(curve)
            self.curves.append(curve)
        for k in range(1, n_ch):  # lane separators
            item.addItem(pg.InfiniteLine(pos=float(self._offsets[k] + LANE_UV), angle=0,
                                         pen=pg.mkPen((60, 70, 80), width=1)))
        self.scale_label = QtWidgets.QLabel(f"each lane ±{LANE_UV:.0f} µV · {seconds:.0f} s")
        self.scale_label.setStyleSheet("color: #8a96a3;")
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.plot, 1)
        lay.addWidget(self.scale_label, 0, QtCore.Qt.AlignmentFlag.AlignRight)
        self.clipped = np.zeros(n_ch, dtype=bool)

    def set_data(self, data: np.ndarray) -> None:
        """``data``: (n, n_channels) high-passed uV, newest sample last (n <= 10 s)."""
        data = np.asarray(data, dtype=np.float32)
        n = min(len(data), self.n)
        t = self._t[self.n - n:]
        block = data[len(data) - n:]
        with np.errstate(invalid="ignore"):
            self.clipped = (np.abs(block) > LANE_UV).any(axis=0)
            lanes = np.clip(block, -LANE_UV, LANE_UV) + self._offsets
        for k, curve in enumerate(self.curves):
            curve.setData(t, lanes[:, k])
        self._update_ticks()

    def _update_ticks(self) -> None:
        axis = self.plot.getPlotItem().getAxis("left")
        ticks = [(float(o), ("! " if c else "") + name)
                 for o, name, c in zip(self._offsets, self.channel_names, self.clipped)]
        if ticks != getattr(self, "_ticks", None):
            axis.setTicks([ticks])
            self._ticks = ticks
