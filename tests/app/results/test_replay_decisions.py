"""`mi-teleop replay-decisions`: a stored robot run through a registered model, offline."""

import shutil
import sqlite3

import pytest

from app.cli import main
from app.results.replay_decisions import ReplayError, replay_run
from app.storage.db import Database


@pytest.mark.timeout(1500)
def test_replay_through_the_live_model_gives_the_live_accuracy_and_another_model_its_own(
    autopilot_study, tmp_path, capsys
):
    data = tmp_path / "data"
    shutil.copytree(autopilot_study.data, data)
    con = sqlite3.connect(data / "mi-teleop.sqlite")
    runs = con.execute(
        "select id, model_id, robot_accuracy from runs where phase_kind = 'robot' and status = 'complete' order by id"
    ).fetchall()
    models = [r[0] for r in con.execute("select id from models order by id")]
    con.close()
    run_id, live_model, live_acc = runs[-1]
    assert main(["replay-decisions", "--data-dir", str(data), "--run", str(run_id), "--model", str(live_model)]) == 0
    out = capsys.readouterr().out
    assert f"run {run_id}: model {live_model} robot-control accuracy {live_acc:.1%}" in out
    assert f"live with model {live_model}: {live_acc:.1%}" in out
    other = next(m for m in models if m != live_model)
    db = Database(data / "mi-teleop.sqlite")
    res = replay_run(db, data, run_id, other)
    assert len(res["rows"]) == len(db.decisions(run_id=run_id)) and {r["model_id"] for r in res["rows"]} == {other}
    with pytest.raises(ReplayError, match="not a robot run"):
        calib = db.db.execute("select id from runs where phase_kind = 'calibration' limit 1").fetchone()[0]
        replay_run(db, data, calib, other)
    db.close()
