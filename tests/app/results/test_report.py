"""``mi-teleop report``: the paper's tables and figures from the study database (app/results/report/;
the command in app/cli/results_cmds.py).

The numbers are recomputed here independently, with plain numpy on the decision rows read with
sqlite3, never through app.results.report or decoder.live_scores."""

import argparse
import base64
import csv
import hashlib
import html
import json
import re
import shutil
import sqlite3
import struct
from pathlib import Path

import numpy as np
import pytest

from app.cli import results_cmds
from app.paths import DB_NAME
from app.results import report as R
from app.storage.db import Database, DatabaseError, SchemaTooNewError
from tests import REPO

CLASSES = ("R", "L", "K", "N")


# ----------------------------------------------------------------------------- helpers


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def read_matrix(path: Path) -> list[list[int]]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return [[int(x) for x in row[1:]] for row in rows[1:]]


def paper_accuracy(cued, decoded) -> float:
    """Mean per-class recall over the cued classes present; a missing decision is never right."""
    cued = np.asarray(cued, dtype=object)
    decoded = np.asarray(decoded, dtype=object)
    return float(np.mean([np.mean(decoded[cued == c] == c) for c in sorted(set(cued))]))


def ro(db_path: Path) -> sqlite3.Connection:
    conn = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
    conn.row_factory = sqlite3.Row
    return conn


def expected_from_db(db_path: Path):
    """{run_id: (participant, day, accuracy, n_scored, n_correct)} of the complete robot runs, and
    {(participant, day): [accuracies]}."""
    conn = ro(db_path)
    runs = {}
    for r in conn.execute(
        "select runs.id, sessions.participant, sessions.day_index from runs join sessions on "
        "runs.session_id = sessions.id where runs.phase_kind = 'robot' and runs.status = 'complete'"
    ):
        rows = conn.execute(
            "select cued, cls from decisions where run_id = ? and scored = 1 and cued is not null", [r["id"]]
        ).fetchall()
        if not rows:
            continue
        cued = [x["cued"] for x in rows]
        dec = [x["cls"] for x in rows]
        runs[r["id"]] = (
            r["participant"],
            r["day_index"],
            paper_accuracy(cued, dec),
            len(rows),
            int(np.sum(np.asarray(cued, dtype=object) == np.asarray(dec, dtype=object))),
        )
    conn.close()
    days = {}
    for p, d, acc, *_ in runs.values():
        days.setdefault((p, d), []).append(acc)
    return runs, days


def build(data: Path, out: Path, participant=None):
    before = sha256(data / DB_NAME)
    rep = R.build_report(data, out, participant=participant)
    assert sha256(data / DB_NAME) == before, "the report changed the database file"
    return rep


def cli(argv) -> int:
    p = argparse.ArgumentParser()
    results_cmds.add_report_parser(p.add_subparsers(dest="command"))
    return results_cmds.run_report(p.parse_args(["report", *argv]))


# ----------------------------------------------------------------------------- the autopilot study


@pytest.fixture(scope="module")
def built(autopilot_study, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    db = autopilot_study.data / DB_NAME
    before = sha256(db)
    rep = R.build_report(autopilot_study.data, out)
    return rep, out, db, before


@pytest.mark.timeout(1500)
def test_runs_and_days_csv_match_an_independent_recomputation_from_the_decision_rows(built):
    rep, out, db, before = built
    runs, days = expected_from_db(db)
    assert len(runs) == 4 and set(days) == {("P01", 0), ("P01", 1)}  # 2 robot runs a day
    rows = [r for r in read_csv(out / "runs.csv") if r["included"] == "1"]
    assert {int(r["run_id"]) for r in rows} == set(runs)
    for r in rows:
        p, d, acc, n_scored, n_correct = runs[int(r["run_id"])]
        assert (r["participant"], int(r["day_index"])) == (p, d)
        assert float(r["accuracy"]) == pytest.approx(acc, abs=1e-12)
        assert (int(r["n_scored"]), int(r["n_correct"])) == (n_scored, n_correct)
        assert float(r["stored_accuracy"]) == pytest.approx(acc, abs=1e-9)  # what the app stored agrees
    assert sorted(int(r["run_number"]) for r in rows if r["day_index"] == "0") == [1, 2]
    drows = {(r["participant"], int(r["day_index"])): r for r in read_csv(out / "days.csv")}
    assert set(drows) == set(days)
    for key, accs in days.items():
        assert float(drows[key]["robot_mean"]) == pytest.approx(np.mean(accs), abs=1e-12)
        assert float(drows[key]["robot_sd"]) == pytest.approx(np.std(accs), abs=1e-12)  # ddof = 0, as the paper
        assert int(drows[key]["n_robot_runs"]) == len(accs)
        assert drows[key]["in_progress"] == "0"
    # the later days' mean +- sd per participant, and over participants
    summ = {(r["participant"], r["metric"], r["scope"]): r for r in read_csv(out / "summary.csv")}
    later = [np.mean(v) for (p, d), v in days.items() if d >= 1]
    assert float(summ[("P01", "robot", "days>=1")]["mean"]) == pytest.approx(np.mean(later))
    assert float(summ[("P01", "robot", "days>=1")]["sd"]) == pytest.approx(np.std(later))
    assert float(summ[("all", "robot", "day 0")]["mean"]) == pytest.approx(np.mean(days[("P01", 0)]))
    assert sha256(db) == before


@pytest.mark.timeout(1500)
def test_validation_column_is_the_stored_metric_of_the_model_the_robot_runs_used(built):
    rep, out, db, _ = built
    conn = ro(db)
    drows = {int(r["day_index"]): r for r in read_csv(out / "days.csv")}
    for day, r in drows.items():
        (mid,) = {
            x[0]
            for x in conn.execute(
                "select runs.model_id from runs join sessions on runs.session_id = sessions.id where "
                "sessions.day_index = ? and runs.phase_kind = 'robot' and runs.status = 'complete'",
                [day],
            )
        }
        val = json.loads(conn.execute("select metrics from models where id = ?", [mid]).fetchone()[0])["validation"]
        assert int(r["validation_model_id"]) == mid
        assert r["validation_source"] == "robot runs' model"
        assert float(r["validation_accuracy"]) == pytest.approx(val["balanced_accuracy"])
        assert read_matrix(out / f"confusion_validation_P01_day{day}.csv") == val["confusion"]
    # robot-control confusion: scored decisions of the day, cued x decoded (+ none)
    for day in drows:
        rows = conn.execute(
            "select d.cued, d.cls from decisions d join runs on d.run_id = runs.id join sessions s on "
            "runs.session_id = s.id where s.day_index = ? and d.scored = 1 and runs.status = 'complete'",
            [day],
        ).fetchall()
        want = np.zeros((4, 5), int)
        for cued, cls in rows:
            want[CLASSES.index(cued), CLASSES.index(cls) if cls in CLASSES else 4] += 1
        assert read_matrix(out / f"confusion_robot_P01_day{day}.csv") == want.tolist()
    conn.close()


@pytest.mark.timeout(1500)
def test_calibration_minutes_are_the_recordings_sample_counts(built):
    rep, out, db, _ = built
    conn = ro(db)
    want = {}
    for day, kind, n, sf in conn.execute(
        "select s.day_index, runs.phase_kind, rec.n_samples, rec.sfreq from runs join sessions s on "
        "runs.session_id = s.id join recordings rec on runs.recording_id = rec.id where runs.status = 'complete' "
        "and runs.phase_kind in ('calibration', 'validation')"
    ):
        want.setdefault(day, {"calibration": 0.0, "validation": 0.0})[kind] += n / sf / 60
    conn.close()
    rows = {int(r["day_index"]): r for r in read_csv(out / "calibration.csv")}
    assert set(rows) == set(want) == {0, 1}
    for day, w in want.items():
        assert float(rows[day]["calibration_min"]) == pytest.approx(w["calibration"])
        assert float(rows[day]["validation_min"]) == pytest.approx(w["validation"])
        assert float(rows[day]["total_min"]) == pytest.approx(w["calibration"] + w["validation"])
    t0 = want[0]["calibration"] + want[0]["validation"]
    t1 = want[1]["calibration"] + want[1]["validation"]
    assert rows[0]["reduction_vs_day0_pct"] == ""
    assert float(rows[1]["reduction_vs_day0_pct"]) == pytest.approx((1 - t1 / t0) * 100)
    assert float(rows[1]["calibration_reduction_vs_day0_pct"]) == pytest.approx(
        (1 - want[1]["calibration"] / want[0]["calibration"]) * 100
    )


@pytest.mark.timeout(1500)
def test_pngs_are_images_of_the_documented_sizes_and_the_html_embeds_them_with_the_table(built):
    rep, out, db, _ = built
    expected = {
        "accuracy_runs_P01.png": "accuracy",
        "decoded_P01.png": "decoded",
        "confusion_P01_day0.png": "confusion",
        "confusion_P01_day1.png": "confusion",
        "calibration_P01.png": "calibration",
    }
    assert sorted(p.name for p in out.glob("*.png")) == sorted(expected)
    for name, kind in expected.items():
        assert png_size(out / name) == R.PNG_SIZES[kind], name
    page = (out / "report.html").read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>") and "</html>" in page
    embedded = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)" alt="[^"]*" data-file="([^"]+)"', page)
    assert sorted(n for _, n in embedded) == sorted(expected)
    for b64, name in embedded:
        assert base64.b64decode(b64) == (out / name).read_bytes()
    assert not re.search(r'(src|href)="(?!data:)', page), "the page must not need other files"
    # the table: every day's robot-control mean and validation accuracy, as printed percentages
    main = page[page.index('<table class="main"') :]
    main = main[: main.index("</table>")]
    for r in read_csv(out / "days.csv"):
        assert f"{float(r['robot_mean']) * 100:.1f}" in main
        assert f"{float(r['validation_accuracy']) * 100:.1f}" in main
    assert "Robot control" in main and "Validation" in main and "All participants" in main
    assert "<caption>" in main and "model the day&#x27;s robot runs used" in main
    runs, _ = expected_from_db(db)
    for _p, _d, acc, *_ in runs.values():
        assert f"{acc * 100:.1f}" in page


@pytest.mark.timeout(1500)
def test_the_command_prints_where_the_report_is_and_the_table(autopilot_study, tmp_path, capsys):
    db = autopilot_study.data / DB_NAME
    before = sha256(db)
    assert cli(["--data-dir", str(autopilot_study.data), "--participant", "P01", "--out", str(tmp_path / "r")]) == 0
    text = capsys.readouterr().out
    assert str(tmp_path / "r" / "report.html") in text
    assert "Robot control" in text and "Validation" in text and "P01" in text
    _, days = expected_from_db(db)
    for accs in days.values():
        assert f"{np.mean(accs) * 100:.1f}" in text
    assert (tmp_path / "r" / "report.txt").read_text(encoding="utf-8") in text
    assert sha256(db) == before


@pytest.mark.timeout(1500)
def test_a_database_that_no_app_has_open_gets_no_wal_or_shm_files(autopilot_study, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    shutil.copy2(autopilot_study.data / DB_NAME, data / DB_NAME)
    build(data, tmp_path / "out")
    assert sorted(p.name for p in data.iterdir()) == [DB_NAME]


@pytest.mark.timeout(1500)
def test_no_robot_runs_and_unknown_participants_are_said_not_plotted(autopilot_study, tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(autopilot_study.data, data)
    with sqlite3.connect(data / DB_NAME) as conn:
        conn.execute("update runs set status = 'incomplete' where phase_kind = 'robot'")
    conn.close()
    rep = build(data, tmp_path / "out")
    assert "no complete robot runs" in rep.messages["P01"] and "2 incomplete" not in rep.messages["P01"]
    assert "4 incomplete" in rep.messages["P01"]
    page = (tmp_path / "out" / "report.html").read_text(encoding="utf-8")
    assert "no complete robot runs" in page
    assert not (tmp_path / "out" / "accuracy_runs_P01.png").exists()
    assert not (tmp_path / "out" / "decoded_P01.png").exists()
    assert "no complete robot runs" in (tmp_path / "out" / "report.txt").read_text(encoding="utf-8")
    assert all(r["included"] == "0" for r in read_csv(tmp_path / "out" / "runs.csv"))
    # the validation column and the calibration minutes are still there
    assert all(r["validation_accuracy"] for r in read_csv(tmp_path / "out" / "days.csv"))

    assert cli(["--data-dir", str(autopilot_study.data), "--participant", "Q99", "--out", str(tmp_path / "q")]) == 1
    text = capsys.readouterr().out
    assert "no participant 'Q99'" in text and "P01" in text
    assert "no participant &#x27;Q99&#x27;" in (tmp_path / "q" / "report.html").read_text(encoding="utf-8")


@pytest.mark.timeout(1500)
def test_a_window_without_a_decision_counts_wrong_and_a_single_run_is_drawn_alone(autopilot_study, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(autopilot_study.data, data)
    with sqlite3.connect(data / DB_NAME) as conn:
        (keep,) = conn.execute("select max(id) from runs where phase_kind = 'robot'").fetchone()
        conn.execute("update runs set status = 'bad' where phase_kind = 'robot' and id != ?", [keep])
        conn.execute(
            "update decisions set cls = NULL where id in (select id from decisions where run_id = ? and "
            "scored = 1 and cls = cued limit 2)",
            [keep],
        )
    conn.close()
    runs, days = expected_from_db(data / DB_NAME)
    assert list(runs) == [keep]
    rep = build(data, tmp_path / "out")
    (row,) = [r for r in read_csv(tmp_path / "out" / "runs.csv") if r["included"] == "1"]
    assert float(row["accuracy"]) == pytest.approx(runs[keep][2], abs=1e-12)
    assert int(row["n_no_decision"]) == 2
    assert float(row["stored_accuracy"]) > float(row["accuracy"])  # stored before the two were lost
    assert any("differs from the one recomputed" in n for n in rep.notes)
    assert png_size(tmp_path / "out" / "decoded_P01.png") == R.decoded_png_size(1)
    confusion = read_matrix(tmp_path / "out" / f"confusion_robot_P01_day{runs[keep][1]}.csv")
    assert sum(row[4] for row in confusion) == 2  # the "none" column
    # day 0 has no included robot run: its validation comes from the day's own trained model
    d0 = [r for r in read_csv(tmp_path / "out" / "days.csv") if r["day_index"] == "0"][0]
    assert d0["robot_mean"] == "" and d0["validation_source"] == "day's trained model"


@pytest.mark.timeout(1500)
def test_a_study_that_an_app_has_open_is_read_through_its_wal_and_marked_in_progress(autopilot_study, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(autopilot_study.data, data)
    app_db = Database(data / DB_NAME)  # the app, with the day still open and uncheckpointed writes
    try:
        with app_db.db.conn:
            app_db.db.execute("update sessions set status = 'open', ended_at = NULL where day_index = 1")
            app_db.db.execute("update runs set status = 'running' where id = (select max(id) from runs)")
        before = sha256(data / DB_NAME)
        rep = R.build_report(data, tmp_path / "out")
        assert sha256(data / DB_NAME) == before
    finally:
        app_db.close()
    days = {int(r["day_index"]): r for r in read_csv(tmp_path / "out" / "days.csv")}
    assert days[1]["in_progress"] == "1" and days[1]["n_robot_runs"] == "1"
    assert days[0]["in_progress"] == "0" and days[0]["n_robot_runs"] == "2"
    running = [r for r in read_csv(tmp_path / "out" / "runs.csv") if r["status"] == "running"]
    assert len(running) == 1 and running[0]["included"] == "0"
    assert any("in progress" in n for n in rep.notes)
    main = (tmp_path / "out" / "report.html").read_text(encoding="utf-8").split('<table class="main"')[1]
    assert " *</td>" in main.split("</table>")[0]


@pytest.mark.timeout(1500)
def test_a_newer_or_foreign_database_gives_a_clear_message_and_stays_unchanged(autopilot_study, tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(autopilot_study.data, data)
    with sqlite3.connect(data / DB_NAME) as conn:
        conn.execute("update meta set value = '99' where key = 'schema_version'")
    conn.close()
    before = sha256(data / DB_NAME)
    with pytest.raises(SchemaTooNewError, match="schema version 99, written by a newer mi-teleop"):
        R.build_report(data, tmp_path / "out")
    assert cli(["--data-dir", str(data), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "newer mi-teleop" in err and "Update the app" in err
    assert sha256(data / DB_NAME) == before
    assert not (tmp_path / "out").exists()

    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / DB_NAME).write_bytes(b"not a database" * 100)
    with pytest.raises(DatabaseError, match="not a mi-teleop database"):
        R.build_report(tmp_path / "junk", tmp_path / "out2")
    with pytest.raises(DatabaseError, match="no study database"):
        R.build_report(tmp_path / "nowhere", tmp_path / "out3")


# ----------------------------------------------------------------------------- a synthetic paper-sized study


def _cues(rng) -> list[str]:
    seqs = ["R", "L", "K"] * 3
    rng.shuffle(seqs)
    return [c for s in seqs for c in ("N", s)]  # 18 cues of 7 s


def make_paper_study(data: Path, seed: int = 0) -> dict:
    """A study shaped like the paper's (Sec. III): day 0 with 10 calibration datasets, days 1-2 with 3,
    a validation dataset a day, 12 robot runs a day in 2 sessions of 6 (1 decision/s over 18 cues of
    7 s). Participant A: days 0-2, a bad run and an aborted-then-redone run on day 2, a window without
    a decision; B: day 0, and day 1 still in progress after 8 robot runs; C: day 0 without robot runs.
    Recording files are not written (the report must not need them). Returns what went in."""
    from protocols.schema import parse_protocol

    data.mkdir(parents=True, exist_ok=True)
    db = Database(data / DB_NAME)
    rng = np.random.default_rng(seed)
    texts = {
        0: (REPO / "protocols" / "paper-day0.yaml").read_text(),
        1: (REPO / "protocols" / "paper-dayN.yaml").read_text(),
    }
    plan = {"A": {0: 12, 1: 12, 2: 12}, "B": {0: 12, 1: 8}, "C": {0: 0}}
    truth = {"runs": {}, "minutes": {}}
    for code, days in plan.items():
        db.add_participant(code)
        for day, n_robot in days.items():
            text = texts[min(day, 1)]
            proto = parse_protocol(text)
            open_ = code == "B" and day == 1
            sid = (
                db.db["sessions"]
                .insert(
                    {
                        "participant": code,
                        "day_index": day,
                        "date": "2026-01-0%d" % (day + 1),
                        "headsets": "[]",
                        "app_version": "test",
                        "protocol": proto.name,
                        "protocol_text": text,
                        "state": "running" if open_ else "done",
                        "status": "open" if open_ else "done",
                        "started_at": "t",
                        "ended_at": None if open_ else "t",
                    }
                )
                .last_pk
            )
            minutes = 0.0
            for ph in proto.phases:
                if ph.kind not in ("calibration", "validation"):
                    continue
                for b in range(ph.blocks):
                    for k in range(ph.runs_per_block):
                        n = 126 * 250 + int(rng.integers(500, 1500))
                        rid = db.add_recording(f"recordings/{code}/cal-{sid}-{ph.index}-{b}-{k}.bdf", sid, ph.kind)
                        db.update_recording(rid, n_samples=n, status="complete")
                        db.db["runs"].insert(
                            {
                                "session_id": sid,
                                "phase_index": ph.index,
                                "phase_kind": ph.kind,
                                "block": b,
                                "run": k,
                                "attempt": 0,
                                "status": "complete",
                                "recording_id": rid,
                                "seed": 0,
                            }
                        )
                        minutes += n / 250 / 60
            truth["minutes"][(code, day)] = minutes
            model = db.add_model(
                kind="pretrained" if day == 0 else "finetuned",
                path="m.pt",
                sha256="0",
                arch="ATCNet",
                participants=[code],
                days=[day],
                runs=[],
                hyperparameters={},
                channel_names=[],
                n_windows=1,
                session_id=sid,
                metrics={
                    "validation": {
                        "n_windows": 432,
                        "balanced_accuracy": 0.5 + 0.1 * day + 0.01 * len(code),
                        "kappa": 0.3,
                        "confusion": [[60, 20, 18, 10], [10, 70, 18, 10], [5, 5, 90, 8], [20, 20, 20, 48]],
                        "classes": list(CLASSES),
                    }
                },
            )
            robot = next(ph for ph in proto.phases if ph.kind == "robot")
            for i in range(n_robot):
                b, k = divmod(i, robot.runs_per_block)
                attempts = ["complete"]
                if code == "A" and day == 2 and i == 3:
                    attempts = ["incomplete", "complete"]
                if code == "A" and day == 2 and i == 8:
                    attempts = ["bad"]
                for attempt, status in enumerate(attempts):
                    rec = db.add_recording(f"recordings/{code}/robot-{sid}-{i}-{attempt}.bdf", sid, "robot")
                    db.update_recording(rec, n_samples=127 * 250 + 900, status="complete")
                    anchor = 900
                    db.add_events(
                        [
                            {
                                "session_id": sid,
                                "recording_id": rec,
                                "kind": "marker",
                                "value": "cue/N",
                                "sample_index": anchor,
                            }
                        ]
                    )
                    cues = _cues(rng)
                    schedule = [{"index": j, "cls": c, "onset": 7.0 * j, "duration": 7.0} for j, c in enumerate(cues)]
                    run_id = (
                        db.db["runs"]
                        .insert(
                            {
                                "session_id": sid,
                                "phase_index": robot.index,
                                "phase_kind": "robot",
                                "block": b,
                                "run": k,
                                "attempt": attempt,
                                "status": status,
                                "recording_id": rec,
                                "seed": 0,
                                "schedule": json.dumps(schedule),
                                "model_id": model,
                            }
                        )
                        .last_pk
                    )
                    p_hit = 0.85 - 0.05 * (k % 6) if code == "A" else 0.45  # fatigue within a session
                    rows, cued_s, dec_s = [], [], []
                    for kk in range(126):
                        cue = cues[((kk + 1) * 250 - 1) // (7 * 250)]
                        scored = ((kk + 1) * 250 - 1) // (7 * 250) == (kk * 250 - 1) // (7 * 250) and kk > 0
                        cls = cue if rng.random() < p_hit else str(rng.choice([c for c in CLASSES if c != cue]))
                        if code == "A" and day == 1 and i == 0 and kk == 20:
                            cls = None  # no decision possible (a gap): counts as wrong
                        rows.append(
                            {
                                "session_id": sid,
                                "run_id": run_id,
                                "recording_id": rec,
                                "model_id": model,
                                "k": kk,
                                "end_sample": 0,
                                "rec_end_sample": anchor + 250 * (kk + 1),
                                "cued": cue,
                                "scored": int(scored),
                                "cls": cls,
                                "probs": None,
                                "command": "stand",
                                "source": "decoder",
                            }
                        )
                        if scored:
                            cued_s.append(cue)
                            dec_s.append(cls)
                    db.add_decisions(rows)
                    if status == "complete":
                        acc = paper_accuracy(cued_s, dec_s)
                        db.db["runs"].update(run_id, {"robot_accuracy": acc})
                        truth["runs"][run_id] = (code, day, i + 1, acc)
    db.close()
    return truth


@pytest.fixture(scope="module")
def paper_study(tmp_path_factory):
    data = tmp_path_factory.mktemp("paper") / "data"
    truth = make_paper_study(data)
    out = data.parent / "report"
    rep = build(data, out)
    return data, out, rep, truth


def test_paper_sized_study_numbers_runs_1_to_12_with_the_rest_after_run_6(paper_study):
    data, out, rep, truth = paper_study
    rows = read_csv(out / "runs.csv")
    inc = {int(r["run_id"]): r for r in rows if r["included"] == "1"}
    assert set(inc) == set(truth["runs"])
    for run_id, (code, day, number, acc) in truth["runs"].items():
        r = inc[run_id]
        assert (r["participant"], int(r["day_index"]), int(r["run_number"])) == (code, day, number)
        assert float(r["accuracy"]) == pytest.approx(acc, abs=1e-12)
    excluded = sorted((r["status"], r["run_number"]) for r in rows if r["included"] == "0")
    assert excluded == [("bad", "9"), ("incomplete", "4")]
    days = {(r["participant"], int(r["day_index"])): r for r in read_csv(out / "days.csv")}
    assert days[("A", 0)]["rests_after_runs"] == "6" and days[("A", 0)]["n_planned_runs"] == "12"
    assert days[("A", 2)]["n_robot_runs"] == "11"
    for key in [("A", 0), ("A", 1), ("A", 2), ("B", 0), ("B", 1)]:
        accs = [acc for code, day, _n, acc in truth["runs"].values() if (code, day) == key]
        assert float(days[key]["robot_mean"]) == pytest.approx(np.mean(accs))
        assert float(days[key]["robot_sd"]) == pytest.approx(np.std(accs))
    assert days[("B", 1)]["in_progress"] == "1" and days[("B", 1)]["n_robot_runs"] == "8"
    assert days[("C", 0)]["robot_mean"] == "" and days[("C", 0)]["validation_source"] == "day's trained model"
    assert "C" in rep.messages and "no complete robot runs" in rep.messages["C"]
    assert not (out / "accuracy_runs_C.png").exists() and (out / "confusion_C_day0.png").exists()
    assert any("in progress" in n for n in rep.notes)
    assert any("recording files are missing" in n and "unaffected" in n for n in rep.notes)  # never written
    from app.paths import stored_path

    assert stored_path(data, "recordings/A/x.bdf") == data / "recordings" / "A" / "x.bdf"
    assert stored_path(data, str(data.parent / "y.bdf")) == data.parent / "y.bdf"  # absolute paths stay
    for name, kind in (
        ("accuracy_runs_A.png", "accuracy"),
        ("decoded_A.png", "decoded"),
        ("confusion_A_day2.png", "confusion"),
    ):
        assert png_size(out / name) == R.PNG_SIZES[kind]


def test_paper_sized_study_summaries_and_calibration_reduction(paper_study):
    data, out, rep, truth = paper_study
    days = {(r["participant"], int(r["day_index"])): r for r in read_csv(out / "days.csv")}
    summ = {(r["participant"], r["metric"], r["scope"]): r for r in read_csv(out / "summary.csv")}
    a_later = [float(days[("A", d)]["robot_mean"]) for d in (1, 2)]
    assert float(summ[("A", "robot", "days>=1")]["mean"]) == pytest.approx(np.mean(a_later))
    assert float(summ[("A", "robot", "days>=1")]["sd"]) == pytest.approx(np.std(a_later))
    per_p = [np.mean(a_later), float(days[("B", 1)]["robot_mean"])]
    assert float(summ[("all", "robot", "days>=1")]["mean"]) == pytest.approx(np.mean(per_p))
    assert float(summ[("all", "robot", "days>=1")]["sd"]) == pytest.approx(np.std(per_p))
    assert summ[("all", "robot", "day 0")]["n"] == "2"  # C has no robot runs
    assert summ[("all", "validation", "day 0")]["n"] == "3"
    cal = {(r["participant"], int(r["day_index"])): r for r in read_csv(out / "calibration.csv")}
    for key, minutes in truth["minutes"].items():
        assert float(cal[key]["total_min"]) == pytest.approx(minutes)
    assert cal[("A", 0)]["n_calibration_datasets"] == "10" and cal[("A", 1)]["n_calibration_datasets"] == "3"
    # the paper's "70 % less" is 3 calibration datasets instead of 10 (cues are the same length)
    assert float(cal[("A", 1)]["calibration_reduction_vs_day0_pct"]) == pytest.approx(70, abs=1.5)
    assert float(cal[("A", 1)]["reduction_vs_day0_pct"]) == pytest.approx(
        (1 - truth["minutes"][("A", 1)] / truth["minutes"][("A", 0)]) * 100
    )
    page = (out / "report.html").read_text(encoding="utf-8")
    assert page.count("data:image/png;base64,") == len(list(out.glob("*.png")))
    assert "no complete robot runs" in page and " *" in page  # C said so; B day 1 marked in progress


def test_the_calibration_figure_puts_each_days_accuracy_against_its_calibration_minutes(paper_study):
    data, out, rep, truth = paper_study
    cal = {(r["participant"], int(r["day_index"])): r for r in read_csv(out / "calibration.csv")}
    days = {(r["participant"], int(r["day_index"])): r for r in read_csv(out / "days.csv")}
    page = (out / "report.html").read_text(encoding="utf-8")
    shown = 0
    for code in sorted({p for p, _ in cal}):
        alt = re.search(rf'alt="([^"]*)" data-file="calibration_{code}.png"', page)
        assert alt, f"the report shows no calibration figure for {code}"
        assert png_size(out / f"calibration_{code}.png") == R.PNG_SIZES["calibration"]
        caption = html.unescape(alt.group(1))
        for (p, day), c in sorted(cal.items()):
            if p != code or float(c["calibration_min"]) <= 0:
                continue
            part = caption.split(f"day {day}: ", 1)[1].split(";")[0]
            assert part.startswith(f"{float(c['calibration_min']):.2f} min of calibration"), part
            d = days[(p, day)]
            if d["validation_accuracy"]:
                assert f"validation {float(d['validation_accuracy']) * 100:.1f} %" in part, part
            if d["robot_mean"]:
                assert f"robot control {float(d['robot_mean']) * 100:.1f} %" in part, part
            else:
                assert "robot control" not in part, part
            if day == 0:
                assert "less than day 0" not in part, part
            else:
                assert f"({float(c['calibration_reduction_vs_day0_pct']):.0f} % less than day 0)" in part, part
            shown += 1
    assert shown >= 5  # A days 0-2, B days 0-1, C day 0
