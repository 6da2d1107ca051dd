"""The Riemannian decoder (decoder/models/riemann.py) and the probability ensemble
(decoder/models/ensemble.py) on real eegmmidb windows: the torch module gives the fitted
pyriemann + scikit-learn pipeline's probabilities, absent classes are never decoded, model files
round-trip them with their checks, and the decoder process serves them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from decoder import windows as W
from decoder.edf_import import eegmmidb_event_map, eegmmidb_runs, read_labelled_edf
from decoder.inference_process import InferenceProcess
from decoder.model_files import ModelFileError, load_model, save_model
from decoder.models.atcnet import ATCNet
from decoder.models.ensemble import ProbEnsemble
from decoder.models.riemann import RiemannTS, fit_riemann
from decoder.training import forward_module, predict_proba
from drivers.eeg.filters import highpass
from drivers.eeg.unicorn import CHANNEL_NAMES
from tests import SHARED_DATA

EEGMMIDB = SHARED_DATA / "eegmmidb"


def _run_windows(subject: str, run: int):
    imp = read_labelled_edf(eegmmidb_runs(EEGMMIDB, subject)[run], eegmmidb_event_map(run))
    X, y, _ends, _owner, _rep = W.extract(highpass(imp.data), imp.annotations, imp.sfreq)
    return X, y


@pytest.fixture(scope="module")
def data():
    """S001: balanced 7 s windows of runs 4 + 6 (R, L, K, N) to fit, every window of run 8 to test."""
    parts = [_run_windows("S001", r) for r in (4, 6)]
    X = np.concatenate([p[0] for p in parts])
    y = np.concatenate([p[1] for p in parts])
    keep = W.balance_indices(y, None, 0)
    Xte, yte = _run_windows("S001", 8)
    return X[keep], y[keep], Xte, yte


@pytest.fixture(scope="module")
def fitted(data):
    X, y, _, _ = data
    return fit_riemann(X, y)


def _sklearn_proba(model, X):
    cov, ts, lr = model.sklearn_pipeline
    with torch.no_grad():
        Xf = model.bandpass(torch.from_numpy(X)).numpy()
    return lr.predict_proba(ts.transform(cov.transform(Xf))), lr.classes_


def test_module_gives_the_fitted_pipelines_probabilities(data, fitted):
    X, y, Xte, _ = data
    assert set(np.unique(y)) == {0, 1, 2, 3}
    p = predict_proba(fitted, Xte)
    ref, classes = _sklearn_proba(fitted, Xte)
    assert list(classes) == [0, 1, 2, 3] and p.dtype == np.float32
    np.testing.assert_allclose(p, ref, atol=1e-5)
    assert len(set(p.argmax(1))) > 1  # not one constant answer
    one = predict_proba(fitted, Xte[3])  # one window, as online
    np.testing.assert_allclose(one[0], ref[3], atol=1e-5)


def test_classes_absent_from_training_are_never_decoded(data):
    X, y, Xte, _ = data
    three = y != 2  # no K (like eegmmidb subjects without feet runs)
    m3 = fit_riemann(X[three], y[three])
    p3 = predict_proba(m3, Xte)
    assert p3[:, 2].max() < 1e-30 and 2 not in set(p3.argmax(1))
    ref, classes = _sklearn_proba(m3, Xte)
    np.testing.assert_allclose(p3[:, list(classes)], ref, atol=1e-5)
    two = np.isin(y, [0, 1])  # a two-class fit (scikit-learn's single logistic row)
    m2 = fit_riemann(X[two], y[two])
    p2 = predict_proba(m2, Xte)
    ref2, _ = _sklearn_proba(m2, Xte)
    np.testing.assert_allclose(p2[:, :2], ref2, atol=1e-5)
    assert set(p2.argmax(1)) <= {0, 1}


def test_unfittable_data_is_refused_with_a_reason(data):
    X, y, _, _ = data
    with pytest.raises(ValueError, match="at least two classes"):
        fit_riemann(X[y == 3], y[y == 3])
    with pytest.raises(ValueError, match="shape"):
        fit_riemann(X[0], y[:1])
    bad = X[:20].copy()
    bad[3, 2, 100] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fit_riemann(bad, y[:20])
    with pytest.raises(ValueError, match="shorter than the band-pass filter"):
        fitted_short = RiemannTS()
        fitted_short(torch.zeros(1, 16, 100))


def test_model_file_round_trip_and_checks(tmp_path, data, fitted):
    _, _, Xte, _ = data
    path = tmp_path / "riemann.pt"
    sha = save_model(path, fitted, channel_names=CHANNEL_NAMES, meta={"decoder": "riemann"})
    back, info = load_model(path, expected_sha256=sha, channel_names=CHANNEL_NAMES)
    assert isinstance(back, RiemannTS) and info.arch == "RiemannTS" and info.n_times == 1750
    np.testing.assert_array_equal(predict_proba(back, Xte), predict_proba(fitted, Xte))
    with pytest.raises(ModelFileError, match="another montage"):
        load_model(path, channel_names=list(CHANNEL_NAMES)[::-1])
    # weights of another shape: a file claiming 8 channels with 16-channel buffers
    info_bad = torch.load(path, weights_only=True)
    info_bad["hparams"]["n_chans"] = 8
    torch.save(info_bad, tmp_path / "bad.pt")
    with pytest.raises(ModelFileError, match="do not fit a RiemannTS"):
        load_model(tmp_path / "bad.pt")


def test_ensemble_is_the_mean_probability_and_round_trips(tmp_path, data, fitted):
    _, _, Xte, _ = data
    torch.manual_seed(0)
    net = ATCNet(n_chans=16, n_outputs=4, n_times=1750).eval()
    ens = ProbEnsemble([net, fitted]).eval()
    x = Xte[:6]
    mean = (predict_proba(net, x) + predict_proba(fitted, x)) / 2
    np.testing.assert_allclose(predict_proba(ens, x), mean, atol=1e-5)
    with torch.no_grad():  # the accelerated forward the app runs gives the same
        fast = torch.softmax(forward_module(ens)(torch.from_numpy(x)), 1).numpy()
    np.testing.assert_allclose(fast, mean, atol=1e-5)
    path = tmp_path / "ens.pt"
    sha = save_model(path, ens, channel_names=CHANNEL_NAMES)
    back, info = load_model(path, expected_sha256=sha, channel_names=CHANNEL_NAMES)
    assert info.arch == "ProbEnsemble" and [type(m).__name__ for m in back.members] == ["ATCNet", "RiemannTS"]
    np.testing.assert_allclose(predict_proba(back, x), mean, atol=1e-5)
    with pytest.raises(ValueError, match="different numbers of outputs"):
        ProbEnsemble([net, ATCNet(n_chans=16, n_outputs=3, n_times=1750)])


@pytest.mark.timeout(240)
def test_the_decoder_process_serves_a_riemann_model(tmp_path, data, fitted):
    _, _, Xte, _ = data
    path = tmp_path / "riemann.pt"
    sha = save_model(path, fitted, channel_names=CHANNEL_NAMES)
    backend = InferenceProcess(path, expected_sha256=sha, channel_names=CHANNEL_NAMES, timeout=5.0)
    try:
        backend.wait_ready(120.0)
        ref = predict_proba(fitted, Xte[:5])
        for k in range(5):
            p = backend.probabilities(np.ascontiguousarray(Xte[k].T))  # (samples, channels), as online
            np.testing.assert_allclose(p, ref[k], atol=1e-5)
    finally:
        backend.close()
