"""Decoded vs cued command over a robot run (the paper's Fig. 4), drawn live.

One row per class (``set_classes``, bottom to top) plus a "no decision" row at the bottom.
The cued command is a thick step line drawn at ``start_run``; each decision is a marker in
the row of its decoded class: green where it is the cued class, red where not, hollow grey
for a first window of a cue (not scored), an orange x in the "no decision" row for None.
Plot items are created once; ``add_decision`` appends to a numpy buffer and calls ``setData``
on one marker item. GUI thread only.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from decoder.live_scores import LiveScore, accuracy_text

#: Rows of the paper's classes, bottom to top.
DEFAULT_CLASSES = ("N", "K", "L", "R")
#: The paper's mapping (SPEC.md); a protocol may map the classes differently.
DEFAULT_LABELS = {"R": "yaw left", "L": "yaw right", "K": "forward", "N": "stand"}
NO_DECISION = "no decision"
BACKGROUND = "#101418"

CUED_COLOR = (88, 166, 255, 150)
#: marker kind -> (symbol, size, brush, pen, legend text)
MARKERS = {
    "correct": ("o", 6, (63, 185, 80), None, "decoded = cued"),
    "wrong": ("o", 6, (248, 81, 73), None, "decoded ≠ cued"),
    "unscored": ("o", 6, None, (139, 148, 158), "first window of a cue (not scored)"),
    "none": ("x", 8, (240, 136, 62), None, "no decision (counted wrong)"),
}


class DecoderTimeline(QtWidgets.QWidget):
    def __init__(self, classes=DEFAULT_CLASSES, labels=None, auto_accuracy: bool = True, parent=None):
        """``auto_accuracy``: recompute the accuracy label on each decision; with False the
        owner sets it with :meth:`set_accuracy_text`."""
        super().__init__(parent)
        self.auto_accuracy = auto_accuracy
        self.title = QtWidgets.QLabel("no robot run yet")
        self.title.setStyleSheet("font-weight: bold;")
        self.accuracy = QtWidgets.QLabel("")
        self.accuracy.setStyleSheet("font-size: 14px; font-weight: bold;")
        self.accuracy.setWordWrap(True)
        self.plot = pg.PlotWidget(background=BACKGROUND)
        self.plot.setMenuEnabled(False)
        self.plot.setMouseEnabled(x=False, y=False)
        self.plot.hideButtons()
        item = self.plot.getPlotItem()
        item.showGrid(x=True, y=False, alpha=0.2)
        item.setLabel("bottom", "time in the run", units="s")
        self.cued_curve = pg.PlotCurveItem(pen=pg.mkPen(CUED_COLOR, width=6), connect="finite")
        item.addItem(self.cued_curve)
        self.markers: dict[str, pg.ScatterPlotItem] = {}
        for kind, (symbol, size, brush, pen, _) in MARKERS.items():
            sp = pg.ScatterPlotItem(
                symbol=symbol,
                size=size,
                pxMode=True,
                brush=pg.mkBrush(brush) if brush else pg.mkBrush(None),
                pen=pg.mkPen(pen, width=1.5) if pen else pg.mkPen(None),
            )
            sp.setZValue(10)
            item.addItem(sp)
            self.markers[kind] = sp
        self.now_line = pg.InfiniteLine(angle=90, pen=pg.mkPen((139, 148, 158, 120), width=1))
        self.now_line.hide()
        item.addItem(self.now_line)
        self.legend = QtWidgets.QLabel(self._legend_html())
        self.legend.setWordWrap(True)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.title)
        lay.addWidget(self.accuracy)
        lay.addWidget(self.plot, 1)
        lay.addWidget(self.legend)
        self._score = LiveScore()
        self._cues: list[tuple[float, float, str]] = []
        self._decisions: list[tuple[float, str, str | None, bool]] = []
        self._buf = {k: np.empty((2, 512), dtype=np.float64) for k in MARKERS}
        self._n = dict.fromkeys(MARKERS, 0)
        self.duration_s = 126.0
        self.set_classes(list(classes), DEFAULT_LABELS if labels is None else labels)
        self._set_x_range(self.duration_s)

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(800, 300)

    # ---- public API ---------------------------------------------------------------------
    def set_classes(self, classes: list[str], labels: dict[str, str]) -> None:
        """Rows bottom to top; ``labels``: class -> command ("yaw_left" or "yaw left")."""
        self.classes = list(classes)
        self._rows = {c: float(i) for i, c in enumerate(self.classes)}
        self._none_row = -1.0
        ticks = [(self._none_row, NO_DECISION)]
        for c in self.classes:
            cmd = labels.get(c)
            ticks.append((self._rows[c], f"{c} · {cmd.replace('_', ' ')}" if cmd else c))
        item = self.plot.getPlotItem()
        axis = item.getAxis("left")
        axis.setTicks([ticks])
        fm = QtGui.QFontMetrics(axis.style["tickFont"] or self.font())
        axis.setWidth(max(fm.horizontalAdvance(text) for _, text in ticks) + 16)
        item.setYRange(-1.5, len(self.classes) - 0.5, padding=0)
        self._redraw()

    def start_run(self, title: str, duration_s: float, cues: list[tuple[float, float, str]]) -> None:
        """A new run: its cues ``(onset s, offset s, class)`` are drawn at once; decisions cleared."""
        self._clear_decisions()
        self.title.setText(title)
        self.duration_s = float(duration_s)
        self._cues = [(float(a), float(b), str(c)) for a, b, c in cues]
        self._set_x_range(self.duration_s)
        self._draw_cues()
        self._update_accuracy()

    def add_decision(self, t_s: float, cued: str, decoded: str | None, scored: bool) -> None:
        """One decision of the running run, ``t_s`` seconds after its start."""
        self._decisions.append((float(t_s), cued, decoded, bool(scored)))
        kind = self._append(float(t_s), cued, decoded, bool(scored))
        self._flush(kind)
        self.now_line.setValue(float(t_s))
        self.now_line.show()
        if t_s > self.duration_s:
            self._set_x_range(float(t_s))
        if self.auto_accuracy:
            self._score.add(cued, decoded, bool(scored))
            self._update_accuracy()

    def set_accuracy_text(self, text: str) -> None:
        self.accuracy.setText(text)

    def clear(self) -> None:
        """No run: no cued line, no decisions, no title."""
        self._cues = []
        self._clear_decisions()
        self._draw_cues()
        self.title.setText("no robot run yet")
        self.accuracy.setText("")

    def row(self, cls: str | None) -> float:
        """The y of a class's row (None: the "no decision" row)."""
        return self._none_row if cls is None else self._rows[cls]

    def points(self, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """(t, y) of the markers of one kind: correct, wrong, unscored, none."""
        n = self._n[kind]
        return self._buf[kind][0, :n].copy(), self._buf[kind][1, :n].copy()

    # ---- internals ----------------------------------------------------------------------
    def _append(self, t: float, cued: str, decoded: str | None, scored: bool) -> str:
        if decoded is not None and decoded not in self._rows:
            raise ValueError(f"unknown decoded class {decoded!r}; the rows are {', '.join(self.classes)}")
        if not scored:
            kind = "unscored"
        elif decoded is None:
            kind = "none"
        else:
            kind = "correct" if decoded == cued else "wrong"
        n, buf = self._n[kind], self._buf[kind]
        if n == buf.shape[1]:
            buf = self._buf[kind] = np.concatenate([buf, np.empty_like(buf)], axis=1)
        buf[0, n] = t
        buf[1, n] = self.row(decoded)
        self._n[kind] = n + 1
        return kind

    def _flush(self, kind: str) -> None:
        n = self._n[kind]
        self.markers[kind].setData(self._buf[kind][0, :n], self._buf[kind][1, :n])

    def _clear_decisions(self) -> None:
        self._decisions = []
        self._score.clear()
        for kind in MARKERS:
            self._n[kind] = 0
            self._flush(kind)
        self.now_line.hide()

    def _redraw(self) -> None:
        """Re-place everything after the rows changed."""
        self._draw_cues()
        for kind in MARKERS:
            self._n[kind] = 0
        for t, cued, decoded, scored in self._decisions:
            self._append(t, cued, decoded, scored)
        for kind in MARKERS:
            self._flush(kind)

    def _draw_cues(self) -> None:
        xs: list[float] = []
        ys: list[float] = []
        for on, off, cls in self._cues:
            y = self._rows.get(cls, np.nan)
            if xs and abs(on - xs[-1]) > 1e-6:  # a gap between cues: lift the pen
                xs.append(np.nan)
                ys.append(np.nan)
            xs += [on, off]
            ys += [y, y]
        self.cued_curve.setData(np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64))

    def _set_x_range(self, end: float) -> None:
        self.plot.getPlotItem().setXRange(-1.0, max(1.0, end) + 2.0, padding=0)

    def _update_accuracy(self) -> None:
        if self.auto_accuracy:
            self.accuracy.setText(accuracy_text(self._score.result()))

    @staticmethod
    def _legend_html() -> str:
        def swatch(kind):
            symbol, _, brush, pen, text = MARKERS[kind]
            color = "#%02x%02x%02x" % (brush or pen)[:3]
            glyph = "✕" if symbol == "x" else ("●" if brush else "○")
            return f"<span style='color:{color}'>{glyph}</span>&nbsp;{text.replace(' ', '&nbsp;')}"

        cued = "#%02x%02x%02x" % CUED_COLOR[:3]
        parts = [f"<span style='color:{cued}'>▬</span> cued"] + [swatch(k) for k in MARKERS]
        return " &nbsp; ".join(parts)  # wraps between entries only
