"""Model files: one ``.pt`` per trained model, loaded only when it is what it claims to be.

A file holds the architecture name and its constructor arguments, the weights, the channel
names in input order, the sampling rate, the window length, the class order and free
metadata (who and what it was trained on). It is written to a temporary name, fsynced and
renamed, so a crash leaves either the old file or the new one. It is read with
``torch.load(weights_only=True)``: no code from a file is ever run.

:func:`load_model` refuses, with a message that names the problem: a missing file, a file
whose SHA-256 differs from the registered one (changed or corrupted since training), a file
that is not a model file, another montage or channel order, another sampling rate, or
weights that do not fit the architecture.
"""

from __future__ import annotations

import hashlib
import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch

from protocols.markers import CLASSES

FORMAT = "mi-teleop-model/1"


class ModelFileError(ValueError):
    """A model file that must not be used, and why."""


def _architectures():
    from .models.aligned import Aligned
    from .models.ensemble import ProbEnsemble, member_architectures

    return {**member_architectures(), "ProbEnsemble": ProbEnsemble, "Aligned": Aligned}


@dataclass
class ModelInfo:
    """What a model file says about its model: the architecture and its constructor arguments,
    the input (channel names in order, sampling rate, window length), the class order, free
    metadata and the file's SHA-256."""

    arch: str
    hparams: dict
    channel_names: list[str]
    sfreq: float
    n_times: int
    classes: list[str]
    meta: dict = field(default_factory=dict)
    sha256: str = ""


def sha256_bytes(data: bytes) -> str:
    """The hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def save_model(
    path: str | os.PathLike,
    model: torch.nn.Module,
    *,
    channel_names,
    sfreq: float = 250.0,
    classes=CLASSES,
    meta: dict | None = None,
) -> str:
    """Write ``model`` to ``path`` atomically (temporary name, fsync, rename).

    Parameters
    ----------
    path : path
        The ``.pt`` file (its folder is created).
    model : nn.Module
        An ATCNet, EEGNet, RiemannTS or ProbEnsemble of them, or an Aligned one of those (its
        ``hparams`` rebuild it; an ensemble's members and an aligned model's inner model and
        alignment matrix are saved inside it).
    channel_names : sequence of str
        The electrodes in input order.
    sfreq : float
        Sampling rate the model was trained at (Hz).
    classes : sequence of str
        The class of each output, in order.
    meta : dict, optional
        Free metadata (who and what it was trained on); torch-serialisable plain values.

    Returns
    -------
    str
        The file's SHA-256 (what the database registers).

    Raises
    ------
    ModelFileError
        Another architecture, or the file could not be written (no partial file is left).
    """
    path = Path(path)
    arch = type(model).__name__
    if arch not in _architectures():
        raise ModelFileError(f"cannot save a {arch}: only {', '.join(_architectures())} models are supported")
    hp = dict(model.hparams)
    payload = {
        "format": FORMAT,
        "arch": arch,
        "hparams": hp,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "channel_names": list(channel_names),
        "sfreq": float(sfreq),
        "n_times": int(hp.get("n_times", 0)),
        "classes": list(classes),
        "meta": dict(meta or {}),
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    data = buf.getvalue()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise ModelFileError(f"could not write the model file {path}: {e.strerror or e}") from e
    return sha256_bytes(data)


def read_info(path: str | os.PathLike, expected_sha256: str | None = None) -> tuple[ModelInfo, dict]:
    """Read a model file without building the model.

    Parameters
    ----------
    path : path
        The model file.
    expected_sha256 : str, optional
        The registered SHA-256 the file must have.

    Returns
    -------
    info : ModelInfo
    state_dict : dict
        The weights (CPU tensors).

    Raises
    ------
    ModelFileError
        Missing or unreadable, another SHA-256, damaged, or not a mi-teleop model file.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ModelFileError(f"the model file {path} is missing") from None
    except OSError as e:
        raise ModelFileError(f"cannot read the model file {path}: {e.strerror or e}") from e
    digest = sha256_bytes(data)
    if expected_sha256 and digest != expected_sha256:
        raise ModelFileError(
            f"the model file {path} has changed or is corrupted since it was registered "
            f"(SHA-256 {digest[:12]}..., registered {expected_sha256[:12]}...); retrain or restore it"
        )
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many kinds for a damaged file
        raise ModelFileError(
            f"the model file {path} is damaged or not a model file ({type(e).__name__}: {e})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelFileError(f"{path} is not a mi-teleop model file (format {FORMAT})")
    info = ModelInfo(
        payload["arch"],
        dict(payload["hparams"]),
        list(payload["channel_names"]),
        float(payload["sfreq"]),
        int(payload["n_times"]),
        list(payload["classes"]),
        dict(payload.get("meta", {})),
        digest,
    )
    return info, payload["state_dict"]


def load_model(
    path: str | os.PathLike,
    *,
    expected_sha256: str | None = None,
    channel_names=None,
    sfreq: float | None = 250.0,
    classes=CLASSES,
) -> tuple[torch.nn.Module, ModelInfo]:
    """The model in ``path`` in eval mode, after every check (see the module docstring).

    Parameters
    ----------
    path : path
        The model file.
    expected_sha256 : str, optional
        The registered SHA-256 the file must have.
    channel_names : sequence of str, optional
        The montage the caller feeds, in order (None: not checked).
    sfreq : float, optional
        The caller's sampling rate (None: not checked).
    classes : sequence of str, optional
        The class order the caller expects (None: not checked).

    Returns
    -------
    model : nn.Module
        In eval mode, on the CPU.
    info : ModelInfo

    Raises
    ------
    ModelFileError
        The message names the problem (see the module docstring).
    """
    info, state = read_info(path, expected_sha256)
    if channel_names is not None and list(channel_names) != info.channel_names:
        want, have = list(channel_names), info.channel_names
        if sorted(want) == sorted(have):
            problem = "the same electrodes in another order"
        else:
            missing = [c for c in want if c not in have]
            extra = [c for c in have if c not in want]
            problem = "; ".join(
                p
                for p in (
                    f"it lacks {', '.join(missing)}" if missing else "",
                    f"it has {', '.join(extra)} instead" if extra else "",
                    f"{len(have)} channels, not {len(want)}" if len(have) != len(want) else "",
                )
                if p
            )
        raise ModelFileError(f"the model {path} was trained on another montage: {problem}")
    if sfreq is not None and abs(info.sfreq - sfreq) > 1e-6:
        raise ModelFileError(f"the model {path} expects {info.sfreq:g} Hz, not {sfreq:g} Hz")
    if classes is not None and list(classes) != info.classes:
        raise ModelFileError(f"the model {path} decodes classes {info.classes}, not {list(classes)}")
    archs = _architectures()
    if info.arch not in archs:
        raise ModelFileError(f"the model {path} is a {info.arch!r}, which this version cannot load")
    try:
        model = archs[info.arch](**info.hparams)
        model.load_state_dict(state, strict=True)
    except (TypeError, RuntimeError, ValueError) as e:
        raise ModelFileError(f"the weights in {path} do not fit a {info.arch} ({e})") from None
    model.eval()
    return model, info
