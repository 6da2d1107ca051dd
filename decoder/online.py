"""Online decoding: one 7 s window of the live high-passed signal -> class probabilities -> a
robot command (the run's accuracy is :mod:`decoder.live_scores`).

Pure code (numpy, torch): the decoder worker thread (:mod:`app.session.decoder_worker`) feeds it windows
from the acquisition's ring buffer; the tests feed it arrays.

Windows and the decision grid
-----------------------------
A robot run is decoded on the same grid as the offline windows (:mod:`decoder.windows`): the
window ends (exclusive end index ``e``, last sample ``e - 1``) at ``anchor + 250 k + 250`` for
k = 0, 1, ..., where ``anchor`` is the run's first cue onset on the merged sample grid; so a
decision is made every second on the sample clock, and the window that ends one second after a
cue's onset is that cue's first window, which the paper's accuracy leaves out (it is mostly the
previous cue's EEG).

No decision, never a guess
--------------------------
:func:`window_problem` refuses a window that holds any missing sample (NaN: a dropout or a lost
headset), a flat electrode (peak-to-peak under ``FLAT_UV`` over the window: dead or unplugged)
or a sample beyond ``max_abs_uv`` (default 200 µV: an electrode popping or a cable artefact, far
beyond EEG; the paper's ±50 µV rule is the signal *check* before a run, and eye blinks exceed it
within a run). A refused window gives a :class:`Decision` with ``cls = None`` and the reason,
and the command policy maps it to stand.

Command policy
--------------
:class:`CommandPolicy` maps the decided class through the protocol's mapping (the paper's:
R -> yaw_left, L -> yaw_right, K -> forward, N -> stand). Optional exponential smoothing of the
probabilities (``smoothing`` = weight of the past, 0 = off, as in the paper); a no-decision
resets it. Speeds are not the policy's: they are the robot's :class:`~drivers.robot.base.RobotLimits`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from protocols.commands import RobotCommand

from .windows import STEP, WINDOW

#: a channel whose peak-to-peak over the window is below this (µV) is flat
FLAT_UV = 0.1
#: default: a sample beyond this (µV) makes the window unusable
MAX_ABS_UV = 200.0


def window_problem(window: np.ndarray, channel_names, max_abs_uv: float = MAX_ABS_UV) -> str | None:
    """Why ``window`` (samples, channels) in µV cannot be decoded, or None when it can."""
    w = np.asarray(window)
    if w.ndim != 2 or w.shape[1] != len(channel_names):
        return f"window of shape {w.shape}, not (samples, {len(channel_names)})"
    nan = ~np.isfinite(w)
    if nan.any():
        cols = np.flatnonzero(nan.any(axis=0))
        n = int(nan.any(axis=1).sum())
        return f"{n} missing samples (gap) in {', '.join(channel_names[c] for c in cols[:4])}" + (
            f" and {len(cols) - 4} more" if len(cols) > 4 else ""
        )
    ptp = w.max(axis=0) - w.min(axis=0)
    flat = np.flatnonzero(ptp < FLAT_UV)
    if len(flat):
        return f"electrode {', '.join(channel_names[c] for c in flat)} flat"
    peak = np.abs(w).max(axis=0)
    wild = np.flatnonzero(peak > max_abs_uv)
    if len(wild):
        c = wild[int(np.argmax(peak[wild]))]
        return (
            f"electrode {', '.join(channel_names[c] for c in wild)} beyond ±{max_abs_uv:g} µV "
            f"({channel_names[c]} {peak[c]:.0f} µV)"
        )
    return None


@dataclass(frozen=True)
class Decision:
    """One decoded window. ``end``: exclusive end index of the window on the merged sample grid
    (its last sample is ``end - 1``). ``cls`` None = no decision (``reason`` says why).
    ``t_ready``: ``time.monotonic()`` when the window's last sample was in the buffer;
    ``t_decided`` when the probabilities were ready."""

    end: int
    cls: str | None
    probs: tuple[float, ...] | None
    reason: str = ""
    t_ready: float = math.nan
    t_decided: float = math.nan
    t_inference: float = math.nan  #: when the checks were done and the model was asked

    @property
    def inference_s(self) -> float:
        return self.t_decided - self.t_inference

    @property
    def compute_s(self) -> float:
        return self.t_decided - self.t_ready


class OnlineDecoder:
    """A trained model applied to single windows.

    Parameters
    ----------
    model : nn.Module or backend
        A torch module taking ``(batch, channels, samples)`` float32 µV and returning logits
        over ``classes``, run in this process (put in eval mode, accelerated when it is an
        ATCNet); or a backend with ``probabilities(window)`` such as
        :class:`decoder.inference_process.InferenceProcess` (the app's: the model in its own
        process).
    classes : sequence of str
        The class of each model output, in order (``protocols.markers.CLASSES``).
    channel_names : sequence of str
        The electrodes in window column order (named in the refusal reasons).
    window : int
        Samples a window must have (1750: 7 s at 250 Hz).
    max_abs_uv : float
        A sample beyond this (µV) refuses the window (:func:`window_problem`).
    """

    def __init__(self, model, classes, channel_names, *, window: int = WINDOW, max_abs_uv: float = MAX_ABS_UV):
        self.classes = list(classes)
        self.channel_names = list(channel_names)
        self.window = int(window)
        self.max_abs_uv = float(max_abs_uv)
        self.backend = model if hasattr(model, "probabilities") else None
        self.model = self.forward = None
        if self.backend is None:
            self.model = model.eval()
            try:
                from .training import forward_module

                self.forward = forward_module(model)
            except Exception:  # pragma: no cover - the plain module is always correct
                self.forward = model
            if hasattr(self.forward, "invalidate"):
                self.forward.invalidate()

    def probabilities(self, window: np.ndarray) -> np.ndarray:
        """Class probabilities of one ``(samples, channels)`` µV window, without the checks of
        :meth:`decide`; ``(n_classes,)`` float32."""
        if self.backend is not None:
            return self.backend.probabilities(window)
        x = torch.from_numpy(np.ascontiguousarray(np.asarray(window, dtype=np.float32).T))[None]
        with torch.inference_mode():
            logits = self.forward(x)
        return torch.softmax(logits.float(), dim=1)[0].numpy()

    def decide(self, window: np.ndarray, end: int, t_ready: float = math.nan) -> Decision:
        """The :class:`Decision` for one window.

        Parameters
        ----------
        window : numpy.ndarray
            ``(samples, channels)`` µV of the high-passed signal.
        end : int
            Exclusive end index of the window on the merged sample grid.
        t_ready : float
            ``time.monotonic()`` when its last sample was in the buffer.

        Returns
        -------
        Decision
            ``cls = None`` with the reason for a refused window (:func:`window_problem`, or
            the wrong length); otherwise the most probable class and the probabilities.
            An exception of the model propagates (the worker turns it into a stand and a
            message).
        """
        problem = window_problem(window, self.channel_names, self.max_abs_uv)
        if problem is None and len(window) != self.window:
            problem = f"window of {len(window)} samples, not {self.window}"
        if problem is not None:
            return Decision(end, None, None, problem, t_ready, time.monotonic())
        t_inference = time.monotonic()
        p = self.probabilities(window)
        return Decision(
            end, self.classes[int(np.argmax(p))], tuple(float(v) for v in p), "", t_ready, time.monotonic(), t_inference
        )


@dataclass
class CommandPolicy:
    """Decision -> robot command through the protocol's class -> command mapping.

    Parameters
    ----------
    mapping : dict
        Class -> command name or :class:`~protocols.commands.RobotCommand` (the paper's:
        R -> yaw_left, L -> yaw_right, K -> forward, N -> stand); every class needs one.
    classes : list of str
        The class of each probability, in order.
    smoothing : float
        Weight of the past in the exponential smoothing of the probabilities, in [0, 1)
        (0: off, as in the paper); a no-decision resets it.

    Raises
    ------
    ValueError
        ``smoothing`` outside [0, 1), a class without a command, or an unknown command.
    """

    mapping: dict
    classes: list
    smoothing: float = 0.0
    _avg: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        if not 0.0 <= float(self.smoothing) < 1.0:
            raise ValueError(f"smoothing must be in [0, 1), not {self.smoothing!r}")
        missing = [c for c in self.classes if c not in self.mapping]
        if missing:
            raise ValueError(f"the mapping has no command for class {', '.join(missing)}")
        self.mapping = {k: RobotCommand(v) for k, v in self.mapping.items()}

    def reset(self) -> None:
        """Forget the smoothed probabilities (a new run)."""
        self._avg = None

    def __call__(self, decision: Decision) -> tuple[RobotCommand, str | None]:
        """The command for ``decision`` and the class it follows (None: no decision -> stand)."""
        if decision.cls is None or decision.probs is None:
            self._avg = None
            return RobotCommand.STAND, None
        cls = decision.cls
        if self.smoothing > 0:
            p = np.asarray(decision.probs, dtype=float)
            self._avg = p if self._avg is None else self.smoothing * self._avg + (1 - self.smoothing) * p
            cls = self.classes[int(np.argmax(self._avg))]
        return self.mapping[cls], cls


# ---- the decision grid and the robot-control accuracy -------------------------------------------
def grid_end(anchor: int, k: int, step: int = STEP) -> int:
    """Exclusive end of the k-th window of a run whose first cue starts at sample ``anchor``."""
    return anchor + step * (k + 1)


@dataclass(frozen=True)
class CueSpan:
    start: int  #: first sample of the cue
    stop: int  #: one past its last sample
    cls: str


def label_window(end: int, cues: list[CueSpan]) -> tuple[str | None, bool]:
    """The cue shown at the window's last sample and whether the window counts (it is not the
    cue's first window, i.e. its last sample is at least ``STEP`` samples into the cue)."""
    last = end - 1
    for c in cues:
        if c.start <= last < c.stop:
            return c.cls, last - c.start >= STEP
    return None, False
