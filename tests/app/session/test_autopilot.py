"""A whole demo day through the real application, offscreen: `mi-teleop study --sim --autopilot`
on demo.yaml, then the database rows, the LSL markers and the recordings checked together."""

import json
import sqlite3

import mne
import numpy as np
import pytest

from drivers.eeg import unicorn
from drivers.eeg.recording import read_recording
from protocols.schedule import build_day, run_seed
from protocols.schema import load_named


@pytest.mark.timeout(1500)  # two demo days: about 5 + 4 minutes of cues and rests (the fixture)
def test_autopilot_runs_the_demo_days_and_everything_it_stored_agrees(autopilot_study):
    data = autopilot_study.data
    res, res1 = autopilot_study.day0, autopilot_study.day1

    protocol = load_named("demo")
    plan = build_day(protocol, 42)
    con = sqlite3.connect(data / "mi-teleop.sqlite")
    con.row_factory = sqlite3.Row
    (session,) = con.execute("select * from sessions where day_index = 0").fetchall()
    assert (session["participant"], session["day_index"], session["seed"], session["state"]) == ("P01", 0, 42, "done")
    assert session["protocol_sha256"] == protocol.sha256
    runs = final_runs(con, session["id"])
    assert [(r["phase_index"], r["block"], r["run"]) for r in runs] == [
        (p.phase_index, p.block, p.run) for p in plan.runs
    ]
    assert all(r["status"] == "complete" for r in runs)
    phases = {
        r["kind"]: (r["status"], r["reason"])
        for r in con.execute("select * from phases where session_id = ?", [session["id"]])
    }
    assert phases["signal_check"] == ("done", "") and phases["calibration"] == ("done", "")
    assert phases["training"][0] == "done"
    # the training phase fine-tuned the shipped demo group model on the day's calibration runs and
    # validated it (the paper's day-N flow from a group model)
    (model,) = con.execute("select * from models where session_id = ?", [session["id"]]).fetchall()
    assert (model["kind"], model["session_id"], json.loads(model["participants"])) == (
        "finetuned",
        session["id"],
        ["P01"],
    )
    shipped = con.execute("select * from models where id = ?", [model["parent_id"]]).fetchone()
    assert json.loads(shipped["metrics"])["group"]["shipped"] and shipped["session_id"] is None
    val = json.loads(model["metrics"])["validation"]
    # demo runs hold 1 cue of each of R, L, K (6 windows after the first): at most 4 x 6 balanced
    # windows per run, fewer when a simulated dropout falls into one
    assert val["n_windows"] % 4 == 0 and 16 <= val["n_windows"] <= 24
    assert model["n_windows"] % 4 == 0 and 32 <= model["n_windows"] <= 48
    assert json.loads(model["hyperparameters"])["epochs"] == 15
    assert f"validation accuracy {val['balanced_accuracy']:.1%}" in res.stdout
    quality = con.execute("select count(*) from quality_checks").fetchone()[0]
    assert quality >= 16 * (len(plan.runs) + 1)  # the signal check and every run's start

    for r, planned in zip(runs, plan.runs):
        schedule = json.loads(r["schedule"])
        if r["attempt"] == 0:
            assert [c["cls"] for c in schedule] == [c.cls for c in planned.schedule.cues]  # the stored seed's order
        else:  # a redone run draws its cues from its attempt's own seed
            assert r["seed"] == run_seed(42, r["phase_index"], r["block"], r["run"], r["attempt"])
        rec_row = con.execute("select * from recordings where id = ?", [r["recording_id"]]).fetchone()
        assert rec_row["status"] == "complete" and rec_row["kind"] == planned.phase_kind
        path = data / rec_row["path"]
        markers = con.execute(
            "select value, sample_index, lsl_time from events where recording_id = ? and "
            "kind = 'marker' order by sample_index, id",
            [rec_row["id"]],
        ).fetchall()
        cues = [m for m in markers if m["value"].startswith("cue/") and m["value"] != "cue/end"]
        assert [m["value"][4:] for m in cues] == [c["cls"] for c in schedule]
        onsets = np.array([m["sample_index"] for m in cues])
        lsl = np.array([m["lsl_time"] for m in cues])
        start = [m for m in markers if m["value"] == "run/start"]
        ends = [m["sample_index"] for m in markers if m["value"] == "run/end"]
        assert len(start) == 1 and ends
        # run/start carries the scheduled start t0; each cue marker the moment it was drawn. Every
        # marker sits on the sample of its own LSL time (within one sample): the recording says when
        # each cue really appeared, however late a loaded machine drew it
        t0, s0 = start[0]["lsl_time"], start[0]["sample_index"]
        assert np.abs(onsets - s0 - (lsl - t0) * unicorn.SFREQ).max() <= 1
        # drawn on time: the scheduled onset, never early, and late by less than a loaded CI machine
        # can be (0.3 ms p99 on a quiet machine: benchmarks/cue_timing.py)
        late = lsl - (t0 + np.array([c["onset"] for c in schedule]))
        assert late.min() > -0.001 and late.max() < 0.1, late
        assert abs(ends[0] - s0 - round(planned.schedule.duration * 250)) <= 0.1 * 250
        starts = [s0]
        # the get-ready screen is in the recording before the first cue
        assert starts[0] >= (protocol.get_ready_seconds - 0.5) * unicorn.SFREQ
        # the file says the same as the database, and MNE reads it
        rec = read_recording(path)
        assert len(rec.data) == rec_row["n_samples"] >= ends[0]
        file_cues = [(round(o * 250), t) for o, d, t in rec.annotations if t.startswith("cue/") and t != "cue/end"]
        assert file_cues == [(m["sample_index"], m["value"]) for m in cues]
        raw = mne.io.read_raw(path, verbose="error")
        assert raw.ch_names == list(unicorn.CHANNEL_NAMES) and raw.n_times == rec_row["n_samples"]
        assert not np.isnan(rec.data[starts[0] : ends[0]]).any()  # no gaps inside the run
        if planned.phase_kind == "robot":
            check_robot_run(con, r, cues, model["id"], res.stdout, data)

    # day 1: the group model the day-0 model started from, fine-tuned on the day's calibration run
    con = sqlite3.connect(data / "mi-teleop.sqlite")
    con.row_factory = sqlite3.Row
    day1 = con.execute("select * from sessions where day_index = 1").fetchone()
    tuned = con.execute("select * from models where session_id = ?", [day1["id"]]).fetchone()
    assert tuned["kind"] == "finetuned" and tuned["parent_id"] == model["parent_id"] == shipped["id"]
    assert json.loads(tuned["hyperparameters"])["epochs"] == 15  # the paper's fine-tuning
    val1 = json.loads(tuned["metrics"])["validation"]
    assert f"validation accuracy {val1['balanced_accuracy']:.1%}" in res1.stdout
    robot1 = [r for r in final_runs(con, day1["id"]) if r["phase_kind"] == "robot"]
    assert len(robot1) == 2 and all(r["status"] == "complete" for r in robot1)
    for r in robot1:
        rec_row = con.execute("select * from recordings where id = ?", [r["recording_id"]]).fetchone()
        markers = con.execute(
            "select value, sample_index from events where recording_id = ? and kind = 'marker' "
            "order by sample_index, id",
            [rec_row["id"]],
        ).fetchall()
        cues = [m for m in markers if m["value"].startswith("cue/") and m["value"] != "cue/end"]
        check_robot_run(con, r, cues, tuned["id"], res1.stdout, data)


def final_runs(con, session_id: int) -> list:
    """The session's runs, the latest attempt of each, in plan order. An earlier attempt may only be
    a run the app stopped because the simulated headsets went silent (a starved simulator on a
    loaded 2-core machine): kept, marked incomplete with the reason, and redone, never overwritten."""
    rows = con.execute("select * from runs where session_id = ? order by id", [session_id]).fetchall()
    latest = {}
    for r in rows:
        key = (r["phase_index"], r["block"], r["run"])
        if key in latest:
            old = latest[key]
            assert old["status"] == "incomplete" and old["note"].startswith("EEG stream lost"), dict(old)
            assert r["attempt"] == old["attempt"] + 1
        latest[key] = r
    return list(latest.values())


def check_robot_run(con, run, cues, model_id, stdout, data_dir):
    """A robot run's decisions: one a second from the session's model, labelled with the cue the
    recording's own markers show at the window's end, and the run's accuracy recomputed from them."""
    rows = con.execute("select * from decisions where run_id = ? order by k", [run["id"]]).fetchall()
    n_cues = len(cues)
    assert [d["k"] for d in rows] == list(range(7 * n_cues))  # 7 windows per 7 s cue
    assert {d["model_id"] for d in rows} == {model_id} == {run["model_id"]}
    onsets = [m["sample_index"] for m in cues]
    for d in rows:
        last = d["rec_end_sample"] - 1
        i = int(np.searchsorted(onsets, last - 10, side="right")) - 1  # 10 samples inside, never at a border
        assert d["cued"] == cues[i]["value"][4:]
        assert bool(d["scored"]) == (last - onsets[i] >= 250)  # the cue's first window is not scored
        if d["cls"] is not None:
            assert d["command"] in ("stand", "forward", "yaw_left", "yaw_right") and len(json.loads(d["probs"])) == 4
        assert d["latency_ms"] < 1000
    # replayed offline from the recording through the same model, the decisions are the ones made live
    from app.results.replay_decisions import replay_run
    from app.storage.db import Database

    db = Database(data_dir / "mi-teleop.sqlite")
    replay = replay_run(db, data_dir, run["id"], model_id)["rows"]
    db.close()
    assert [r["cls"] for r in replay] == [d["cls"] for d in rows]
    assert max(np.abs(np.subtract(r["probs"], json.loads(d["probs"]))).max() for r, d in zip(replay, rows)) < 5e-3
    # the paper's accuracy, recomputed here: mean per-class recall over the scored decisions
    scored = [d for d in rows if d["scored"]]
    assert len(scored) == 6 * n_cues
    recall = [np.mean([d["cls"] == c for d in scored if d["cued"] == c]) for c in sorted({d["cued"] for d in scored})]
    assert run["robot_accuracy"] == pytest.approx(np.mean(recall))
    assert f"robot run {run['block'] + 1}.{run['run'] + 1}: robot-control accuracy {np.mean(recall):.1%}" in stdout
