"""argparse ``type=`` factories for the numbers of every ``mi-teleop`` command.

One place for them, low in the layers so that ``app/`` (the commands) and ``drivers/`` (the
``sim-eeg`` and ``replay`` options) share them. A bad value is refused while the arguments are
parsed, before the command does anything, with argparse's usual exit status 2 and a message
that names the option, the allowed range and the value::

    mi-teleop record: error: argument --seconds: must be a finite number > 0 and <= 86400, not 'nan'

Only the standard library.
"""

from __future__ import annotations

import argparse
import math

__all__ = ["finite_float", "int_range", "shown", "MAX_DAY", "MAX_SEED"]

#: the largest study day index the commands accept (a study of 27 years of daily sessions)
MAX_DAY = 10_000
#: the largest seed: seeds are stored in SQLite (signed 64-bit) and JSON
MAX_SEED = 2**63 - 1


def shown(text: str, limit: int = 40) -> str:
    """``repr`` of a user's text, shortened to ``limit`` characters for a message."""
    text = str(text)
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _num(x: float) -> str:
    return f"{x:g}"


def _int(v: int) -> str:
    return "2^63 - 1" if v == MAX_SEED else str(v)


def _range_text(lo, hi, lo_open: bool, hi_open: bool) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {_num(lo)}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {_num(hi)}")
    return " and ".join(parts)


def finite_float(
    lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False, note: str = ""
):
    """A ``type=`` that accepts a finite float in the range (``lo``/``hi`` None: unbounded;
    ``*_open``: that end excluded). ``note`` is added to the message, e.g. ``"the hard limit"``.
    NaN and infinities are always refused."""
    what = "a finite number" + (f" {_range_text(lo, hi, lo_open, hi_open)}" if lo is not None or hi is not None else "")
    if note:
        what += f" ({note})"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"must be {what}, not {shown(text)}") from None
        ok = math.isfinite(value)
        if ok and lo is not None:
            ok = value > lo if lo_open else value >= lo
        if ok and hi is not None:
            ok = value < hi if hi_open else value <= hi
        if not ok:
            raise argparse.ArgumentTypeError(f"must be {what}, not {shown(text)}")
        return value

    parse.__name__ = "number"  # argparse names the type in some messages
    return parse


def int_range(lo: int | None = None, hi: int | None = None, *, note: str = ""):
    """A ``type=`` that accepts a (decimal) integer ``lo <= value <= hi`` (None: unbounded)."""
    if lo is not None and hi is not None:
        what = f"an integer from {_int(lo)} to {_int(hi)}"
    elif lo is not None:
        what = f"an integer >= {_int(lo)}"
    elif hi is not None:
        what = f"an integer <= {_int(hi)}"
    else:
        what = "an integer"
    if note:
        what += f" ({note})"

    def parse(text: str) -> int:
        try:
            value = int(str(text).strip(), 10)
        except (TypeError, ValueError):  # also a number of more digits than int() converts
            raise argparse.ArgumentTypeError(f"must be {what}, not {shown(text)}") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"must be {what}, not {shown(text)}")
        return value

    parse.__name__ = "integer"
    return parse
