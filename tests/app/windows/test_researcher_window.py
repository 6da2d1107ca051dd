"""The researcher and participant windows, offscreen with pytest-qt, on real LSL streams."""

import numpy as np
import pytest
from PySide6 import QtCore, QtGui

from app.session.live import LiveSession
from app.windows.main_window import ResearcherWindow
from drivers.eeg import unicorn
from drivers.eeg.recording import read_recording
from drivers.eeg.simulator import SimSettings, SimulatedHeadsets
from widgets.participant import ParticipantScreen


@pytest.fixture
def sim_factory(serials):
    started = []

    def make(**kw):
        sim = SimulatedHeadsets(SimSettings(serials=serials, **kw), follow_markers=False).start()
        started.append(sim)
        return sim

    yield make
    for s in started:
        s.stop()


@pytest.fixture
def window(qtbot, tmp_path, serials):
    live = LiveSession(serials, tmp_path / "data", markers=False).start()
    win = ResearcherWindow(live)
    qtbot.addWidget(win)
    win.show()
    yield win
    win.close()
    live.close()


def connected(win):
    return all(s.state == "connected" for s in win.session.acq.status())


def test_live_scope_status_and_quality_on_the_simulated_participant(qtbot, window, sim_factory):
    sim_factory(seed=3)
    qtbot.waitUntil(lambda: connected(window) and window.session.acq.end > 3 * 250, timeout=15000)
    qtbot.wait(600)
    assert "● ok" in window.status_panel.state_text(0) and "● ok" in window.status_panel.state_text(1)
    assert window.status_panel.cells[0]["rate"].text().endswith("Hz")
    # the scope draws the newest samples of every lane, each within its +-50 uV lane
    for k in range(16):
        x, y = window.scope.lane(k)
        assert len(x) >= 500 and np.isfinite(y).sum() >= 500
        assert np.nanmax(np.abs(y)) <= 50.0 + 1e-3
        assert np.nanstd(y) > 1.0  # real EEG, not a flat line
    # the simulated participant's electrodes pass the +-50 uV rule (blinks aside)
    verdicts = {n: window.headmap.verdict(n) for n in unicorn.CHANNEL_NAMES}
    assert all(v is not None for v in verdicts.values())
    assert sum(v == "good" for v in verdicts.values()) >= 13


def test_recording_with_a_bad_electrode_asks_first_and_stores_the_verdicts(qtbot, window, sim_factory, monkeypatch):
    sim_factory(seed=4, bad_electrode="C4")
    qtbot.waitUntil(lambda: connected(window) and window.session.acq.end > 3 * 250, timeout=15000)
    qtbot.waitUntil(lambda: window.headmap.verdict("C4") not in (None, "good"), timeout=5000)
    asked = []
    monkeypatch.setattr(window, "confirm_bad_electrodes", lambda bad: asked.append(bad) or False)
    assert window.start_recording() is False
    assert "C4" in [q.channel for q in asked[0]]
    assert window.session.recorder is None and not window.session.db.recordings()

    monkeypatch.setattr(window, "confirm_bad_electrodes", lambda bad: True)
    window.code_edit.setText("P07")
    with qtbot.waitSignal(window.recording_started, timeout=2000):
        assert window.start_recording()
    assert not window.record_button.isEnabled() and window.stop_button.isEnabled()
    qtbot.wait(1500)
    with qtbot.waitSignal(window.recording_stopped, timeout=5000):
        window.stop_recording()
    db = window.session.db
    (row,) = db.recordings()
    assert row["status"] == "complete" and row["n_samples"] >= 250
    checks = {r["channel"]: r for r in db.db["quality_checks"].rows_where("recording_id = ?", [row["id"]])}
    assert len(checks) == 16 and checks["C4"]["verdict"] != "good" and checks["C4"]["accepted"] == 1
    rec = read_recording(window.session.data_dir / row["path"])
    assert rec.data.shape == (row["n_samples"], 16)
    assert "P07" in row["path"] and window.rec_label.text().startswith("saved")


def test_a_lost_headset_shows_as_lost(qtbot, window, sim_factory):
    sim = sim_factory(seed=5)
    qtbot.waitUntil(lambda: connected(window), timeout=15000)
    sim.stop()
    qtbot.waitUntil(lambda: "LOST" in window.status_panel.state_text(0), timeout=1500)
    assert "LOST" in window.status_panel.state_text(1)
    assert "device 1" in window.status_panel.message.text()


def test_a_name_is_refused_as_participant_code(qtbot, window, monkeypatch):
    shown = []
    monkeypatch.setattr("PySide6.QtWidgets.QMessageBox.warning", lambda *a: shown.append(a[2]))
    window.code_edit.setText("Alice")
    assert window.start_recording() is False
    assert "pseudonymous" in shown[0]


def test_participant_screen_shows_a_crosshair_and_a_small_arrow_for_the_cue(qtbot):
    screen = ParticipantScreen()
    qtbot.addWidget(screen)
    screen.resize(800, 600)
    screen.show()

    def pixel(img, x, y):
        """The brightest pixel of the 3 x 3 around (x, y) (lines are antialiased)."""
        cols = [QtGui.QColor(img.pixel(x + dx, y + dy)) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
        return max(cols, key=lambda c: c.lightness())

    img = screen.grab().toImage()
    c = pixel(img, 400, 300)
    assert c.lightness() > 200  # white crosshair at the centre
    assert pixel(img, 400, 330).lightness() < 80  # background away from the cross
    screen.set_cue("R")
    img = screen.grab().toImage()
    right = pixel(img, 440, 300)
    assert right.red() > 200 and right.green() > 150 and right.blue() < 80  # yellow arrow, right
    assert pixel(img, 380, 300).blue() > 200  # left arm is still the plain white crosshair
    screen.set_cue("N")
    assert screen.arrow_direction() is None
    screen.set_message("Rest", "next run in 30 s")
    img = screen.grab().toImage()
    assert screen.cue is None


def test_scope_lanes_hold_each_channel_clipped_to_50_uv_with_gaps_left_open(qtbot):
    from widgets.scope import ScopeWidget

    scope = ScopeWidget(unicorn.CHANNEL_NAMES)
    qtbot.addWidget(scope)
    t = np.arange(2500) / 250
    data = np.stack([np.sin(2 * np.pi * (1 + j) * t) * (10 + j) for j in range(16)], axis=1).astype(np.float32)
    data[:, 5] *= 8  # P3 far beyond +-50 uV
    data[1000:1100, 9] = np.nan  # FC3 dropout
    scope.set_data(data)
    x, y = scope.lane(0)
    np.testing.assert_allclose(y, data[:, 0], atol=1e-4)
    assert x[-1] == 0 and abs(x[0] + 10) < 0.01
    _, y5 = scope.lane(5)
    assert np.nanmax(y5) == 50 and scope.clipped[5] and not scope.clipped[0]
    _, y9 = scope.lane(9)
    assert np.isnan(y9[1000:1100]).all() and np.isfinite(y9[:999]).all()

    def strokes(curve) -> int:  # the pen lifts at each lane's end and at each gap
        path = curve.getPath()
        return sum(path.elementAt(i).isMoveTo() for i in range(path.elementCount()))

    assert strokes(scope.curves[0]) == 8  # device 1: eight lanes, none joined to the next
    assert strokes(scope.curves[1]) == 9  # device 2: eight lanes, FC3 broken by its dropout
    ticks = scope.plot.getPlotItem().getAxis("left")._tickLevels[0]
    assert "! P3" in [label for _, label in ticks]


@pytest.mark.timeout(1500)
def test_the_results_menu_opens_the_browser_and_writes_the_report_without_blocking(
    qtbot, tmp_path, serials, autopilot_study
):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(autopilot_study.data, data)
    live = LiveSession(serials, data, markers=False).start()
    win = ResearcherWindow(live)
    qtbot.addWidget(win)
    win.show()
    try:
        browser = win.open_browser()
        qtbot.addWidget(browser)
        assert len(browser.browser.session_ids()) == 2  # P01's day 0 and day 1
        ticks = []
        timer = QtCore.QTimer()
        timer.timeout.connect(lambda: ticks.append(1))
        timer.start(20)
        with qtbot.waitSignal(win.report_done, timeout=60000) as sig:
            win.write_report(tmp_path / "report")
        timer.stop()
        message, ok = sig.args
        assert ok, message
        assert (tmp_path / "report" / "report.html").exists() and "report written" in win.statusBar().currentMessage()
        assert len(ticks) >= 3  # the GUI thread went on while the report was written
    finally:
        win.close()
        live.close()
