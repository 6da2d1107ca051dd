"""Training from a study database: the commands, the study's background training, no label leaks."""

import json
import time
from types import SimpleNamespace

import pytest

from app.cli import main
from app.storage.db import Database
from app.training.job import TrainingJob, TrainingJobError, TrainRequest
from app.training.offline_runs import simulate_day


def _db(tmp_path):
    (tmp_path / "recordings").mkdir(exist_ok=True)
    return Database(tmp_path / "mi-teleop.sqlite")


@pytest.mark.timeout(900)
@pytest.mark.parametrize("skill", [0.0, 1.0], ids=["zero-skill", "skilled"])
def test_zero_skill_participant_validates_at_chance_and_a_skilled_one_does_not(tmp_path, skill):
    """If labels leaked into the windows (or validation shared EEG with training), a
    participant whose EEG carries no class information would score above chance. (Two cases, so
    that two test workers share the training.)"""
    db = _db(tmp_path)
    simulate_day(db, tmp_path, "SIM1", 0, skill=skill, datasets=2, runs_per_dataset=3, validation_runs=6, seed=7)
    res = TrainingJob(db, tmp_path, TrainRequest("pretrain", "SIM1", 0, epochs=30, seed=0)).run().evaluation
    db.close()
    assert res.n_windows == 432  # the 6 validation runs, balanced: 4 classes x 18 cues x 6 windows
    if skill == 0.0:
        assert abs(res.balanced_accuracy - 0.25) < 0.07, res.summary()
    else:  # the same pipeline does learn when the EEG carries the classes (432 windows, 30 epochs)
        assert res.balanced_accuracy > 0.33, res.summary()


def test_commands_simulate_train_finetune_evaluate_and_list(tmp_path, capsys):
    dd = ["--data-dir", str(tmp_path)]
    assert (
        main(
            [
                "simulate",
                *dd,
                "--participant",
                "P01",
                "--day",
                "0",
                "--datasets",
                "1",
                "--runs-per-dataset",
                "2",
                "--validation-runs",
                "1",
                "--skill",
                "0.8",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "simulate",
                *dd,
                "--participant",
                "P02",
                "--day",
                "0",
                "--datasets",
                "1",
                "--runs-per-dataset",
                "1",
                "--validation-runs",
                "0",
                "--seed",
                "1",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["train", *dd, "--participant", "P01", "--partner", "P02", "--epochs", "2"]) == 0
    out = capsys.readouterr().out
    assert "216 windows (R 54, L 54, K 54, N 54) from 3 runs" in out  # both participants' runs
    assert "validation accuracy" in out and "cued \\ decoded" in out

    assert (
        main(
            [
                "simulate",
                *dd,
                "--participant",
                "P01",
                "--day",
                "1",
                "--datasets",
                "1",
                "--runs-per-dataset",
                "1",
                "--validation-runs",
                "1",
                "--seed",
                "2",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["finetune", *dd, "--participant", "P01", "--day", "1", "--epochs", "2"]) == 0
    assert "model 2 (finetuned, 72 windows" in capsys.readouterr().out

    assert main(["models", *dd, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["kind"], r["parent_id"], r["participants"]) for r in rows] == [
        ("pretrained", None, ["P01", "P02"]),
        ("finetuned", 1, ["P01"]),
    ]
    assert rows[1]["hyperparameters"]["epochs"] == 2 and rows[1]["hyperparameters"]["lr"] == 1e-3
    assert rows[1]["metrics"]["validation"]["n_windows"] == 72 and len(rows[1]["sha256"]) == 64

    assert main(["evaluate", *dd, "--model", "2", "--participant", "P01", "--day", "1", "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["balanced_accuracy"] == rows[1]["metrics"]["validation"]["balanced_accuracy"]

    # a model file changed after registration is refused, not used
    path = tmp_path / rows[1]["path"]
    path.write_bytes(path.read_bytes()[:-10] + b"0123456789")
    assert main(["evaluate", *dd, "--model", "2", "--participant", "P01", "--day", "1"]) == 2
    assert "changed or is corrupted" in capsys.readouterr().err


def test_finetune_without_a_pretrained_model_and_training_without_data_say_why(tmp_path):
    db = _db(tmp_path)
    with pytest.raises(TrainingJobError, match="no pre-trained model that includes Q01"):
        TrainingJob(db, tmp_path, TrainRequest("finetune", "Q01", 1)).run()
    with pytest.raises(TrainingJobError, match="Q01 has no complete calibration runs on day 0"):
        TrainingJob(db, tmp_path, TrainRequest("pretrain", "Q01", 0)).run()
    simulate_day(db, tmp_path, "Q01", 0, datasets=1, runs_per_dataset=1, validation_runs=0)
    with pytest.raises(TrainingJobError, match="partner Q02 has no complete day-0"):
        TrainingJob(db, tmp_path, TrainRequest("pretrain", "Q01", 0, partners=["Q02"])).run()


def test_recording_without_markers_is_named(tmp_path):
    import numpy as np

    from app.training.offline_runs import write_run

    db = _db(tmp_path)
    sid = db.start_session("Q03", 0, headsets=["x"])
    eeg = np.random.default_rng(0).normal(0, 10, (5000, 16))
    write_run(db, tmp_path, sid, "Q03", eeg, [], phase_kind="calibration", block=0, run=0)
    with pytest.raises(TrainingJobError, match="run 1 of dataset 1 .*no cue markers"):
        TrainingJob(db, tmp_path, TrainRequest("pretrain", "Q03", 0)).run()


def test_background_training_keeps_the_gui_responsive_and_shows_the_result(qtbot, tmp_path):
    from PySide6 import QtCore

    from app.session.trainer import BackgroundTrainer
    from protocols.schema import load_named
    from widgets.training_view import TrainingView

    db = _db(tmp_path)
    sid = simulate_day(db, tmp_path, "G01", 0, datasets=1, runs_per_dataset=2, validation_runs=1)
    protocol = load_named("demo")
    training_phase = next(p.index for p in protocol.phases if p.kind == "training")
    controller = SimpleNamespace(
        protocol=protocol,
        code="G01",
        day_index=0,
        study=SimpleNamespace(
            plan=SimpleNamespace(seed=0), progress=lambda: SimpleNamespace(phase_index=training_phase)
        ),
        live=SimpleNamespace(db=db, data_dir=tmp_path, session_id=sid),
    )
    trainer = BackgroundTrainer()
    view = TrainingView()
    qtbot.addWidget(view)
    view.follow(trainer)

    ticks = []
    timer = QtCore.QTimer()
    timer.timeout.connect(lambda: ticks.append(time.monotonic()))
    timer.start(20)
    done = []
    trainer.start(controller, lambda ok, msg: done.append((ok, msg)))
    qtbot.waitUntil(lambda: bool(done), timeout=240_000)
    timer.stop()
    assert done[0][0], done[0][1]
    assert view.isVisible() and not view.cancel_button.isEnabled()
    # demo.yaml fine-tunes the shipped demo group model for the paper's 15 epochs
    assert protocol.phases[training_phase].base_model == "demo" and protocol.phases[training_phase].epochs == 0
    assert view.bar.value() == view.bar.maximum() == 15
    assert view.accuracy.text().startswith("validation accuracy") and view.matrix.isVisible()
    total = sum(int(view.matrix.item(i, j).text()) for i in range(4) for j in range(4))
    assert total == 72  # one validation run: 4 classes x 3 cues x 6 windows
    gaps = [b - a for a, b in zip(ticks, ticks[1:])]
    # the 20 ms timer goes on ticking: training never holds the GUI thread nor its GIL (in a thread,
    # with both cores busy, it froze the GUI for 2.7 s); a loaded 2-core machine may still delay a
    # tick by a few 100 ms
    assert max(gaps) < 1.5, f"the GUI froze for {max(gaps):.2f} s during training"
    assert sorted(gaps)[len(gaps) // 2] < 0.1
    assert db.models("G01")[0]["session_id"] == sid


def test_interrupted_pretraining_resumes_and_a_stale_checkpoint_is_set_aside(tmp_path):
    import threading

    db = _db(tmp_path)
    simulate_day(db, tmp_path, "R01", 0, datasets=1, runs_per_dataset=1, validation_runs=0)
    cancel = threading.Event()
    req = TrainRequest("pretrain", "R01", 0, epochs=3)
    first = TrainingJob(
        db, tmp_path, req, cancel=cancel, progress=lambda p: cancel.set() if p.epoch == 1 else None
    ).run()
    assert first.cancelled and "resumes from its checkpoint" in first.message
    assert list((tmp_path / "models" / "R01").glob("*.ckpt"))
    epochs_seen = []
    second = TrainingJob(db, tmp_path, req, progress=lambda p: epochs_seen.append(p.epoch)).run()
    assert not second.cancelled and epochs_seen == [2, 3]  # epoch 1 was not trained again
    assert not list((tmp_path / "models" / "R01").glob("*.ckpt"))  # done: the checkpoint is removed

    cancel.clear()
    TrainingJob(db, tmp_path, req, cancel=cancel, progress=lambda p: cancel.set()).run()
    simulate_day(db, tmp_path, "R01", 0, datasets=1, runs_per_dataset=1, validation_runs=0, seed=5)
    status = []
    third = TrainingJob(db, tmp_path, req, status=status.append).run()  # more data now: not resumable
    assert not third.cancelled
    assert any("other training data" in s and "set aside" in s for s in status), status


def test_a_dead_electrode_in_the_training_data_is_named_and_nothing_is_trained(tmp_path):

    from app.training.offline_runs import write_run
    from drivers.eeg.recording import read_recording

    db = _db(tmp_path)
    simulate_day(db, tmp_path, "E01", 0, datasets=1, runs_per_dataset=1, validation_runs=0)
    (row,) = db.recordings()
    rec = read_recording(tmp_path / row["path"])
    data = rec.data.copy()
    data[:, 4] = 0.0  # AF4 dead (flat) in a second run of the same day
    sid = db.start_session("E01", 0, headsets=["x"])
    write_run(db, tmp_path, sid, "E01", data, rec.annotations, phase_kind="calibration", block=0, run=0)
    with pytest.raises(TrainingJobError, match=r"run 1 of dataset 1 .*electrode AF4 is flat .*mark the run bad"):
        TrainingJob(db, tmp_path, TrainRequest("pretrain", "E01", 0, epochs=1)).run()
    assert db.models() == []
