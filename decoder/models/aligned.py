"""A decoder behind a fixed Euclidean-alignment filter: ``Aligned(inner, A)(x) = inner(A @ x)``.

``A`` (``C x C`` float32, a buffer, never trained) is the participant's reference matrix
``R^{-1/2}`` from their calibration windows only (:func:`decoder.alignment.reference_matrix`), so
the model applies the same causal spatial filter to every later window: validation, robot runs
(:mod:`decoder.inference_process`), ``evaluate`` and ``replay-decisions`` need nothing else.

``hparams`` rebuilds it without the weights: ``{"inner": {"arch": "ATCNet", "hparams": {...}},
"n_chans", "n_times", "n_outputs"}``; ``A`` is in the ``state_dict`` as ``A`` and the inner
model's weights under ``inner.`` (:mod:`decoder.model_files` saves and loads it like any model).
Fine-tuning trains the inner network: its parameter names carry the ``inner.`` prefix
(:func:`decoder.training.finetune_trainable`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

__all__ = ["Aligned", "AlignedForward", "inner_architectures"]


def inner_architectures() -> dict[str, type]:
    """The architectures an aligned model may wrap (by class name)."""
    from .ensemble import ProbEnsemble, member_architectures

    return {**member_architectures(), "ProbEnsemble": ProbEnsemble}


class Aligned(nn.Module):
    """``inner(A @ x)`` with a fixed alignment matrix ``A``.

    Parameters
    ----------
    inner : nn.Module or dict
        The decoder (ATCNet, EEGNet, RiemannTS or ProbEnsemble, with ``hparams``), or its spec
        ``{"arch": name, "hparams": {...}}`` (a fresh one that ``load_state_dict`` then fills).
    A : array_like, optional
        ``(C, C)`` alignment matrix (default: the identity, what a load then overwrites).
    n_chans, n_times, n_outputs : int, optional
        What ``hparams`` records (checked against the inner model; default: its own).
    """

    def __init__(self, inner, A=None, n_chans: int | None = None, n_times: int | None = None, n_outputs=None):
        super().__init__()
        archs = inner_architectures()
        if isinstance(inner, nn.Module):
            if type(inner).__name__ not in archs:
                raise ValueError(f"cannot align a {type(inner).__name__}; the inner model must be {', '.join(archs)}")
        else:
            arch = inner.get("arch") if isinstance(inner, dict) else None
            if arch not in archs:
                raise ValueError(f"inner architecture {arch!r}; it must be {', '.join(archs)}")
            inner = archs[arch](**dict(inner.get("hparams") or {}))
        hp = dict(inner.hparams)
        c = int(n_chans or hp.get("n_chans") or (np.asarray(A).shape[0] if A is not None else 0))
        if c <= 0:
            raise ValueError("the number of channels is unknown: pass A or n_chans")
        if A is None:
            A = np.eye(c)
        A = torch.as_tensor(np.asarray(A, dtype=np.float64), dtype=torch.float32).clone()
        if A.shape != (c, c):
            raise ValueError(f"the alignment matrix has shape {tuple(A.shape)}, not ({c}, {c})")
        if not torch.isfinite(A).all():
            raise ValueError("the alignment matrix holds NaN or inf")
        if "n_chans" in hp and int(hp["n_chans"]) != c:
            raise ValueError(f"the inner model takes {hp['n_chans']} channels, the alignment matrix {c}")
        self.inner = inner
        self.register_buffer("A", A)
        self.hparams = {
            "inner": {"arch": type(inner).__name__, "hparams": hp},
            "n_chans": c,
            "n_times": int(n_times or hp.get("n_times", 0)),
            "n_outputs": int(n_outputs or hp["n_outputs"]),
        }

    def align(self, x: torch.Tensor) -> torch.Tensor:
        return torch.matmul(self.A.to(x.dtype), x)

    def apply_constraints(self) -> None:
        """The inner network's max-norm constraints (the trainer calls this after every step)."""
        constrain = getattr(self.inner, "apply_constraints", None)
        if callable(constrain):
            constrain()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``inner(A @ x)`` for windows ``(B, C, T)``."""
        return self.inner(self.align(x))


class AlignedForward(nn.Module):
    """What :func:`decoder.training.forward_module` runs for an :class:`Aligned`: ``A @ x`` then
    the inner model's forward module (an ATCNet accelerated); same parameters, same outputs."""

    def __init__(self, aligned: Aligned, inner_forward: nn.Module):
        super().__init__()
        self.aligned = aligned
        self.forwards = [inner_forward]  # plain list: the aligned model owns the parameters

    def invalidate(self, tensors=None) -> None:
        if hasattr(self.forwards[0], "invalidate"):
            self.forwards[0].invalidate(tensors)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forwards[0](self.aligned.align(x))
