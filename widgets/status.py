"""Stream status per headset: state, measured rate, dropped samples, battery."""

from __future__ import annotations

import math

from PySide6 import QtCore, QtWidgets

STATE_STYLE = {
    "connected": ("ok", "#2ea043"),
    "searching": ("searching…", "#d29922"),
    "silent": ("silent", "#d29922"),
    "lost": ("LOST", "#d73a49"),
    "error": ("wrong stream", "#d73a49"),
}


class HeadsetStatusPanel(QtWidgets.QGroupBox):
    COLUMNS = ("", "serial", "state", "rate", "dropped", "battery")

    def __init__(self, n_devices: int = 2, parent=None):
        super().__init__("Headsets", parent)
        grid = QtWidgets.QGridLayout(self)
        for j, h in enumerate(self.COLUMNS):
            lab = QtWidgets.QLabel(f"<b>{h}</b>")
            grid.addWidget(lab, 0, j)
        self.cells: list[dict[str, QtWidgets.QLabel]] = []
        for i in range(n_devices):
            row = {}
            for j, h in enumerate(self.COLUMNS):
                lab = QtWidgets.QLabel("—")
                lab.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
                grid.addWidget(lab, i + 1, j)
                row[h] = lab
            row[""].setText(f"<b>{i + 1}</b>")
            row[""].setToolTip(f"device {i + 1}")
            self.cells.append(row)
        self.message = QtWidgets.QLabel("")
        self.message.setWordWrap(True)
        self.message.setStyleSheet("color: #d73a49;")
        grid.addWidget(self.message, n_devices + 1, 0, 1, len(self.COLUMNS))

    def set_status(self, statuses) -> None:
        problems = []
        for st, row in zip(statuses, self.cells):
            text, color = STATE_STYLE.get(st.state, (st.state, "#888"))
            row["serial"].setText(st.serial)
            row["state"].setText(f'<span style="color:{color}; font-weight:bold">● {text}</span>')
            row["rate"].setText(f"{st.rate_hz:.1f} Hz")
            row["dropped"].setText(f"{st.dropped}" + (f" (+{st.late} late)" if st.late else ""))
            row["battery"].setText("—" if math.isnan(st.battery) else f"{st.battery:.0f} %")
            if st.state in ("silent", "lost", "error"):
                problems.append(f"device {st.device + 1}: {st.message}")
        self.message.setText("\n".join(problems))

    def state_text(self, device: int) -> str:
        return self.cells[device]["state"].text()
