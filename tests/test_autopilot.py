"""A whole demo day through the real application, offscreen: `mi-teleop study --sim --autopilot`
on demo.yaml, then the database rows, the LSL markers and the recordings checked together."""
import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import mne
import numpy as np
import pytest

from drivers.eeg import unicorn
from drivers.eeg.recording import read_recording
from protocols.schedule import build_day
from protocols.schema import load_named

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(900)  # a whole demo day: about 5 minutes of cues and rests
def test_autopilot_runs_the_demo_day_and_everything_it_stored_agrees(tmp_path, serials):
    data = tmp_path / "data"
    res = subprocess.run(
        [sys.executable, "-m", "app.cli", "study", "--protocol", "demo", "--participant", "P01", "--day", "0",
         "--sim", "--autopilot", "--seed", "42", "--data-dir", str(data), "--headsets", ",".join(serials)],
        cwd=REPO, env=dict(os.environ, QT_QPA_PLATFORM="offscreen"), capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "study: done" in res.stdout

    protocol = load_named("demo")
    plan = build_day(protocol, 42)
    con = sqlite3.connect(data / "mi-teleop.sqlite")
    con.row_factory = sqlite3.Row
    (session,) = con.execute("select * from sessions").fetchall()
    assert (session["participant"], session["day_index"], session["seed"], session["state"]) == ("P01", 0, 42, "done")
    assert session["protocol_sha256"] == protocol.sha256
    runs = con.execute("select * from runs order by id").fetchall()
    assert [(r["phase_index"], r["block"], r["run"]) for r in runs] == [
        (p.phase_index, p.block, p.run) for p in plan.runs]
    assert all(r["status"] == "complete" and r["attempt"] == 0 for r in runs)
    phases = {r["kind"]: (r["status"], r["reason"]) for r in con.execute("select * from phases")}
    assert phases["signal_check"] == ("done", "") and phases["calibration"] == ("done", "")
    assert phases["training"][0] == "done"
    # the training phase pre-trained a model on the day's calibration runs and validated it
    (model,) = con.execute("select * from models").fetchall()
    assert (model["kind"], model["session_id"], json.loads(model["participants"])) == ("pretrained", session["id"], ["P01"])
    val = json.loads(model["metrics"])["validation"]
    # demo runs hold 1 cue of each of R, L, K (6 windows after the first): at most 4 x 6 balanced
    # windows per run, fewer when a simulated dropout falls into one
    assert val["n_windows"] % 4 == 0 and 16 <= val["n_windows"] <= 24
    assert model["n_windows"] % 4 == 0 and 32 <= model["n_windows"] <= 48
    assert json.loads(model["hyperparameters"])["epochs"] == 30
    assert f"validation accuracy {val['balanced_accuracy']:.1%}" in res.stdout
    quality = con.execute("select count(*) from quality_checks").fetchone()[0]
    assert quality >= 16 * (len(plan.runs) + 1)  # the signal check and every run's start

    for r, planned in zip(runs, plan.runs):
        schedule = json.loads(r["schedule"])
        assert [c["cls"] for c in schedule] == [c.cls for c in planned.schedule.cues]  # the stored seed's order
        rec_row = con.execute("select * from recordings where id = ?", [r["recording_id"]]).fetchone()
        assert rec_row["status"] == "complete" and rec_row["kind"] == planned.phase_kind
        path = data / rec_row["path"]
        markers = con.execute("select value, sample_index, lsl_time from events where recording_id = ? and "
                              "kind = 'marker' order by sample_index, id", [rec_row["id"]]).fetchall()
        cues = [m for m in markers if m["value"].startswith("cue/") and m["value"] != "cue/end"]
        assert [m["value"][4:] for m in cues] == [c["cls"] for c in schedule]
        onsets = np.array([m["sample_index"] for m in cues])
        expected = onsets[0] + np.array([c["onset"] for c in schedule]) * unicorn.SFREQ
        assert np.abs(onsets - expected).max() <= 1  # every cue on its 7 s grid, within one sample
        lsl = np.array([m["lsl_time"] for m in cues])
        # cue marker jitter: 0.3 ms p99 on a quiet machine (benchmarks/cue_timing.py); 5 ms, under a
        # third of a 60 Hz frame, leaves room for a CI machine busy with other jobs
        assert np.abs(np.diff(lsl) - protocol.cue_seconds).max() < 0.005
        starts = [m["sample_index"] for m in markers if m["value"] == "run/start"]
        ends = [m["sample_index"] for m in markers if m["value"] == "run/end"]
        assert starts == [onsets[0]] and ends
        assert abs(ends[0] - starts[0] - round(planned.schedule.duration * 250)) <= 1  # within one sample
        # the get-ready screen is in the recording before the first cue
        assert starts[0] >= (protocol.get_ready_seconds - 0.5) * unicorn.SFREQ
        # the file says the same as the database, and MNE reads it
        rec = read_recording(path)
        assert len(rec.data) == rec_row["n_samples"] >= ends[0]
        file_cues = [(round(o * 250), t) for o, d, t in rec.annotations if t.startswith("cue/") and t != "cue/end"]
        assert file_cues == [(m["sample_index"], m["value"]) for m in cues]
        raw = mne.io.read_raw(path, verbose="error")
        assert raw.ch_names == list(unicorn.CHANNEL_NAMES) and raw.n_times == rec_row["n_samples"]
        assert not np.isnan(rec.data[starts[0]:ends[0]]).any()  # no gaps inside the run
