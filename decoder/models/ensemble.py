"""An ensemble of decoders that averages their class probabilities (e.g. ATCNet + RiemannTS).

``ProbEnsemble(members)``: ``forward(x)`` is the log of the mean of the members' softmax, so
``softmax(forward(x))`` is the mean probability (what ``predict_proba``, the decoder process and
``replay-decisions`` take). Every member sees the same window.

``hparams`` rebuilds it without the weights: ``{"members": [{"arch": "ATCNet", "hparams":
{...}}, ...]}``; the members' weights and buffers are in the ensemble's ``state_dict`` under
``members.0.``, ``members.1.``, ... (:mod:`decoder.model_files` saves and loads it like any model).
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["ProbEnsemble", "member_architectures"]


def member_architectures() -> dict[str, type]:
    """The architectures an ensemble member may have (by class name)."""
    from .atcnet import ATCNet
    from .eegnet import EEGNet
    from .riemann import RiemannTS

    return {"ATCNet": ATCNet, "EEGNet": EEGNet, "RiemannTS": RiemannTS}


def _spec(m) -> dict:
    return {"arch": type(m).__name__, "hparams": dict(m.hparams)}


class ProbEnsemble(nn.Module):
    """Mean probability of its members.

    Parameters
    ----------
    members : list of nn.Module or of dict
        The decoders (each with ``hparams``; the same number of outputs), or their specs
        ``{"arch": name, "hparams": {...}}`` (what ``hparams["members"]`` holds: fresh members
        whose weights a ``load_state_dict`` then fills).
    n_outputs, n_times : int, optional
        What ``hparams`` records (checked against the members; default: theirs).
    """

    def __init__(self, members, n_outputs: int | None = None, n_times: int | None = None):
        super().__init__()
        archs = member_architectures()
        built = []
        for k, m in enumerate(members):
            if isinstance(m, nn.Module):
                if type(m).__name__ not in archs:
                    raise ValueError(f"member {k} is a {type(m).__name__}; members must be {', '.join(archs)}")
                built.append(m)
            else:
                arch = m.get("arch") if isinstance(m, dict) else None
                if arch not in archs:
                    raise ValueError(f"member {k} has architecture {arch!r}; members must be {', '.join(archs)}")
                built.append(archs[arch](**dict(m.get("hparams") or {})))
        if not built:
            raise ValueError("an ensemble needs at least one member")
        outs = {int(m.hparams["n_outputs"]) for m in built}
        if len(outs) != 1:
            raise ValueError(f"the members have different numbers of outputs: {sorted(outs)}")
        if n_outputs is not None and int(n_outputs) not in outs:
            raise ValueError(f"n_outputs {n_outputs} but the members have {outs.pop()}")
        self.members = nn.ModuleList(built)
        self.hparams = {
            "members": [_spec(m) for m in built],
            "n_outputs": outs.pop(),
            "n_times": int(n_times or max(int(m.hparams.get("n_times", 0)) for m in built)),
        }

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``log(mean_k softmax(member_k(x)))``, float32 ``(B, n_outputs)``."""
        logp = torch.stack([torch.log_softmax(m(x).float(), dim=1) for m in self.members])
        return (torch.logsumexp(logp, dim=0) - math.log(len(self.members))).float()


class EnsembleForward(nn.Module):
    """What :func:`decoder.training.forward_module` runs for a :class:`ProbEnsemble`: the same
    mean of probabilities, each member through its own forward module (an ATCNet accelerated);
    they share the ensemble's parameters and give the same outputs."""

    def __init__(self, ensemble: ProbEnsemble, forwards):
        super().__init__()
        self.ensemble = ensemble
        self.forwards = list(forwards)  # plain list: the ensemble owns the parameters

    def invalidate(self, tensors=None) -> None:
        for f in self.forwards:
            if hasattr(f, "invalidate"):
                f.invalidate(tensors)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logp = torch.stack([torch.log_softmax(f(x).float(), dim=1) for f in self.forwards])
        return (torch.logsumexp(logp, dim=0) - math.log(len(self.forwards))).float()
