"""LSL outlets that look exactly like the Unicorn LSL app's streams (used by the simulated
participant, replay and the tests)."""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import pylsl

from . import unicorn


def unicorn_stream_info(serial: str, name: str | None = None) -> pylsl.StreamInfo:
    """A stream description like the Unicorn LSL app's: type Data, 17 float32 channels at
    250 Hz, no channel labels, source_id = serial."""
    return pylsl.StreamInfo(
        name or serial,
        unicorn.STREAM_TYPE,
        unicorn.N_STREAM_CHANNELS,
        unicorn.SFREQ,
        pylsl.cf_float32,
        serial,
    )


def open_unicorn_outlet(serial: str, name: str | None = None) -> pylsl.StreamOutlet:
    return pylsl.StreamOutlet(unicorn_stream_info(serial, name), chunk_size=0, max_buffered=60)


class RealtimePusher:
    """Pushes a sample source into outlets at its real rate from a background thread.

    ``source(n)`` returns ``(rows, delivered)``: ``rows`` is ``(n, n_outlets, 17)`` float32,
    ``delivered`` is a boolean ``(n, n_outlets)`` mask; samples that were not delivered
    (simulated Bluetooth dropouts) are not pushed, but time moves on, so the headset's counter
    jumps. Every pushed sample carries its own timestamp ``t0 + i / sfreq`` on the LSL clock.
    ``source`` may raise StopIteration to end the stream.
    """

    def __init__(
        self,
        outlets: list[pylsl.StreamOutlet],
        source: Callable[[int], tuple[np.ndarray, np.ndarray]],
        sfreq: float = unicorn.SFREQ,
        period: float = 0.02,
        speed: float = 1.0,
    ):
        self.outlets = outlets
        self.source = source
        self.sfreq = sfreq
        self.period = period
        self.speed = speed
        self.n_generated = 0
        self.t0: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lsl-pusher", daemon=True)
        self.finished = threading.Event()

    def start(self) -> RealtimePusher:
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    def run_forever(self) -> None:
        """Run in the calling thread until stopped or the source ends."""
        self._run()

    def _run(self) -> None:
        try:
            self.t0 = pylsl.local_clock()
            while not self._stop.is_set():
                now = pylsl.local_clock()
                due = int((now - self.t0) * self.sfreq * self.speed) - self.n_generated
                if due > 0:
                    try:
                        rows, delivered = self.source(due)
                    except StopIteration:
                        return
                    idx = self.n_generated + np.arange(len(rows))
                    stamps = self.t0 + idx / (self.sfreq * self.speed)
                    for k, outlet in enumerate(self.outlets):
                        keep = delivered[:, k]
                        if keep.any():
                            outlet.push_chunk(
                                np.ascontiguousarray(rows[keep, k, :], dtype=np.float32),
                                stamps[keep].tolist(),
                            )
                    self.n_generated += len(rows)
                    if len(rows) < due:
                        return
                self._stop.wait(self.period)
        finally:
            self.finished.set()
