"""The robot-run accuracy views: live accuracy, the decoder timeline (Fig. 4), the per-run curve (Figs. 2-3)."""

import math

import numpy as np
import pytest
from PySide6 import QtGui

from decoder.live_scores import LiveScore, accuracy_text, live_accuracy
from widgets.accuracy_curve import AccuracyCurve
from widgets.decoder_timeline import DecoderTimeline


# ---- live accuracy (pure) -----------------------------------------------------------------
def test_perfect_and_all_wrong_runs():
    perfect = [(c, c, True) for c in "RLKNNN"]
    assert live_accuracy(perfect) == (1.0, 6, 6, 0)
    wrong = [("R", "L", True), ("L", "K", True), ("K", "N", True), ("N", "R", True)]
    assert live_accuracy(wrong) == (0.0, 4, 0, 0)


def test_it_is_the_mean_recall_over_the_classes_present():
    # N: 3 of 4 right, R: 1 of 2 right, L and K never cued -> (0.75 + 0.5) / 2
    d = [("N", "N", True)] * 3 + [("N", "K", True), ("R", "R", True), ("R", "N", True)]
    acc, n, ok, none = live_accuracy(d)
    assert acc == pytest.approx(0.625) and (n, ok, none) == (6, 4, 0)


def test_unscored_decisions_are_ignored_and_none_counts_wrong():
    d = [
        ("R", "L", False),
        ("R", None, False),  # first windows: not counted at all
        ("R", "R", True),
        ("R", None, True),
        ("N", "N", True),
        ("N", None, True),
    ]
    assert live_accuracy(d) == (pytest.approx(0.5), 4, 2, 2)
    assert live_accuracy([("R", "R", False)]) == (None, 0, 0, 0)
    assert live_accuracy([]) == (None, 0, 0, 0)


def test_the_running_score_matches_the_batch_function_and_formats_the_label():
    rng = np.random.default_rng(0)
    score, seen = LiveScore(), []
    for _ in range(200):
        d = (rng.choice(list("RLKN")), rng.choice(list("RLKN") + [None]), bool(rng.random() > 0.15))
        score.add(*d)
        seen.append(d)
    assert score.result() == live_accuracy(seen)
    text = accuracy_text((0.62, 108, 43, 2))
    assert text.startswith("run accuracy 62 % (43 of 108 scored decisions correct, 2 no decision)")
    assert "no decision" not in accuracy_text((0.5, 10, 5, 0))


# ---- decoder timeline -----------------------------------------------------------------------
CUES = [(0.0, 7.0, "N"), (7.0, 14.0, "R"), (14.0, 21.0, "N"), (21.0, 28.0, "K")]


@pytest.fixture
def timeline(qtbot):
    w = DecoderTimeline()
    qtbot.addWidget(w)
    w.resize(800, 300)
    w.start_run("P02 · day 1 · run 3", 28.0, CUES)
    return w


def test_cued_line_covers_the_run_as_steps_on_the_class_rows(timeline):
    x, y = timeline.cued_curve.getData()
    assert x[0] == 0.0 and x[-1] == 28.0
    rows = [timeline.row(c) for _, _, c in CUES]
    np.testing.assert_array_equal(y, np.repeat(rows, 2))
    np.testing.assert_array_equal(x, [0, 7, 7, 14, 14, 21, 21, 28])
    ticks = dict(timeline.plot.getPlotItem().getAxis("left")._tickLevels[0])
    assert ticks[timeline.row("R")] == "R · yaw left" and ticks[timeline.row("K")] == "K · forward"
    assert ticks[timeline.row(None)] == "no decision"
    assert timeline.title.text() == "P02 · day 1 · run 3"


def test_decisions_land_in_the_right_marker_item(timeline):
    timeline.add_decision(1, "N", "R", scored=False)  # first window: hollow, at its decoded row
    timeline.add_decision(2, "N", "N", scored=True)
    timeline.add_decision(3, "N", "L", scored=True)
    timeline.add_decision(4, "N", None, scored=True)
    timeline.add_decision(9, "R", "R", scored=True)

    def pts(kind):
        x, y = timeline.markers[kind].getData()
        return list(zip(x.tolist(), y.tolist()))

    assert pts("correct") == [(2.0, timeline.row("N")), (9.0, timeline.row("R"))]
    assert pts("wrong") == [(3.0, timeline.row("L"))]
    assert pts("none") == [(4.0, timeline.row(None))]
    assert pts("unscored") == [(1.0, timeline.row("R"))]
    # N: 1 of 3 scored, R: 1 of 1 -> (1/3 + 1) / 2 = 67 %
    assert timeline.accuracy.text().startswith("run accuracy 67 % (2 of 4 scored decisions correct, 1 no decision)")


def test_set_classes_moves_rows_and_keeps_the_decisions(timeline):
    timeline.add_decision(9, "R", "R", scored=True)
    timeline.set_classes(["R", "L", "K", "N"], {"R": "yaw_right", "L": "yaw_left"})
    assert timeline.row("R") == 0.0
    assert timeline.points("correct")[1].tolist() == [0.0]
    ticks = dict(timeline.plot.getPlotItem().getAxis("left")._tickLevels[0])
    assert ticks[0.0] == "R · yaw right" and ticks[3.0] == "N"


def test_clear_and_a_new_run_empty_the_plot(timeline):
    for t in range(1, 28):
        timeline.add_decision(t, "N", "N", scored=True)
    assert len(timeline.markers["correct"].getData()[0]) == 27
    timeline.clear()
    assert all(len(sp.getData()[0]) == 0 for sp in timeline.markers.values())
    assert len(timeline.cued_curve.getData()[0]) == 0
    assert timeline.accuracy.text() == ""
    timeline.start_run("run 4", 28.0, CUES)
    timeline.add_decision(2, "N", "K", scored=True)
    assert len(timeline.markers["wrong"].getData()[0]) == 1
    assert timeline.accuracy.text().startswith("run accuracy 0 % (0 of 1")


def test_many_decisions_grow_the_buffers_and_external_accuracy_text(qtbot):
    w = DecoderTimeline(auto_accuracy=False)
    qtbot.addWidget(w)
    cues = [(7.0 * i, 7.0 * (i + 1), "N" if i % 2 == 0 else "KRL"[i // 2 % 3]) for i in range(100)]
    w.start_run("long", 700.0, cues)
    for t in range(1, 701):
        w.add_decision(t, "N", "N", scored=True)
    assert len(w.markers["correct"].getData()[0]) == 700
    assert w.accuracy.text() == ""
    w.set_accuracy_text("run accuracy 100 %")
    assert w.accuracy.text() == "run accuracy 100 %"
    with pytest.raises(ValueError, match="unknown decoded class"):
        w.add_decision(701, "N", "X", scored=True)


# ---- accuracy curve -------------------------------------------------------------------------
@pytest.fixture
def curve(qtbot):
    w = AccuracyCurve()
    qtbot.addWidget(w)
    w.resize(800, 300)
    return w


def test_one_line_per_day_with_gaps_and_the_mean_in_the_legend(curve):
    curve.set_runs("Day 1", [(2, 60.0), (1, 70.0), (3, None), (4, 50.0)])
    curve.set_runs("Day 2", [(1, 40.0)])
    x, y = curve.line("Day 1")
    assert x.tolist() == [1, 2, 3, 4]
    assert y[0] == 70 and y[1] == 60 and math.isnan(y[2]) and y[3] == 50
    assert curve.legend_texts() == ["Day 1 · mean 60 %", "Day 2 · mean 40 %"]
    color1 = curve.lines["Day 1"].opts["pen"].color().name()
    # replacing a day's line keeps its colour and its legend row
    curve.set_runs("Day 1", [(1, 80.0), (2, None)])
    assert curve.line("Day 1")[0].tolist() == [1, 2] and math.isnan(curve.line("Day 1")[1][1])
    assert curve.legend_texts() == ["Day 1 · mean 80 %", "Day 2 · mean 40 %"]
    assert curve.lines["Day 1"].opts["pen"].color().name() == color1
    assert curve.lines["Day 2"].opts["pen"].color().name() != color1
    curve.set_runs("Day 3", [(1, None)])
    assert curve.legend_texts()[-1] == "Day 3 · no scored run"


def test_chance_line_rests_and_clear(curve):
    assert curve.chance.value() == 25.0
    curve.set_rests([6.5])
    assert [ln.value() for ln in curve.rest_lines] == [6.5]
    curve.set_rests([3.5, 9.5])
    assert [ln.value() for ln in curve.rest_lines] == [3.5, 9.5]
    assert all(ln.scene() is not None for ln in curve.rest_lines)
    curve.set_runs("Day 0", [(1, 55.0)])
    curve.clear()
    assert curve.lines == {} and curve.legend_texts() == [] and curve.rest_lines == []
    assert curve.plot.getPlotItem().viewRange()[0] == [0.5, 12.5]


# ---- what the user sees ---------------------------------------------------------------------
def _distinct_colors(img: QtGui.QImage, step: int = 7) -> int:
    return len({img.pixel(x, y) for x in range(0, img.width(), step) for y in range(0, img.height(), step)})


def test_both_widgets_render_non_blank_at_800_by_300(timeline, curve):
    for t in range(1, 28):
        timeline.add_decision(t, CUES[int(t // 7)][2], "N" if t % 3 else None, scored=t % 7 != 1)
    curve.set_runs("Day 1", [(r, 50.0 + r) for r in range(1, 13)])
    curve.set_rests([6.5])
    for w in (timeline, curve):
        w.show()
        img = w.grab().toImage()
        assert (img.width(), img.height()) == (800, 300)
        assert _distinct_colors(img) > 10
