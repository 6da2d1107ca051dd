"""Euclidean alignment in the app: ``mi-teleop pretrain-group --align`` pre-trains on each pool
participant's windows aligned with their own calibration reference and registers the bare network
with ``alignment: euclidean``; a day that fine-tunes it aligns its windows with ``A`` from that
day's calibration windows only, saves ``Aligned(net, A)`` and every later use of the model file
(validation, ``evaluate``) applies the same ``A``. Simulated participants, real SQLite, real files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.results.report.collect import decoder_label
from app.storage.db import Database
from app.training.group import align_per_participant
from app.training.job import TrainingJob, TrainRequest, evaluate_model, load_registered, load_windows, select_runs
from app.training.offline_runs import simulate_day
from decoder import training as T
from decoder.alignment import align, reference_matrix
from decoder.metrics import evaluate
from decoder.models.aligned import Aligned
from decoder.models.atcnet import ATCNet
from decoder.training import predict_proba

pytestmark = pytest.mark.timeout(240)


def _db(d: Path) -> Database:
    (d / "recordings").mkdir(parents=True, exist_ok=True)
    return Database(d / "mi-teleop.sqlite")


def _config(row) -> T.TrainConfig:
    """The training config a registry row records (on the CPU, one thread)."""
    names = set(T.TrainConfig.__dataclass_fields__)
    hp = {k: v for k, v in row["hyperparameters"].items() if k in names}
    return T.TrainConfig(**{**hp, "device": "cpu", "num_threads": 1})


def _same_weights(a, b) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        np.testing.assert_allclose(sa[k].cpu().double().numpy(), sb[k].cpu().double().numpy(), atol=1e-5, err_msg=k)


@pytest.fixture(scope="module")
def aligned_pool(tmp_path_factory):
    """Two simulated pool participants and a new one (N01, day 0), and a group model pre-trained
    with --align for 1 epoch (model 1)."""
    d = tmp_path_factory.mktemp("aligned")
    db = _db(d)
    for i, code in enumerate(("G01", "G02", "N01")):
        simulate_day(db, d, code, 0, datasets=1, runs_per_dataset=1, validation_runs=1, seed=200 + i)
    db.close()
    cmd = ["pretrain-group", "--data-dir", str(d), "--participants", "G01", "G02", "--epochs", "1"]
    assert main([*cmd, "--threads", "1", "--name", "al", "--align"]) == 0
    return d


def test_pretrain_group_align_trains_on_each_participants_aligned_windows(aligned_pool, capsys):
    d = aligned_pool
    db = _db(d)
    try:
        (row,) = db.models()
        assert row["metrics"]["alignment"] == "euclidean" and row["hyperparameters"]["alignment"] == "euclidean"
        net = load_registered(db, d, row)
        assert type(net) is ATCNet  # the bare network: the matrix is per participant
        # its validation figure is the network on the pool's validation windows, each participant's
        # aligned with the matrix of their own calibration windows
        train, _ = load_windows(db, d, select_runs(db, "G01") + select_runs(db, "G02"), balance_seed=0)
        val_runs = select_runs(db, "G01", phase_kind="validation") + select_runs(db, "G02", phase_kind="validation")
        val, _ = load_windows(db, d, val_runs, balance_seed=0)
        _, aval = align_per_participant(train, val)
        for code in ("G01", "G02"):
            rows = val.groups["participant"] == code
            A = reference_matrix(train.X[train.groups["participant"] == code])
            np.testing.assert_allclose(aval.X[rows], align(val.X[rows], A), rtol=1e-5, atol=1e-5)
        ev = evaluate(aval.y, predict_proba(net, aval.X).argmax(1))
        assert row["metrics"]["validation"]["confusion"] == ev.to_dict()["confusion"]
        # and it was trained on the aligned windows: the same training on them gives its weights
        atrain, _ = align_per_participant(train, None)
        again = T.pretrain(atrain.X, atrain.y, config=_config(row)).model
        _same_weights(again, net)
    finally:
        db.close()


def test_finetuning_an_aligned_group_model_saves_the_days_alignment_with_the_model(aligned_pool):
    d = aligned_pool
    db = _db(d)
    try:
        msgs = []
        req = TrainRequest("finetune", "N01", 0, base_model_id=1, epochs=1, num_threads=1)
        res = TrainingJob(db, d, req, status=msgs.append).run()
        assert res.model_id is not None, res.message
        assert any("Euclidean alignment" in m for m in msgs), msgs
        row = db.model(res.model_id)
        assert row["arch"] == "Aligned" and row["parent_id"] == 1
        assert decoder_label(row) == "ATCNet (Euclidean-aligned)"  # what the report calls it
        assert row["metrics"]["alignment"] == "euclidean" and row["hyperparameters"]["alignment"] == "euclidean"
        model = load_registered(db, d, row)
        assert isinstance(model, Aligned) and type(model.inner) is ATCNet
        # A comes from the day's calibration windows, not from the validation dataset
        cal, _ = load_windows(db, d, select_runs(db, "N01", day_index=0), balance_seed=0)
        val, _ = load_windows(db, d, select_runs(db, "N01", day_index=0, phase_kind="validation"), balance_seed=0)
        np.testing.assert_allclose(model.A.numpy(), reference_matrix(cal.X), rtol=1e-5, atol=1e-6)
        assert np.abs(model.A.numpy() - reference_matrix(val.X)).max() > 1e-4
        # raw windows in, the fine-tuned network on the aligned windows out
        want = predict_proba(model.inner, align(val.X, reference_matrix(cal.X)))
        np.testing.assert_allclose(predict_proba(model, val.X), want, atol=1e-5)
        ev = evaluate(val.y, want.argmax(1))
        assert row["metrics"]["validation"]["confusion"] == ev.to_dict()["confusion"]
        # the network was fine-tuned on the aligned calibration windows: the same fine-tuning gives its weights
        base = load_registered(db, d, db.model(1))
        tuned = T.finetune(base, align(cal.X, reference_matrix(cal.X)), cal.y, config=_config(row), min_per_class=1)
        _same_weights(tuned.model, model.inner)
        again, _ = evaluate_model(db, d, res.model_id, "N01", 0)  # mi-teleop evaluate: the same figure
        assert again.confusion == ev.confusion
    finally:
        db.close()


def test_a_group_model_without_alignment_is_fine_tuned_without_it(aligned_pool):
    d = aligned_pool
    assert (
        main(["pretrain-group", "--data-dir", str(d), "--participants", "G01", "--epochs", "1", "--threads", "1"]) == 0
    )
    db = _db(d)
    try:
        plain = db.models()[-1]
        assert plain["metrics"]["alignment"] is None
        res = TrainingJob(db, d, TrainRequest("finetune", "N01", 0, base_model_id=plain["id"], epochs=1)).run()
        row = db.model(res.model_id)
        assert row["arch"] == "ATCNet" and row["metrics"]["alignment"] is None
        assert type(load_registered(db, d, row)) is ATCNet
    finally:
        db.close()


def test_an_ensemble_fine_tuned_from_an_aligned_group_model_is_aligned_as_a_whole(aligned_pool):
    d = aligned_pool
    db = _db(d)
    try:
        req = TrainRequest("finetune", "N01", 0, base_model_id=1, epochs=1, num_threads=1, decoder="ensemble")
        res = TrainingJob(db, d, req).run()
        row = db.model(res.model_id)
        model = load_registered(db, d, row)
        assert isinstance(model, Aligned) and type(model.inner).__name__ == "ProbEnsemble"
        assert [type(m).__name__ for m in model.inner.members] == ["ATCNet", "RiemannTS"]
        assert decoder_label(row) == "ensemble (Euclidean-aligned)"
        cal, _ = load_windows(db, d, select_runs(db, "N01", day_index=0), balance_seed=0)
        val, _ = load_windows(db, d, select_runs(db, "N01", day_index=0, phase_kind="validation"), balance_seed=0)
        want = predict_proba(model.inner, align(val.X, reference_matrix(cal.X)))
        np.testing.assert_allclose(predict_proba(model, val.X), want, atol=1e-5)
    finally:
        db.close()
