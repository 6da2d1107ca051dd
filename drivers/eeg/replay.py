"""Replay a recording as live Unicorn-like LSL streams (``mi-teleop replay``).

Sources
-------
* one BDF recording written by :class:`~drivers.eeg.recording.RecordingWriter`: its 16
  channels become two headset streams (device 1 = the first 8 channels, device 2 = the next
  8; an 8-channel file gives one stream). Counters are rebuilt from the sample index
  (``counter = index + 1``). Where a device's channels are missing (a ``BAD_gap_*`` span,
  NaN on reading) that device's samples are not pushed, so its counter jumps exactly as it
  does after a Bluetooth dropout. Aux channels: accelerometer (0, 1, 0) g, gyroscope 0,
  battery 100 %, validation 1.
* one or two g.tec Unicorn Recorder CSVs, one headset stream each, with their original
  counters: a counter gap in the file is a dropout in the replay (time moves on, nothing is
  pushed). With two CSVs of different lengths the shorter stream stops early.

With ``loop=True`` the source restarts at its end; counters keep increasing across loops
(each loop adds the source's length), as a real headset's counter never goes back.
"""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from protocols.argtypes import finite_float

from . import outlets, unicorn
from .recording import RecordingError, read_recording

_N_AUX = unicorn.N_STREAM_CHANNELS - unicorn.N_EEG_PER_DEVICE
#: aux channels (8-16) of a replayed BDF sample; the counter is filled in per sample
BDF_AUX = np.array([0, 1, 0, 0, 0, 0, 100, 0, 1], dtype=np.float32)
#: the longest counter jump accepted in a CSV (a larger one means a corrupted file)
MAX_CSV_COUNTER_JUMP = int(60 * unicorn.SFREQ)
#: the fastest ``--speed`` (100 x real time: 25 000 samples a second per headset)
MAX_SPEED = 100.0


class ReplayError(ValueError):
    """A file cannot be replayed (the message names the file and the problem)."""


# ----------------------------------------------------------------------------- CSV


def read_unicorn_csv(path: str | Path) -> np.ndarray:
    """Read a g.tec Unicorn Recorder CSV: ``(n, 17)`` float32 in the stream's channel order."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ReplayError(f"{path}: no such file") from None
    except UnicodeDecodeError:
        raise ReplayError(f"{path} is not a Unicorn Recorder CSV: it is not a text file") from None
    except OSError as exc:
        raise ReplayError(f"cannot read {path}: {exc.strerror}") from exc
    lines = [(no, line) for no, line in enumerate(text.splitlines(), 1) if line.strip()]
    if not lines:
        raise ReplayError(f"{path} is not a Unicorn Recorder CSV: the file is empty")
    expected = list(unicorn.STREAM_COLUMNS)
    n_col = len(expected)

    def cells(line: str) -> list[str]:
        parts = [c.strip() for c in line.split(",")]
        return parts[:-1] if len(parts) == n_col + 1 and parts[-1] == "" else parts  # trailing comma

    header = cells(lines[0][1])
    if header != expected:
        missing = [c for c in expected if c not in header]
        extra = [c for c in header if c not in expected]
        detail = (
            (f"missing {missing}" if missing else "")
            + ("; " if missing and extra else "")
            + (f"unexpected {extra}" if extra else "")
        )
        raise ReplayError(
            f"{path} is not a Unicorn Recorder CSV: its header row has {len(header)} comma-separated "
            f"columns {detail or 'in another order'}; expected the {n_col} columns "
            f"{', '.join(expected)}"
        )
    body = lines[1:]
    if not body:
        raise ReplayError(f"{path}: the CSV has a header but no samples")
    rows = [cells(line) for _, line in body]
    for (no, _), row in zip(body, rows):
        if len(row) != n_col:
            raise ReplayError(f"{path}, line {no}: {len(row)} cells, expected {n_col}")
    try:
        data = np.array(rows).astype(np.float64)
    except ValueError:
        for (no, _), row in zip(body, rows):  # find the first bad cell and say where it is
            for name, cell in zip(expected, row):
                try:
                    float(cell)
                except ValueError:
                    raise ReplayError(f"{path}, line {no}, column {name!r}: {cell!r} is not a number") from None
        raise  # pragma: no cover
    bad = ~np.isfinite(data)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ReplayError(f"{path}, line {body[r][0]}, column {expected[c]!r}: {data[r, c]} is not finite")
    return data.astype(np.float32)


# ----------------------------------------------------------------------------- sources


@dataclass
class ReplaySource:
    """A sample source for :class:`~drivers.eeg.outlets.RealtimePusher`.

    One slot per 1/250 s: ``eeg`` ``(n, S, 8)``, ``aux`` ``(n or 1, S, 9)`` (channels 8-16),
    ``counter`` ``(n, S)`` and ``delivered`` ``(n, S)`` for ``S`` streams.
    """

    eeg: np.ndarray
    aux: np.ndarray
    counter: np.ndarray
    delivered: np.ndarray
    loop: bool = False
    position: int = 0
    laps: int = 0

    @property
    def n_slots(self) -> int:
        return len(self.eeg)

    @property
    def n_streams(self) -> int:
        return self.eeg.shape[1]

    def __call__(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        rows = np.empty((n, self.n_streams, unicorn.N_STREAM_CHANNELS), np.float32)
        delivered = np.zeros((n, self.n_streams), bool)
        done = 0
        while done < n:
            if self.position == self.n_slots:
                if not self.loop or self.n_slots == 0:
                    break
                self.position, self.laps = 0, self.laps + 1
            a = self.position
            k = min(n - done, self.n_slots - a)
            out = rows[done : done + k]
            out[..., : unicorn.N_EEG_PER_DEVICE] = self.eeg[a : a + k]
            out[..., unicorn.N_EEG_PER_DEVICE :] = self.aux[a : a + k] if len(self.aux) > 1 else self.aux
            out[..., unicorn.COUNTER_INDEX] = self.counter[a : a + k] + self.laps * self.n_slots
            delivered[done : done + k] = self.delivered[a : a + k]
            done += k
            self.position += k
        if done == 0:
            raise StopIteration
        return rows[:done], delivered[:done]


def source_from_recording(path: str | Path, loop: bool = False) -> ReplaySource:
    rec = read_recording(path)
    n_ch = rec.data.shape[1]
    per = unicorn.N_EEG_PER_DEVICE
    if n_ch not in (per, 2 * per):
        raise ReplayError(
            f"{path}: a replayed recording needs 8 or 16 EEG channels (one or two Unicorns); it has {n_ch}"
        )
    if abs(rec.sfreq - unicorn.SFREQ) > 1e-9:
        raise ReplayError(f"{path}: recorded at {rec.sfreq:g} Hz; a Unicorn stream is {unicorn.SFREQ:g} Hz")
    n, s = len(rec.data), n_ch // per
    eeg = rec.data.reshape(n, s, per)
    missing = np.isnan(eeg).any(axis=2)
    eeg = np.where(np.isnan(eeg), 0.0, eeg).astype(np.float32)
    counter = np.repeat(np.arange(1, n + 1, dtype=np.float64)[:, None], s, axis=1)
    return ReplaySource(eeg, np.broadcast_to(BDF_AUX, (1, s, _N_AUX)).copy(), counter, ~missing, loop)


def source_from_csvs(paths: Sequence[str | Path], loop: bool = False) -> ReplaySource:
    tables = []
    for p in paths:
        t = read_unicorn_csv(p)
        c = t[:, unicorn.COUNTER_INDEX].astype(np.int64)
        step = np.diff(c)
        if (step <= 0).any():
            row = int(np.flatnonzero(step <= 0)[0]) + 3  # file line of the offending sample
            raise ReplayError(f"{p}, line {row}: the counter does not increase ({c[row - 3]} -> {c[row - 2]})")
        if (step > MAX_CSV_COUNTER_JUMP).any():
            row = int(np.flatnonzero(step > MAX_CSV_COUNTER_JUMP)[0]) + 3
            raise ReplayError(f"{p}, line {row}: the counter jumps by more than {MAX_CSV_COUNTER_JUMP} samples")
        tables.append((t, c - c[0]))
    n = max(int(slots[-1]) + 1 for _, slots in tables)
    s = len(tables)
    eeg = np.zeros((n, s, unicorn.N_EEG_PER_DEVICE), np.float32)
    aux = np.zeros((n, s, _N_AUX), np.float32)
    counter = np.zeros((n, s))
    delivered = np.zeros((n, s), bool)
    for k, (t, slots) in enumerate(tables):
        eeg[slots, k] = t[:, unicorn.EEG_SLICE]
        aux[slots, k] = t[:, unicorn.N_EEG_PER_DEVICE :]
        counter[:, k] = t[0, unicorn.COUNTER_INDEX] + np.arange(n)
        delivered[slots, k] = True
    return ReplaySource(eeg, aux, counter, delivered, loop)


def load_source(files: Sequence[str | Path], loop: bool = False) -> ReplaySource:
    """One BDF recording, or one or two Unicorn Recorder CSVs."""
    files = [Path(f) for f in files]
    if not 1 <= len(files) <= 2:
        raise ReplayError(f"replay takes one BDF recording or one or two CSVs; got {len(files)} files")
    for f in files:
        if not f.is_file():
            raise ReplayError(f"{f}: no such file")
    kinds = {f.suffix.lower() for f in files}
    if kinds == {".bdf"}:
        if len(files) != 1:
            raise ReplayError("replay one BDF recording at a time (it holds both headsets)")
        try:
            return source_from_recording(files[0], loop)
        except RecordingError as exc:
            raise ReplayError(str(exc)) from exc
    if kinds == {".csv"}:
        return source_from_csvs(files, loop)
    raise ReplayError(
        f"cannot replay {', '.join(map(str, files))}: expected one .bdf recording or one or two "
        f"Unicorn Recorder .csv files"
    )


# ----------------------------------------------------------------------------- replay


class Replay:
    """Publishes a source as Unicorn-like LSL outlets (source_id = serial) in real time.

    ``open()`` creates the outlets (so a consumer can connect before the first sample);
    ``start()`` opens them if needed and starts pushing; the context manager does both.
    """

    def __init__(
        self,
        files: Sequence[str | Path],
        serials: Sequence[str] | None = None,
        speed: float = 1.0,
        loop: bool = False,
    ):
        if not 0 < speed < float("inf"):
            raise ReplayError(f"speed must be a finite number > 0; got {speed}")
        self.files = [Path(f) for f in files]
        self.source = load_source(self.files, loop)
        serials = tuple(serials or unicorn.DEFAULT_SIM_SERIALS)
        if len(serials) < self.source.n_streams:
            raise ReplayError(f"{self.source.n_streams} streams to replay but only {len(serials)} serials")
        self.serials = serials[: self.source.n_streams]
        self.speed = float(speed)
        self.outlets: list = []
        self.pusher: outlets.RealtimePusher | None = None
        self._lock = threading.Lock()

    def open(self) -> Replay:
        with self._lock:
            if not self.outlets:
                self.outlets = [outlets.open_unicorn_outlet(s) for s in self.serials]
        return self

    def start(self) -> Replay:
        self.open()
        with self._lock:
            if self.pusher is None:
                self.pusher = outlets.RealtimePusher(self.outlets, self.source, speed=self.speed).start()
        return self

    def stop(self) -> None:
        with self._lock:
            if self.pusher is not None:
                self.pusher.stop()
            self.outlets = []  # the streams disappear from the network

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the source has ended (never, with loop=True); True when it has."""
        return self.pusher is not None and self.pusher.finished.wait(timeout)

    @property
    def finished(self) -> bool:
        return self.pusher is not None and self.pusher.finished.is_set()

    def __enter__(self) -> Replay:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


# ----------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``mi-teleop replay FILE [FILE2] [--headsets S1,S2] [--speed X] [--loop]``."""
    parser.add_argument(
        "file", metavar="FILE", help="a BDF recording (both headsets) or a Unicorn Recorder CSV (headset 1)"
    )
    parser.add_argument("file2", metavar="FILE2", nargs="?", help="a second Unicorn Recorder CSV (headset 2)")
    parser.add_argument(
        "--headsets",
        metavar="S1,S2",
        help=f"serials (LSL source_id) to publish, device 1 first (default {','.join(unicorn.DEFAULT_SIM_SERIALS)})",
    )
    parser.add_argument(
        "--speed",
        type=finite_float(0.0, MAX_SPEED, lo_open=True),
        default=1.0,
        help=f"replay speed (2 = twice real time; at most {MAX_SPEED:g})",
    )
    parser.add_argument("--loop", action="store_true", help="restart at the end of the file")


def run(args: argparse.Namespace) -> int:
    """Run the replay until it ends or Ctrl+C; exit code 2 for a bad file or argument."""
    try:
        serials = unicorn.parse_headsets(args.headsets) if args.headsets else unicorn.DEFAULT_SIM_SERIALS
        files = [args.file] + ([args.file2] if args.file2 else [])
        replay = Replay(files, serials, speed=args.speed, loop=args.loop)
    except ValueError as exc:  # ReplayError included
        print(f"mi-teleop replay: error: {exc}", file=sys.stderr)
        return 2
    src = replay.source
    print(
        f"replaying {', '.join(map(str, replay.files))} ({src.n_slots / unicorn.SFREQ:.1f} s) as "
        + ", ".join(f"{s} (device {i + 1})" for i, s in enumerate(replay.serials))
        + f" at {replay.speed:g}x{', looping' if args.loop else ''}; Ctrl+C stops",
        flush=True,
    )
    try:
        with replay:
            while not replay.wait(0.2):
                pass
    except KeyboardInterrupt:
        pass
    return 0
