"""The video-source interface: the robot's camera as the participant screen sees it.

A :class:`VideoSource` produces :class:`Frame` s in its own thread and keeps only the newest:
:meth:`VideoSource.latest` never blocks and never queues, so a slow consumer (the participant
screen repainting at its own rate, which draws the crosshair on top) always shows the most
recent image and never falls behind. Implementations: the simulated first-person camera
(:class:`drivers.video.simcam.SimulatedCamera`) and the Go1's RTP/H.264 stream, any FFmpeg URL
or a webcam, decoded with PyAV (:class:`drivers.video.network.StreamCamera`).

Rules for implementations
-------------------------
* ``Frame.image`` is ``uint8``, ``(h, w, 3)``, RGB, C-contiguous and read-only (frames are
  shared between threads; a consumer that wants to draw into one copies it first).
* ``Frame.index`` counts the frames the source has produced since it was created (0, 1, ...);
  a gap means frames were dropped (decoder errors, a consumer that polled too slowly).
* ``Frame.t_capture`` is ``time.monotonic()`` when the picture was taken (for a network
  camera: when its first packet arrived, the best available estimate), so
  :meth:`Frame.age` is the latency the participant sees, minus the display's.
* ``start()`` and ``stop()`` are idempotent; ``latest()`` is ``None`` until the first frame.
  After ``stop()`` the last frame stays available.
* ``hold``: an optional callable, called from the source's thread. While it returns True the
  source defers its work (the simulated camera its render, a stream its decoding; packets still
  arrive and wait in the socket), for at most :data:`MAX_HOLD_S` at a time, so a hold that never
  ends never freezes the video, and one that raises counts as no hold. The study window sets it
  to the study's quiet windows (just before a cue onset, around each robot-run decision), so the
  camera takes no CPU and no GIL from the cue and the command. Each deferred picture is made as
  soon as the hold ends, and the views hold their own redraws meanwhile, so a participant never
  sees the difference.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Frame:
    """One video frame (see the module docstring for the rules on its fields)."""

    image: np.ndarray
    index: int
    t_capture: float

    def __post_init__(self):
        img = self.image
        if not (isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3):
            raise ValueError(
                f"Frame.image must be a uint8 (h, w, 3) RGB array, not {getattr(img, 'dtype', type(img))} "
                f"{getattr(img, 'shape', '')}"
            )
        if not img.flags.c_contiguous:
            img = np.ascontiguousarray(img)
        if img.flags.writeable:
            img = img.view()
            img.flags.writeable = False
        object.__setattr__(self, "image", img)

    @property
    def size(self) -> tuple[int, int]:
        """``(w, h)`` in pixels."""
        return self.image.shape[1], self.image.shape[0]

    def age(self, now: float | None = None) -> float:
        """Seconds since the frame was captured (``now`` defaults to ``time.monotonic()``)."""
        return (time.monotonic() if now is None else now) - self.t_capture


#: the longest a source defers its work for :attr:`VideoSource.hold` at a time (seconds)
MAX_HOLD_S = 0.25
#: how often a held source asks again whether the hold is over (seconds)
HOLD_POLL_S = 0.005


class VideoSource(ABC):
    """A camera: frames in its own thread, the newest one on demand."""

    #: while this returns True the source defers its work (see the module docstring)
    hold: Callable[[], bool] | None = None

    def wait_hold(self, stop: threading.Event) -> float:
        """In the source's thread, before its work: wait while :attr:`hold` says so (at most
        :data:`MAX_HOLD_S`, or until ``stop``). Returns the seconds waited."""
        hold = self.hold
        if hold is None:
            return 0.0
        t0 = time.monotonic()
        while not stop.is_set() and time.monotonic() - t0 < MAX_HOLD_S:
            try:
                if not hold():
                    break
            except Exception:  # noqa: BLE001 - a faulty hold never stops the video
                break
            stop.wait(HOLD_POLL_S)
        return time.monotonic() - t0

    @abstractmethod
    def start(self) -> None:
        """Start producing frames (idempotent)."""

    @abstractmethod
    def stop(self) -> None:
        """Stop producing frames and release the device (idempotent)."""

    @abstractmethod
    def latest(self) -> Frame | None:
        """The newest frame, or ``None`` before the first (non-blocking, thread-safe)."""

    @property
    @abstractmethod
    def size(self) -> tuple[int, int]:
        """``(w, h)`` of the frames in pixels."""

    @property
    @abstractmethod
    def fps(self) -> float:
        """Nominal frame rate (Hz)."""

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
