"""Windows and labels: the paper's counts, the labelling rule, splits that never share EEG."""

import numpy as np
import pytest

from decoder import windows as W
from protocols import markers as mk


def _ann(cues, lead_s=5.0):
    """cues: [(cls, seconds)] back to back from lead_s; returns annotations and length."""
    ann, t = [], lead_s
    for cls, dur in cues:
        ann.append((t, 0.0, mk.cue_marker(cls)))
        t += dur
        ann.append((t, 0.0, mk.CUE_END))
    return ann, int((t + 1) * 250)


def test_paper_protocol_gives_the_paper_counts():
    assert W.paper_counts() == {"per_dataset": 432, "pretrain_two_participants": 8640, "finetune_day_n": 1296}


def test_label_is_the_cue_at_the_last_sample_and_first_window_of_each_cue_is_left_out():
    ann, n = _ann([("N", 7), ("R", 7), ("N", 7), ("L", 7)], lead_s=8.0)
    t = np.arange(n, dtype=np.float32)[:, None]  # the sample index as the signal
    X, y, ends, owner, rep = W.extract(t, ann)
    onsets = [int(o * 250) for o, _d, txt in ann if txt != mk.CUE_END]
    assert rep.excluded_first == 4 and len(y) == 24  # 7 ends per 7 s cue, first one dropped
    for x, label, end in zip(X, y, ends):
        assert x[0, -1] == end and x[0, 0] == end - 1749  # window ending at t covers t-1749..t
        k = max(i for i, o in enumerate(onsets) if o <= end)
        assert mk.CLASSES[label] == "NRNL"[k]
        assert end - onsets[k] >= 250  # never the cue's first window
    assert np.all(np.diff(ends) % 250 == 0)  # one grid, every 250 samples


def test_windows_reaching_into_gaps_or_before_the_recording_are_dropped():
    ann, n = _ann([("N", 7), ("R", 7), ("N", 7)], lead_s=1.0)
    data = np.zeros((n, 2), np.float32)
    data[4000, 1] = np.nan
    X, y, ends, _o, rep = W.extract(data, ann)
    assert rep.no_history > 0 and rep.with_gaps > 0
    assert np.isfinite(X).all()
    assert all(e - 1749 > 4000 or e < 4000 for e in ends)


def test_recording_without_markers_is_refused_with_a_clear_message():
    with pytest.raises(W.WindowError, match="no cue markers"):
        W.extract(np.zeros((5000, 16)), [(1.0, 0.0, "run/start")])


def test_balance_keeps_the_rarest_class_count_per_run():
    y = np.array([3] * 9 + [0] * 3 + [1] * 3 + [3] * 6 + [2] * 2)
    g = np.array([0] * 15 + [1] * 8)
    kept = W.balance_indices(y, g, seed=1)
    assert sorted(np.bincount(y[kept[kept < 15]], minlength=4)) == [0, 3, 3, 3]
    assert list(np.bincount(y[kept[kept >= 15]], minlength=4)) == [0, 0, 2, 2]


def test_split_by_run_never_puts_one_run_on_both_sides():
    ws = W.WindowSet(
        np.zeros((6, 1, 3), np.float32), np.array([0, 1, 2, 3, 0, 1]), {"run": np.array([0, 0, 1, 1, 2, 2])}
    )
    train, test = ws.split("run", [1])
    assert set(train.groups["run"]) == {0, 2} and set(test.groups["run"]) == {1}
    with pytest.raises(KeyError, match="day"):
        ws.split("day", [0])
