"""Aligned models (decoder/models/aligned.py): ``inner(A @ x)`` with a fixed alignment matrix from
calibration windows, the same after a save/load round trip, through predict_proba, the accelerated
forward module, the online decoder (replay-decisions) and a real decoder child process;
fine-tuning trains only the inner network's fine-tuned blocks and never the alignment matrix."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from decoder import training as T
from decoder.alignment import align, reference_matrix
from decoder.inference_process import InferenceProcess
from decoder.model_files import load_model, save_model
from decoder.models.aligned import Aligned
from decoder.models.atcnet import ATCNet
from decoder.online import OnlineDecoder
from drivers.eeg import unicorn
from protocols.markers import CLASSES

pytestmark = pytest.mark.timeout(240)
C, N_TIMES = 16, 1750


def calibration(n=24, seed=0):
    """Windows whose channels have very different scales and a shared component (so ``A`` is far
    from a multiple of the identity), with labels 0..3."""
    rng = np.random.default_rng(seed)
    scales = np.linspace(2.0, 40.0, C)[:, None]
    common = rng.normal(0, 15, (n, 1, N_TIMES))
    X = (rng.normal(0, 1, (n, C, N_TIMES)) * scales + common).astype(np.float32)
    return X, np.arange(n) % 4


@pytest.fixture(scope="module")
def aligned_model():
    X, _ = calibration()
    A = reference_matrix(X)
    torch.manual_seed(5)
    inner = ATCNet(n_chans=C, n_outputs=4, n_times=N_TIMES).eval()
    return Aligned(inner, A).eval(), inner, A


def test_outputs_are_the_inner_model_on_aligned_windows_after_a_round_trip(tmp_path, aligned_model):
    model, inner, A = aligned_model
    X, _ = calibration(8, seed=1)
    want = T.predict_proba(inner, align(X, A))
    assert np.abs(want - T.predict_proba(inner, X)).max() > 1e-3  # the alignment changes the answers
    np.testing.assert_allclose(T.predict_proba(model, X), want, atol=1e-5)
    path = tmp_path / "aligned.pt"
    sha = save_model(path, model, channel_names=unicorn.CHANNEL_NAMES, meta={"alignment": "euclidean"})
    back, info = load_model(path, expected_sha256=sha, channel_names=unicorn.CHANNEL_NAMES)
    assert info.arch == "Aligned" and type(back.inner).__name__ == "ATCNet"
    np.testing.assert_allclose(back.A.numpy(), A, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(T.predict_proba(back, X), want, atol=1e-5)
    with torch.no_grad():  # the (accelerated) forward module the decoder process uses gives the same
        got = torch.softmax(T.forward_module(back)(torch.from_numpy(X)), dim=1).numpy()
    np.testing.assert_allclose(got, want, atol=1e-5)
    online = OnlineDecoder(back, CLASSES, unicorn.CHANNEL_NAMES)  # what replay-decisions runs
    for k in range(len(X)):
        np.testing.assert_allclose(online.probabilities(np.ascontiguousarray(X[k].T)), want[k], atol=1e-5)


def test_a_matrix_that_does_not_fit_the_network_is_refused():
    inner = ATCNet(n_chans=C, n_outputs=4, n_times=N_TIMES)
    with pytest.raises(ValueError, match="alignment matrix has shape"):
        Aligned(inner, np.eye(8))
    with pytest.raises(ValueError, match="NaN or inf"):
        Aligned(inner, np.full((C, C), np.nan))


def test_the_decoder_process_applies_the_stored_alignment(tmp_path, aligned_model):
    model, inner, A = aligned_model
    path = tmp_path / "aligned.pt"
    sha = save_model(path, model, channel_names=unicorn.CHANNEL_NAMES)
    X, _ = calibration(3, seed=2)
    want = T.predict_proba(inner, align(X, A))
    backend = InferenceProcess(path, expected_sha256=sha, channel_names=unicorn.CHANNEL_NAMES)
    try:
        backend.wait_ready(120.0)
        for k in range(len(X)):  # the app sends (samples, channels) windows
            np.testing.assert_allclose(backend.probabilities(np.ascontiguousarray(X[k].T)), want[k], atol=1e-5)
    finally:
        backend.close()


def test_finetuning_trains_the_inner_network_and_keeps_the_alignment(aligned_model):
    model, _inner, A = aligned_model
    names = T.freeze_for_finetuning(Aligned(ATCNet(n_chans=C, n_outputs=4, n_times=N_TIMES), A))
    assert names and all(n.startswith(("inner.conv_block.", "inner.max_norm_linears.")) for n in names)
    X, y = calibration(24, seed=3)
    cfg = T.TrainConfig(**{**T.FINETUNE.to_dict(), "epochs": 1, "device": "cpu", "num_threads": 1})
    result = T.finetune(model, X, y, config=cfg, min_per_class=1)
    tuned = result.model
    assert isinstance(tuned, Aligned) and result.epochs_done == 1
    before, after = model.state_dict(), tuned.state_dict()
    changed = {k for k in before if not torch.equal(before[k].cpu(), after[k].cpu())}
    assert "A" not in changed
    assert any(k.startswith("inner.conv_block.") for k in changed)
    trained = ("inner.conv_block.", "inner.max_norm_linears.")
    moved = [k for k in changed if not k.startswith(trained)]
    assert not moved, moved  # the attention and TCN blocks stay frozen, their BatchNorm statistics too
