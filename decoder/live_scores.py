"""A robot run's live accuracy, updated one decision at a time (no Qt).

A decision is ``(cued, decoded, scored)``: the cued class, the decoded class or None when no
decision was possible (EEG gaps, bad electrodes), and whether it counts (the first window of
each cue does not). The accuracy is the paper's: mean per-class recall over the cued classes
that have scored decisions (see :func:`decoder.metrics.balanced_accuracy`). A no-decision is
never the cued class, so it counts as wrong.
"""

from __future__ import annotations

from collections.abc import Iterable


class LiveScore:
    """Running counts of one run; :meth:`add` is O(1)."""

    def __init__(self):
        self.clear()

    def clear(self) -> None:
        self.support: dict[str, int] = {}  # scored decisions per cued class
        self.hits: dict[str, int] = {}  # of those, decoded == cued
        self.n_scored = 0
        self.n_correct = 0
        self.n_none = 0  # scored decisions without a decoded class

    def add(self, cued: str, decoded: str | None, scored: bool) -> None:
        if not scored:
            return
        self.n_scored += 1
        self.support[cued] = self.support.get(cued, 0) + 1
        if decoded is None:
            self.n_none += 1
        elif decoded == cued:
            self.n_correct += 1
            self.hits[cued] = self.hits.get(cued, 0) + 1

    @property
    def accuracy(self) -> float | None:
        """Mean per-class recall (0..1) over the cued classes seen; None before any scored decision."""
        if not self.support:
            return None
        return sum(self.hits.get(c, 0) / n for c, n in self.support.items()) / len(self.support)

    def result(self) -> tuple[float | None, int, int, int]:
        return self.accuracy, self.n_scored, self.n_correct, self.n_none


def live_accuracy(decisions: Iterable[tuple[str, str | None, bool]]) -> tuple[float | None, int, int, int]:
    """``(balanced accuracy 0..1 or None, n_scored, n_correct, n_none)`` over the scored decisions.

    ``n_none`` counts the scored decisions that had no decoded class."""
    score = LiveScore()
    for cued, decoded, scored in decisions:
        score.add(cued, decoded, scored)
    return score.result()


def accuracy_text(result: tuple[float | None, int, int, int]) -> str:
    """The timeline's label for a :func:`live_accuracy` result."""
    acc, n_scored, n_correct, n_none = result
    if acc is None:
        return "run accuracy — (no scored decisions yet)"
    none = f", {n_none} no decision" if n_none else ""
    return f"run accuracy {acc * 100:.0f} % ({n_correct} of {n_scored} scored decisions correct{none}) · chance 25 %"
