import math

import numpy as np
import pytest

from decoder import metrics as M


def test_accuracy_is_mean_per_class_recall_not_raw_accuracy():
    # robot runs: N three times as frequent; always answering N is 60 % raw but chance here
    y = np.array([3] * 9 + [0, 1, 2] * 2)
    always_n = np.full_like(y, 3)
    assert (always_n == y).mean() == pytest.approx(0.6)
    assert M.balanced_accuracy(y, always_n) == pytest.approx(0.25)
    assert M.cohen_kappa(y, always_n) == pytest.approx(0.0)


def test_confusion_recall_kappa_on_a_worked_example():
    y = [0, 0, 1, 1, 2, 2, 3, 3]
    p = [0, 1, 1, 1, 2, 0, 3, 3]
    ev = M.evaluate(y, p)
    assert ev.confusion[0] == [1, 1, 0, 0] and ev.confusion[2] == [1, 0, 1, 0]
    assert ev.recall == {"R": 0.5, "L": 1.0, "K": 0.5, "N": 1.0}
    assert ev.balanced_accuracy == pytest.approx(0.75)
    # p_o = 6/8, p_e = (2*2 + 2*3 + 2*1 + 2*2) / 64 = 16/64
    assert ev.kappa == pytest.approx((0.75 - 0.25) / 0.75)
    assert "75.0%" in ev.summary()


def test_absent_class_is_not_counted_as_missed():
    assert M.balanced_accuracy([0, 0, 1], [0, 0, 1]) == 1.0
    assert math.isnan(M.evaluate([0, 1], [0, 1]).recall["K"])


def test_wolpaw_itr():
    assert M.wolpaw_itr(1.0, 4, 1.0) == pytest.approx(120.0)  # 2 bits per decision, 60 per minute
    assert M.wolpaw_itr(0.25, 4) == 0.0
    p = 0.7
    bits = 2 + p * math.log2(p) + (1 - p) * math.log2((1 - p) / 3)
    assert M.wolpaw_itr(p, 4, 2.0) == pytest.approx(bits * 30)


def test_bad_labels_are_named():
    with pytest.raises(ValueError, match="outside"):
        M.confusion_matrix([0, 5], [0, 1])
    with pytest.raises(ValueError, match="2 true labels but 1"):
        M.confusion_matrix([0, 1], [0])
