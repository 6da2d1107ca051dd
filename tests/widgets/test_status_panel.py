"""The headset panel tells a silent headset (late samples, stream open) from a lost one."""

from __future__ import annotations

from drivers.eeg.acquisition import HeadsetStatus
from widgets.status import HeadsetStatusPanel


def test_a_silent_headset_shows_as_silent_with_its_message_and_a_lost_one_as_lost(qtbot):
    panel = HeadsetStatusPanel()
    qtbot.addWidget(panel)
    panel.set_status(
        [
            HeadsetStatus(0, "UN-1", "silent", "no samples from 'UN-1' for 0.4 s", rate_hz=250.0),
            HeadsetStatus(1, "UN-2", "lost", "stream 'UN-2' disappeared; waiting for it to come back"),
        ]
    )
    assert "silent" in panel.state_text(0) and "LOST" not in panel.state_text(0)
    assert "LOST" in panel.state_text(1)
    assert panel.message.text().splitlines() == [
        "device 1: no samples from 'UN-1' for 0.4 s",
        "device 2: stream 'UN-2' disappeared; waiting for it to come back",
    ]
    panel.set_status([HeadsetStatus(0, "UN-1", "connected"), HeadsetStatus(1, "UN-2", "connected")])
    assert "ok" in panel.state_text(0) and panel.message.text() == ""
