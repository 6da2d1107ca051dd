"""A fixed ``(n_samples, n_channels)`` ring buffer shared between the acquisition thread (one
writer) and any number of readers (scope, signal quality, decoder). Every access holds the lock;
readers always get copies, indexed by the absolute sample index of the merged 250 Hz grid."""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np


class RingBuffer:
    def __init__(self, n_samples: int, n_channels: int, dtype=np.float32):
        if n_samples <= 0 or n_channels <= 0:
            raise ValueError("a ring buffer needs at least one sample and one channel")
        self._data = np.full((n_samples, n_channels), np.nan, dtype=dtype)
        self._lock = threading.Lock()
        self._end = 0  # absolute index one past the newest sample
        self.changed = threading.Condition(self._lock)
        # (end after the write, time.monotonic() of the write) of recent writes: when a sample
        # became available to readers (the decoder's latency starts there)
        self._writes: deque[tuple[int, float]] = deque(maxlen=8192)

    @property
    def capacity(self) -> int:
        return self._data.shape[0]

    @property
    def n_channels(self) -> int:
        return self._data.shape[1]

    @property
    def end(self) -> int:
        """Absolute index one past the newest sample written."""
        with self._lock:
            return self._end

    def write(self, start: int, block: np.ndarray) -> None:
        """Write ``block`` at absolute index ``start``; must continue where the last write ended."""
        block = np.asarray(block)
        n = len(block)
        with self._lock:
            if start != self._end:
                raise ValueError(f"ring buffer write at {start} but the buffer ends at {self._end}")
            cap = self.capacity
            if n >= cap:
                block, start_eff = block[-cap:], start + n - cap
            else:
                start_eff = start
            i = start_eff % cap
            k = min(len(block), cap - i)
            self._data[i : i + k] = block[:k]
            self._data[: len(block) - k] = block[k:]
            self._end = start + n
            self._writes.append((self._end, time.monotonic()))
            self.changed.notify_all()

    def latest(self, n: int, cols: slice = slice(None)) -> tuple[np.ndarray, int]:
        """A copy of the newest ``n`` samples (fewer if not yet written) of columns ``cols``, and
        the absolute end index."""
        with self._lock:
            end = self._end
            return self._copy(max(0, end - min(n, self.capacity)), end, cols), end

    def get(self, start: int, stop: int, cols: slice = slice(None)) -> np.ndarray:
        """A copy of absolute samples ``start:stop``; raises if they are no longer (or not yet) held."""
        with self._lock:
            if stop > self._end or start < self._end - self.capacity or start > stop:
                raise IndexError(
                    f"samples {start}:{stop} are not in the buffer (it holds "
                    f"{max(0, self._end - self.capacity)}:{self._end})"
                )
            return self._copy(start, stop, cols)

    def written_at(self, index: int) -> float:
        """``time.monotonic()`` of the write that made sample ``index`` available (NaN if it is not
        written yet or too old to be remembered)."""
        with self._lock:
            if index >= self._end or not self._writes:
                return float("nan")
            t = float("nan")
            for end, when in reversed(self._writes):  # the sample is almost always a recent one
                if end <= index:
                    return t
                t = when
            return float("nan")  # older than the writes remembered

    @property
    def last_write(self) -> float:
        """``time.monotonic()`` of the newest write (-inf before the first)."""
        with self._lock:
            return self._writes[-1][1] if self._writes else float("-inf")

    def wait_for(self, index: int, timeout: float) -> bool:
        """Block until sample ``index`` has been written (``end > index``) or timeout."""
        with self._lock:
            return self.changed.wait_for(lambda: self._end > index, timeout)

    def _copy(self, start: int, stop: int, cols: slice = slice(None)) -> np.ndarray:
        cap = self.capacity
        n = stop - start
        i = start % cap
        if i + n <= cap:
            return self._data[i : i + n, cols].copy()
        return np.concatenate([self._data[i:, cols], self._data[: n - (cap - i), cols]])
