"""`mi-teleop export-bids`: the autopilot study as a BIDS-EEG dataset, read back with MNE-BIDS and
compared with the app's own reader and database."""

import argparse
import csv
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import mne
import mne_bids
import numpy as np
import pytest

from app.cli import results_cmds
from app.results import bids_export
from app.storage.db import SCHEMA_VERSION
from drivers.eeg import unicorn
from drivers.eeg.recording import RecordingWriter, file_sha256, read_recording

CHANNELS = list(unicorn.CHANNEL_NAMES)
#: one step of the 24-bit BDF grid: +-750 mV over 2**24 - 1 steps, 0.089 uV
BDF_STEP_UV = 2 * unicorn.INPUT_RANGE_UV / (2**24 - 1)


def _tree_digest(folder: Path) -> dict[str, str]:
    """relative path -> sha256 of every file (and the names of every folder) under ``folder``."""
    out = {}
    for p in sorted(folder.rglob("*")):
        out[str(p.relative_to(folder))] = file_sha256(p) if p.is_file() else "<dir>"
    return out


def _tsv(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f, delimiter="\t"))


def _db_rows(data: Path, sql: str, args=()) -> list[dict]:
    """Rows of the study database, read from a copy (even a read-only connection would leave
    -wal/-shm files in the data folder)."""
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "copy.sqlite"
        shutil.copyfile(data / "mi-teleop.sqlite", copy)
        if (data / "mi-teleop.sqlite-wal").exists():
            shutil.copyfile(data / "mi-teleop.sqlite-wal", Path(tmp) / "copy.sqlite-wal")
        conn = sqlite3.connect(copy)
        conn.row_factory = sqlite3.Row
        rows = [dict(r) for r in conn.execute(sql, list(args))]
        conn.close()
        return rows


def _cli(*argv) -> int:
    parser = argparse.ArgumentParser(prog="mi-teleop")
    results_cmds.add_export_bids_parser(parser.add_subparsers(dest="command"))
    return results_cmds.run_export_bids(parser.parse_args(["export-bids", *argv]))


def _copy_study(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _bids_path(root, r) -> mne_bids.BIDSPath:
    return mne_bids.BIDSPath(
        subject=r.subject, session=r.session, task=r.task, run=f"{r.run:02d}", datatype="eeg", root=root
    )


def _read_bids(bp):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the exported dataset reads back without complaints
        return mne_bids.read_raw_bids(bp, verbose="error")


@pytest.fixture(scope="module")
def exported(autopilot_study, tmp_path_factory):
    data = autopilot_study.data
    before = _tree_digest(data)
    out = tmp_path_factory.mktemp("bids") / "study-bids"
    report = bids_export.export_bids(data, out)
    return data, before, out, report


@pytest.mark.timeout(1500)
def test_export_reads_back_like_the_app(exported):
    data, _before, out, report = exported
    assert report.written and report.ok, report.summary()
    complete = _db_rows(
        data,
        "select r.id, r.session_id, r.phase_kind, r.recording_id, rec.path, rec.sha256, "
        "s.day_index from runs r join recordings rec on rec.id = r.recording_id "
        "join sessions s on s.id = r.session_id where r.status = 'complete' order by r.id",
    )
    assert [r.run_id for r in report.runs] == [r["id"] for r in complete]
    assert report.subjects == ["sub-P01"] and report.sessions == ["sub-P01/ses-day0", "sub-P01/ses-day1"]
    # left out: exactly the attempts the app itself marked incomplete and redid (a loaded machine can
    # lose a headset for a moment), each as a note, never as a problem
    redone = _db_rows(data, "select id from runs where status != 'complete' order by id")
    assert [r.run_id for r in report.left_out] == [r["id"] for r in redone]
    assert all(not r.problem and r.reason.startswith("incomplete attempt") for r in report.left_out)
    by_id = {r.run_id: r for r in report.runs}
    worst = 0.0
    for row in complete:
        r = by_id[row["id"]]
        assert (r.subject, r.session) == ("P01", f"day{row['day_index']}")
        assert r.task == bids_export.TASKS[row["phase_kind"]]
        # the data file is the app's recording, byte for byte
        assert file_sha256(r.bids_file) == row["sha256"]
        raw = _read_bids(_bids_path(out, r))
        rec = read_recording(data / row["path"])
        assert raw.n_times == len(rec.data) == r.n_samples
        assert raw.ch_names == rec.channel_names == CHANNELS
        assert raw.info["sfreq"] == rec.sfreq == 250.0
        assert set(raw.get_channel_types()) == {"eeg"}
        got = raw.get_data().T * 1e6  # V -> uV
        ok = ~np.isnan(rec.data)
        diff = float(np.max(np.abs(got[ok] - rec.data[ok])))
        worst = max(worst, diff)
        # same samples: the two readers differ only by float rounding, far below one BDF step
        assert diff < BDF_STEP_UV * 1e-6, (r.bids_file.name, diff)

        # cue events as the database's marker rows say
        markers = _db_rows(
            data,
            "select sample_index, value from events where recording_id = ? and "
            "kind = 'marker' order by sample_index, id",
            [row["recording_id"]],
        )
        want = [
            (m["sample_index"], m["value"][4:])
            for m in markers
            if m["value"].startswith("cue/") and m["value"] != "cue/end"
        ]
        assert len(want) >= 6
        # each cue lasts until the next marker (cue/end or run/end): its duration as the stored markers say
        ends = [m["sample_index"] for m in markers if m["value"] in ("cue/end", "run/end")]
        want_dur = [(min(e for e in ends if e > s) - s) / 250.0 for s, _ in want]
        names = {v: k for k, v in bids_export.CUE_NAMES.items()}
        got_cues = [
            (int(round(a["onset"] * 250.0)), names[a["description"]], a["duration"])
            for a in raw.annotations
            if a["description"] in names
        ]
        assert [(s, c) for s, c, _ in got_cues] == want
        assert [d for _, _, d in got_cues] == pytest.approx(want_dur, abs=1e-6)
        assert all(d == pytest.approx(7.0, abs=0.1) for d in want_dur)  # a cue is 7 s (its timing: a benchmark's)
        events = _tsv(r.bids_file.with_name(r.bids_file.name.replace("_eeg.bdf", "_events.tsv")))
        cue_rows = [e for e in events if e["trial_type"] in names]
        assert [(int(e["sample"]), names[e["trial_type"]]) for e in cue_rows] == want
        assert all(int(e["value"]) == bids_export.EVENT_ID[e["trial_type"]] for e in cue_rows)
        assert [float(e["duration"]) for e in cue_rows] == pytest.approx(want_dur, abs=1e-3)
        run_rows = [e["trial_type"] for e in events if e["trial_type"] in ("run_start", "run_end")]
        assert run_rows == ["run_start", "run_end"]
    print(f"max |MNE-BIDS read - read_recording| = {worst:.3g} uV (one BDF step = {BDF_STEP_UV:.4f} uV)")


@pytest.mark.timeout(1500)
def test_montage_and_channel_status(exported):
    data, _before, out, report = exported
    template = mne.channels.make_standard_montage(
        "colin27_1020" if "colin27_1020" in mne.channels.get_builtin_montages() else "standard_1020"
    )
    info = mne.create_info(CHANNELS, 250.0, "eeg")
    info.set_montage(template)
    want_pos = {ch["ch_name"]: ch["loc"][:3] for ch in info["chs"]}
    for r in report.runs:
        raw = _read_bids(_bids_path(out, r))
        pos = raw.get_montage().get_positions()
        assert pos["coord_frame"] == "head"
        assert sorted(pos["ch_pos"]) == sorted(CHANNELS)
        for ch in CHANNELS:
            np.testing.assert_allclose(pos["ch_pos"][ch], want_pos[ch], atol=1e-6)
        # channels.tsv: the verdicts of the signal check at the run's start
        checks = _db_rows(
            data,
            "select channel, verdict, checked_at from quality_checks where recording_id = "
            "(select recording_id from runs where id = ?) order by checked_at, id",
            [r.run_id],
        )
        first = [q for q in checks if q["checked_at"] == checks[0]["checked_at"]]
        assert sorted(q["channel"] for q in first) == sorted(CHANNELS)
        verdict = {q["channel"]: q["verdict"] for q in first}
        rows = _tsv(r.bids_file.with_name(r.bids_file.name.replace("_eeg.bdf", "_channels.tsv")))
        assert [c["name"] for c in rows] == CHANNELS
        for c in rows:
            assert c["status"] == ("good" if verdict[c["name"]] == "good" else "bad")
            assert verdict[c["name"]] in c["status_description"]
        assert sorted(raw.info["bads"]) == sorted(ch for ch, v in verdict.items() if v != "good")
        assert r.bad_channels == raw.info["bads"]
    # the autopilot's simulated participant had frontal electrodes out of range in some runs
    assert any(r.bad_channels for r in report.runs)


@pytest.mark.timeout(1500)
def test_dataset_is_valid_bids_and_data_folder_untouched(exported, autopilot_study):
    data, before, out, report = exported
    # nothing in the data folder changed (no file, no -wal/-shm beside the database)
    assert _tree_digest(data) == before
    # every file is found by MNE-BIDS, and conforms to BIDS naming
    on_disk = sorted(p for p in out.rglob("*") if p.is_file() and p.parent != out and p.suffix != ".json")
    matched = mne_bids.BIDSPath(root=out).match(check=True)
    assert sorted(Path(bp.fpath) for bp in matched) == on_disk
    data_files = mne_bids.BIDSPath(root=out, datatype="eeg", suffix="eeg", extension=".bdf").match(check=True)
    assert sorted(Path(bp.fpath) for bp in data_files) == sorted(r.bids_file for r in report.runs)
    assert mne_bids.get_entity_vals(out, "session") == ["day0", "day1"]
    assert sorted(mne_bids.get_entity_vals(out, "task")) == ["calibration", "practice", "robotcontrol", "validation"]
    for r in report.runs:
        assert sorted(bp.suffix for bp in _bids_path(out, r).match()) == ["channels", "eeg", "events"]
        assert sorted(bp.suffix for bp in _bids_path(out, r).match(ignore_json=False)) == [
            "channels",
            "eeg",
            "eeg",
            "events",
            "events",
        ]  # + eeg.json, events.json
    runs_of = {}
    for r in report.runs:
        runs_of.setdefault((r.session, r.task), []).append(r.run)
    assert all(v == list(range(1, len(v) + 1)) for v in runs_of.values())
    assert runs_of[("day0", "calibration")] == [1, 2] and runs_of[("day0", "robotcontrol")] == [1, 2]
    text = " ".join(mne_bids.make_report(out, verbose="error").split())
    assert f"There were {len(report.runs)} scans in total" in text and "2 recording sessions" in text

    desc = json.loads((out / "dataset_description.json").read_text())
    assert desc["DatasetType"] == "raw" and desc["Authors"]
    assert desc["GeneratedBy"][0]["Name"] == "mi-teleop" and desc["GeneratedBy"][0]["Version"]
    assert _tsv(out / "participants.tsv") == [{"participant_id": "sub-P01", "code": "P01"}]
    assert "pseudonymous" in (out / "README").read_text()
    scans = _tsv(out / "sub-P01" / "ses-day0" / "sub-P01_ses-day0_scans.tsv")
    assert [s["acq_time"] for s in scans] == sorted(s["acq_time"] for s in scans)  # study order
    assert {s["phase"] for s in scans} == {"practice", "calibration", "validation", "robot"}
    sessions = _tsv(out / "sub-P01" / "sub-P01_sessions.tsv")
    assert [s["session_id"] for s in sessions] == ["ses-day0", "ses-day1"]
    assert [s["protocol"] for s in sessions] == ["demo", "demo-dayN"]

    # the BIDS validator itself (PyPI bids-validator-deno, a test dependency, installed beside this
    # Python; BIDS_VALIDATOR=/path/to/it names another one)
    beside = Path(sys.executable).parent / "bids-validator-deno"
    validator = (
        os.environ.get("BIDS_VALIDATOR")
        or (str(beside) if beside.exists() else None)
        or shutil.which("bids-validator-deno")
    )
    assert validator, "bids-validator-deno is not installed: pip install -e '.[test]'"
    res = subprocess.run([validator, str(out)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr  # errors fail; warnings (recommended keys) do not


@pytest.mark.timeout(1500)
def test_missing_recording_is_named_and_the_rest_exported(autopilot_study, tmp_path, capsys):
    data = _copy_study(autopilot_study.data, tmp_path / "data")
    rec = _db_rows(
        data,
        "select r.id, rec.path from runs r join recordings rec on rec.id = r.recording_id "
        "where r.phase_kind = 'validation' order by r.id limit 1",
    )[0]
    (data / rec["path"]).unlink()
    db_sha = file_sha256(data / "mi-teleop.sqlite")
    out = tmp_path / "bids"
    assert _cli("--data-dir", str(data), "--out", str(out)) == 1
    text = capsys.readouterr().out
    assert "recording file missing" in text and str(data / rec["path"]) in text
    assert "9 run(s) written" in text
    assert len(list(out.rglob("*_eeg.bdf"))) == 9
    assert file_sha256(data / "mi-teleop.sqlite") == db_sha


@pytest.mark.timeout(1500)
def test_future_schema_is_refused_and_nothing_written(autopilot_study, tmp_path, capsys):
    data = _copy_study(autopilot_study.data, tmp_path / "data")
    conn = sqlite3.connect(data / "mi-teleop.sqlite")
    with conn:
        conn.execute("update meta set value = ? where key = 'schema_version'", [str(SCHEMA_VERSION + 1)])
    conn.close()
    before = _tree_digest(data)
    out = tmp_path / "bids"
    assert _cli("--data-dir", str(data), "--out", str(out)) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "newer mi-teleop" in err and f"schema version {SCHEMA_VERSION + 1}" in err
    assert not out.exists() and not list(tmp_path.glob(".bids.partial-*"))
    assert _tree_digest(data) == before


@pytest.mark.timeout(1500)
def test_running_session_incomplete_runs_and_output_folder(autopilot_study, tmp_path, capsys):
    data = _copy_study(autopilot_study.data, tmp_path / "data")
    conn = sqlite3.connect(data / "mi-teleop.sqlite")
    with conn:
        conn.execute("update sessions set status = 'open', state = 'running' where day_index = 1")
        # day 0's second calibration run becomes an incomplete attempt
        conn.execute(
            "update runs set status = 'incomplete', note = 'stopped by the researcher' where id = "
            "(select id from runs where session_id = 1 and phase_kind = 'calibration' order by id "
            "desc limit 1)"
        )
    conn.close()
    out = tmp_path / "bids"
    assert _cli("--data-dir", str(data), "--out", str(out)) == 1
    text = capsys.readouterr().out
    assert "still running" in text and "incomplete attempt" in text and "stopped by the researcher" in text
    assert "5 run(s) written" in text
    assert sorted(p.name for p in out.rglob("*_eeg.bdf")) == [
        f"sub-P01_ses-day0_task-{t}_eeg.bdf"
        for t in (
            "calibration_run-01",
            "practice_run-01",
            "robotcontrol_run-01",
            "robotcontrol_run-02",
            "validation_run-01",
        )
    ]

    # an existing export is replaced only when asked; an unrelated folder never
    assert _cli("--data-dir", str(data), "--out", str(out)) == 2
    assert "--overwrite" in capsys.readouterr().err
    conn = sqlite3.connect(data / "mi-teleop.sqlite")
    with conn:
        conn.execute("update sessions set status = 'done', state = 'done'")
    conn.close()
    assert _cli("--data-dir", str(data), "--out", str(out), "--overwrite") == 0
    assert len(list(out.rglob("*_eeg.bdf"))) == 9
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    assert _cli("--data-dir", str(data), "--out", str(other), "--overwrite") == 2
    assert (other / "notes.txt").read_text() == "keep"
    assert _cli("--data-dir", str(data), "--out", str(data / "bids")) == 2  # inside the data folder
    assert not (data / "bids").exists()
    assert _cli("--data-dir", str(data), "--out", str(tmp_path / "x"), "--participant", "P99") == 2
    capsys.readouterr()


@pytest.mark.timeout(1500)
def test_dropouts_become_bad_gap_events(autopilot_study, tmp_path):
    """A recording with a dropout of headset 2: BAD_gap_D2 in events.tsv, where read_recording has NaN."""
    data = _copy_study(autopilot_study.data, tmp_path / "data")
    row = _db_rows(
        data,
        "select rec.id, rec.path from runs r join recordings rec on rec.id = r.recording_id "
        "where r.phase_kind = 'calibration' order by r.id limit 1",
    )[0]
    path = data / row["path"]
    rec = read_recording(path)
    x = rec.data.copy()
    x[3000:3100, 8:] = np.nan  # headset 2 (C5..C6) missing for 0.4 s
    path.unlink()
    w = RecordingWriter(
        path,
        rec.channel_names,
        gap_groups={"D1": unicorn.DEVICE_MONTAGE[0], "D2": unicorn.DEVICE_MONTAGE[1]},
        subject_code="P01",
        start_time=rec.start_time,
    )
    for onset, _dur, text in rec.annotations:
        w.annotate(int(round(onset * rec.sfreq)), 0, text)
    w.append(x)
    summary = w.close()
    conn = sqlite3.connect(data / "mi-teleop.sqlite")
    with conn:
        conn.execute("update recordings set sha256 = ? where id = ?", [summary.sha256, row["id"]])
    conn.close()
    report = bids_export.export_bids(data, tmp_path / "bids")
    assert report.ok, report.summary()
    r = next(r for r in report.runs if r.source == path)
    events = _tsv(r.bids_file.with_name(r.bids_file.name.replace("_eeg.bdf", "_events.tsv")))
    gaps = [e for e in events if e["trial_type"].startswith("BAD_gap")]
    assert [(e["trial_type"], int(e["sample"]), float(e["duration"])) for e in gaps] == [("BAD_gap_D2", 3000, 0.4)]
    raw = _read_bids(_bids_path(report.out_dir, r))
    gap = [a for a in raw.annotations if a["description"] == "BAD_gap_D2"]
    assert len(gap) == 1 and round(gap[0]["onset"] * 250) == 3000
    back = read_recording(path)
    ok = ~np.isnan(back.data)
    assert np.isnan(back.data[3000:3100, 8:]).all() and ok[3000:3100, :8].all()
    assert np.max(np.abs(raw.get_data().T[ok] * 1e6 - back.data[ok])) < BDF_STEP_UV * 1e-6
    levels = json.loads(r.bids_file.with_name(r.bids_file.name.replace("_eeg.bdf", "_events.json")).read_text())
    assert "C5" in levels["trial_type"]["Levels"]["BAD_gap_D2"]
