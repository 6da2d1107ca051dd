"""Robot-control accuracy per run, one line per day (the paper's Figs. 2-3).

x = run number (1..12 or more), y = accuracy in percent (0-100) with a dashed chance line at
25 %; a run without a score is a gap in its day's line. Rests between sessions are vertical
dashed lines. The legend, right of the plot, gives each day's label and mean. Each day keeps
the palette colour it got when it first appeared. GUI thread only.
"""

from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

BACKGROUND = "#101418"
PALETTE = [(88, 166, 255), (255, 166, 87), (63, 185, 80), (188, 140, 255), (255, 123, 114), (57, 197, 207)]
CHANCE = 25.0
REST_PEN = pg.mkPen((139, 148, 158), width=1, style=QtCore.Qt.PenStyle.DashLine)


def day_mean(runs) -> float | None:
    """Mean accuracy (%) of a day's scored runs; None if it has none."""
    vals = [float(a) for _, a in runs if a is not None and math.isfinite(a)]
    return sum(vals) / len(vals) if vals else None


def legend_text(day_label: str, runs) -> str:
    m = day_mean(runs)
    return f"{day_label} · mean {m:.0f} %" if m is not None else f"{day_label} · no scored run"


class AccuracyCurve(QtWidgets.QWidget):
    def __init__(self, n_runs: int = 12, parent=None):
        super().__init__(parent)
        self.n_runs = n_runs
        self.plot = pg.PlotWidget(background=BACKGROUND)
        self.plot.setMenuEnabled(False)
        self.plot.setMouseEnabled(x=False, y=False)
        self.plot.hideButtons()
        item = self.plot.getPlotItem()
        item.showGrid(x=False, y=True, alpha=0.2)
        item.setLabel("bottom", "robot-control run")
        item.setLabel("left", "accuracy (%)")
        item.setYRange(-5, 105, padding=0)
        item.getAxis("left").setTicks([[(v, f"{v}") for v in range(0, 101, 25)]])
        self.chance = pg.InfiniteLine(
            pos=CHANCE,
            angle=0,
            label="chance 25 %",
            pen=pg.mkPen((200, 200, 200), width=1, style=QtCore.Qt.PenStyle.DashLine),
            labelOpts={"position": 0.04, "color": (200, 200, 200), "anchors": [(0, 1), (0, 1)]},
        )
        item.addItem(self.chance)
        # the legend sits in the plot's grid layout, right of the axes, so it never covers a line
        self.legend = pg.LegendItem(offset=None, labelTextColor=(220, 220, 220), labelTextSize="9pt")
        self.legend.setSizePolicy(QtWidgets.QSizePolicy.Policy.Fixed, QtWidgets.QSizePolicy.Policy.Fixed)
        item.layout.addItem(self.legend, 2, 3)
        item.layout.setAlignment(self.legend, QtCore.Qt.AlignmentFlag.AlignTop | QtCore.Qt.AlignmentFlag.AlignLeft)
        self.lines: dict[str, pg.PlotDataItem] = {}
        self.runs: dict[str, list[tuple[int, float | None]]] = {}
        self.rest_lines: list[pg.InfiniteLine] = []
        self._set_x_range(n_runs)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.plot)

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(800, 300)

    def set_runs(self, day_label: str, runs: list[tuple[int, float | None]]) -> None:
        """Replace one day's line; ``runs``: (run number, accuracy in % or None for no score)."""
        runs = sorted((int(r), None if a is None else float(a)) for r, a in runs)
        x = np.array([r for r, _ in runs], dtype=np.float64)
        y = np.array([np.nan if a is None else a for _, a in runs], dtype=np.float64)
        line = self.lines.get(day_label)
        if line is None:
            color = PALETTE[len(self.lines) % len(PALETTE)]
            line = pg.PlotDataItem(
                pen=pg.mkPen(color, width=2),
                symbol="o",
                symbolSize=7,
                symbolBrush=pg.mkBrush(color),
                symbolPen=pg.mkPen(None),
                connect="finite",
            )
            self.plot.getPlotItem().addItem(line)
            self.lines[day_label] = line
            self.legend.addItem(line, legend_text(day_label, runs))
        self.runs[day_label] = runs
        line.setData(x, y)
        self._label_of(line).setText(legend_text(day_label, runs))
        last = max([self.n_runs] + [r for rs in self.runs.values() for r, _ in rs])
        self._set_x_range(last)

    def set_rests(self, positions: list[float]) -> None:
        """Vertical dashed lines at these x (6.5: between runs 6 and 7)."""
        item = self.plot.getPlotItem()
        for line in self.rest_lines:
            item.removeItem(line)
        self.rest_lines = []
        for p in positions:
            line = pg.InfiniteLine(
                pos=float(p),
                angle=90,
                pen=REST_PEN,
                label="rest",
                labelOpts={"position": 0.96, "color": (139, 148, 158)},
            )
            item.addItem(line)
            self.rest_lines.append(line)

    def clear(self) -> None:
        for line in self.lines.values():
            self.legend.removeItem(line)
            self.plot.getPlotItem().removeItem(line)
        self.lines, self.runs = {}, {}
        self.set_rests([])

    def line(self, day_label: str) -> tuple[np.ndarray, np.ndarray]:
        """(run, accuracy %) of one day's line, NaN where a run has no score."""
        x, y = self.lines[day_label].getData()
        return np.asarray(x), np.asarray(y)

    def legend_texts(self) -> list[str]:
        return [label.text for _, label in self.legend.items]

    def _label_of(self, line):
        return next(label for sample, label in self.legend.items if sample.item is line)

    def _set_x_range(self, last: int) -> None:
        item = self.plot.getPlotItem()
        item.setXRange(0.5, last + 0.5, padding=0)
        item.getAxis("bottom").setTicks([[(r, str(r)) for r in range(1, last + 1)]])
