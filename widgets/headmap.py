"""Signal quality on a head map: the 16 electrodes at their 10-20 positions, coloured by
verdict, with a legend. A pure view: ``set_quality`` takes the checker's per-electrode report."""

from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

COLORS = {
    "good": QtGui.QColor(46, 160, 67),
    "line_noise": QtGui.QColor(230, 150, 30),
    "out_of_range": QtGui.QColor(215, 58, 73),
    "flat": QtGui.QColor(120, 120, 120),
    "gaps": QtGui.QColor(137, 87, 229),
    None: QtGui.QColor(70, 76, 84),
}
LABELS = {
    "good": "within ±50 µV",
    "line_noise": "mains noise",
    "out_of_range": "beyond ±50 µV",
    "flat": "flat",
    "gaps": "samples missing",
}


class HeadMap(QtWidgets.QWidget):
    def __init__(self, electrodes, parent=None):
        """``electrodes``: dicts with name, x, y (head radius 1, nose up)."""
        super().__init__(parent)
        self.electrodes = list(electrodes)
        self.verdicts: dict[str, str | None] = {e["name"]: None for e in self.electrodes}
        self.details: dict[str, str] = {}
        self.setMinimumSize(220, 260)
        self.setMouseTracking(True)

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(280, 320)

    def set_quality(self, report) -> None:
        for q in report:
            self.verdicts[q.channel] = q.verdict
            peak = "—" if q.peak_uv != q.peak_uv else f"{q.peak_uv:.0f} µV"
            self.details[q.channel] = f"{q.channel}: {q.message} (peak {peak}, rms {q.rms_uv:.1f} µV)"
        self.update()

    def verdict(self, name: str) -> str | None:
        return self.verdicts.get(name)

    # ---- geometry -----------------------------------------------------------------------
    def _frame(self) -> tuple[QtCore.QPointF, float]:
        legend_h = 22 * 3
        w, h = self.width(), self.height() - legend_h
        r = max(10.0, min(w, h) / 2 - 18)
        return QtCore.QPointF(w / 2, h / 2 + 6), r

    def electrode_rect(self, name: str) -> QtCore.QRectF:
        c, r = self._frame()
        e = next(e for e in self.electrodes if e["name"] == name)
        rad = max(11.0, r * 0.12)
        p = QtCore.QPointF(c.x() + e["x"] * r, c.y() - e["y"] * r)
        return QtCore.QRectF(p.x() - rad, p.y() - rad, 2 * rad, 2 * rad)

    def event(self, ev):
        if ev.type() == QtCore.QEvent.Type.ToolTip:
            for e in self.electrodes:
                if self.electrode_rect(e["name"]).contains(ev.position() if hasattr(ev, "position") else ev.pos()):
                    QtWidgets.QToolTip.showText(ev.globalPos(), self.details.get(e["name"], e["name"]), self)
                    return True
            QtWidgets.QToolTip.hideText()
            return True
        return super().event(ev)

    def paintEvent(self, _ev) -> None:
        p = QtGui.QPainter(self)
        p.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing)
        c, r = self._frame()
        pal = self.palette()
        fg = pal.color(QtGui.QPalette.ColorRole.WindowText)
        p.setPen(QtGui.QPen(fg, 2))
        p.setBrush(QtCore.Qt.BrushStyle.NoBrush)
        p.drawEllipse(c, r, r)
        nose = QtGui.QPolygonF(
            [
                QtCore.QPointF(c.x() - r * 0.1, c.y() - r * 0.99),
                QtCore.QPointF(c.x(), c.y() - r * 1.12),
                QtCore.QPointF(c.x() + r * 0.1, c.y() - r * 0.99),
            ]
        )
        p.drawPolyline(nose)
        for side in (-1, 1):
            p.drawArc(
                QtCore.QRectF(c.x() + side * r - r * 0.06, c.y() - r * 0.15, r * 0.12, r * 0.3),
                90 * 16 if side < 0 else -90 * 16,
                180 * 16,
            )
        font = p.font()
        font.setPixelSize(max(9, int(r * 0.085)))
        font.setBold(True)
        p.setFont(font)
        for e in self.electrodes:
            rect = self.electrode_rect(e["name"])
            p.setPen(QtGui.QPen(QtGui.QColor(20, 20, 20), 1))
            p.setBrush(COLORS.get(self.verdicts.get(e["name"]), COLORS[None]))
            p.drawEllipse(rect)
            p.setPen(QtGui.QColor(255, 255, 255))
            p.drawText(rect, QtCore.Qt.AlignmentFlag.AlignCenter, e["name"])
        # legend
        font.setBold(False)
        font.setPixelSize(11)
        p.setFont(font)
        y0 = self.height() - 22 * 3 + 4
        items = list(LABELS.items())
        for i, (key, text) in enumerate(items):
            col, row = i % 2, i // 2
            x = 8 + col * (self.width() / 2)
            y = y0 + row * 20
            p.setPen(QtCore.Qt.PenStyle.NoPen)
            p.setBrush(COLORS[key])
            p.drawEllipse(QtCore.QRectF(x, y + 3, 11, 11))
            p.setPen(fg)
            p.drawText(QtCore.QPointF(x + 16, y + 13), text)
        p.end()
