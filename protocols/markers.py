"""The vocabulary of the app's LSL marker stream (string markers, one channel, irregular rate).

Cue markers carry the class the participant is shown: ``cue/R``, ``cue/L``, ``cue/K``,
``cue/N``; ``cue/end`` closes the current cue. Structure markers: ``run/start``, ``run/end``,
``rest``, ``practice``. The simulated participant follows ``cue/*`` and ``rest``; the recorder
stores every marker as an annotation at its sample index.
"""

from __future__ import annotations

MARKER_STREAM_TYPE = "Markers"
MARKER_STREAM_NAME = "mi-teleop-markers"

#: Classes of the paper (SPEC.md): right hand, left hand, kicking (feet), no movement.
CLASSES = ("R", "L", "K", "N")
CUE_PREFIX = "cue/"
CUE_END = "cue/end"
REST = "rest"
RUN_START = "run/start"
RUN_END = "run/end"


def cue_marker(cls: str) -> str:
    if cls not in CLASSES:
        raise ValueError(f"unknown class {cls!r}; the classes are {', '.join(CLASSES)}")
    return CUE_PREFIX + cls


def parse_cue(marker: str) -> str | None:
    """The class a ``cue/X`` marker announces, else None (``cue/end`` included)."""
    if marker.startswith(CUE_PREFIX):
        cls = marker[len(CUE_PREFIX) :]
        if cls in CLASSES:
            return cls
    return None
