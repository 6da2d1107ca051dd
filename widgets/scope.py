"""The 16-channel scope: one lane per channel scaled to +-50 uV, the newest 10 s.

Plot items are created once; ``set_data`` only calls ``setData``. Each headset's eight lanes are
one curve (one path, device 1 blue, device 2 amber), which keeps a frame well inside 16 ms; lane
ends and NaN gaps are left unconnected. The lanes are joined with a NaN after each one and drawn
with ``connect="finite"``: pyqtgraph then builds the path from one polygon per lane, where a
per-point connect array went through its slow general path (serialising every point).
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
        item.showGrid(x=True, y=False, alpha=0.25)
        item.setLabel("bottom", "time", units="s")
        item.setXRange(-seconds, 0, padding=0)
        item.setYRange(-n_ch * 2 * LANE_UV + LANE_UV, LANE_UV, padding=0.01)
        self._t = (np.arange(self.n, dtype=np.float32) - self.n + 1) / np.float32(sfreq)
        self._offsets = -np.arange(n_ch, dtype=np.float32) * 2 * LANE_UV
        axis = item.getAxis("left")
        axis.setTicks([[(float(o), name) for o, name in zip(self._offsets, self.channel_names)]])
        axis.setWidth(44)
        # one curve per headset (device 1's eight lanes, then device 2's), drawn as one path each:
        # lanes are joined end to end with the joins (and NaN gaps) left unconnected
        self.lanes_per_curve = 8 if n_ch % 8 == 0 else n_ch
        self.curves = []
        colors = [(90, 200, 255), (255, 190, 80)]
        for k in range(n_ch // self.lanes_per_curve):
            curve = pg.PlotCurveItem(pen=pg.mkPen(colors[k % 2], width=1), skipFiniteCheck=True)
            item.addItem(curve)
            self.curves.append(curve)
        self._x = None
        for k in range(1, n_ch):  # lane separators
            item.addItem(
                pg.InfiniteLine(pos=float(self._offsets[k] + LANE_UV), angle=0, pen=pg.mkPen((60, 70, 80), width=1))
            )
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
        if n == 0:
            for curve in self.curves:
                curve.setData([], [])
            return
        block = data[len(data) - n :]
        with np.errstate(invalid="ignore"):
            self.clipped = (np.abs(block) > LANE_UV).any(axis=0)
            lanes = np.clip(block, -LANE_UV, LANE_UV) + self._offsets  # (n, n_ch)
        m = self.lanes_per_curve
        if self._x is None or len(self._x) != (n + 1) * m:
            x = np.empty((m, n + 1), dtype=np.float32)
            x[:, :n] = self._t[self.n - n :]
            x[:, n] = self._t[-1]  # the separator's y is NaN: nothing drawn to or from it
            self._x = x.reshape(-1)
        for k, curve in enumerate(self.curves):
            y = np.empty((m, n + 1), dtype=np.float32)  # new each frame: the curve keeps it
            y[:, :n] = lanes[:, k * m : (k + 1) * m].T  # lane-major; NaN gaps stay NaN
            y[:, n] = np.nan
            curve.setData(self._x, y.reshape(-1), connect="finite")
        self._update_ticks()

    def lane(self, channel: int) -> tuple[np.ndarray, np.ndarray]:
        """(t, y) drawn for one channel (y relative to its lane centre; NaN where not drawn)."""
        m = self.lanes_per_curve
        x, y = self.curves[channel // m].getData()
        if x is None or len(x) == 0:
            return np.empty(0), np.empty(0)
        n = len(x) // m - 1  # each lane is followed by its NaN separator
        j = channel % m
        yy = y[j * (n + 1) : j * (n + 1) + n].astype(float) - self._offsets[channel]
        finite = np.isfinite(yy)
        # a point is drawn when a line reaches it: a finite neighbour in the same lane
        near = np.zeros(n, dtype=bool)
        near[1:] |= finite[:-1]
        near[:-1] |= finite[1:]
        yy[~(finite & near)] = np.nan
        return x[j * (n + 1) : j * (n + 1) + n], yy

    def _update_ticks(self) -> None:
        axis = self.plot.getPlotItem().getAxis("left")
        ticks = [
            (float(o), ("! " if c else "") + name)
            for o, name, c in zip(self._offsets, self.channel_names, self.clipped)
        ]
        if ticks != getattr(self, "_ticks", None):
            axis.setTicks([ticks])
            self._ticks = ticks
