"""The researcher's robot view: the emergency stop, the robot's status, and during robot runs the
decoded vs. cued command (Fig. 4) with the run's live accuracy and the run-by-run accuracy
curve (Figs. 2-3).

A thin view: buttons only emit signals; ``show_status`` takes plain text; the timeline and the
curve are fed by the window from the controller's signals. GUI thread only."""

from __future__ import annotations

from PySide6 import QtCore, QtWidgets

from .accuracy_curve import AccuracyCurve
from .decoder_timeline import DecoderTimeline

ESTOP_STYLE = (
    "QPushButton { background: #c62828; color: white; font-size: 18px; font-weight: bold; "
    "border-radius: 6px; padding: 10px; } QPushButton:pressed { background: #8e0000; }"
)


class RobotPanel(QtWidgets.QWidget):
    estop_clicked = QtCore.Signal()
    rearm_clicked = QtCore.Signal()

    def __init__(self, labels: dict | None = None, parent=None):
        super().__init__(parent)
        self.estop = QtWidgets.QPushButton("EMERGENCY STOP\n[Space]")
        self.estop.setStyleSheet(ESTOP_STYLE)
        self.estop.setToolTip(
            "stops the robot at once (damping) and keeps it stopped until re-armed; Space works in both windows"
        )
        self.estop.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)  # Space must never 'click' another button
        self.estop.clicked.connect(self.estop_clicked)
        self.rearm = QtWidgets.QPushButton("Re-arm robot")
        self.rearm.setEnabled(False)
        self.rearm.clicked.connect(self.rearm_clicked)
        self.status = QtWidgets.QLabel("robot: —")
        self.status.setWordWrap(True)
        self.status.setAlignment(QtCore.Qt.AlignmentFlag.AlignTop | QtCore.Qt.AlignmentFlag.AlignLeft)
        self.timeline = DecoderTimeline(labels=labels)
        self.curve = AccuracyCurve()
        self.estop.setMinimumHeight(70)
        self.status.setMinimumWidth(260)
        side = QtWidgets.QVBoxLayout()
        side.addWidget(self.estop)
        side.addWidget(self.rearm)
        side.addWidget(self.status, 1)
        side_box = QtWidgets.QWidget()
        side_box.setLayout(side)
        side_box.setFixedWidth(300)
        lay = QtWidgets.QHBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.addWidget(side_box)
        lay.addWidget(self.timeline, 3)
        lay.addWidget(self.curve, 2)
        self.setMinimumHeight(280)

    def set_estopped(self, latched: bool) -> None:
        self.rearm.setEnabled(latched)
        self.estop.setText("STOPPED\nre-arm to go on" if latched else "EMERGENCY STOP\n[Space]")

    def show_status(self, text: str, alarm: bool = False) -> None:
        self.status.setText(text)
        self.status.setStyleSheet("color: #d73a49; font-weight: bold;" if alarm else "")
