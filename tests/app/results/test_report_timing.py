"""The report's stimulus-timing table: per run the cue onset errors the study app stored with the
run's row (``runs.cue_onset_errors_ms``), in report.html, report.txt and stimulus_timing.csv. The
figures are recomputed here with numpy from the rows read with sqlite3."""

from __future__ import annotations

import csv
import json
import sqlite3
from pathlib import Path

import numpy as np

from app.paths import DB_NAME
from app.results import report as R
from app.storage.db import MIGRATIONS, Database

FRAME_MS = 1000.0 / 60.0


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def make_study(data: Path, migrations=None) -> None:
    """P01 day 0 and P02 day 1: a practice and a validation run complete, a calibration run aborted
    after 2 cues, and a robot run without stored timing (an imported run: NULL)."""
    data.mkdir(parents=True)
    db = Database(data / DB_NAME, migrations=migrations)
    timing = "cue_onset_errors_ms" in db.db["runs"].columns_dict
    errors = {
        ("P01", "practice"): [0.21, 0.3, 25.5, 0.18, 0.25, 0.4],
        ("P01", "calibration"): [1.5, 0.7],
        ("P02", "validation"): [0.1, 0.12, 0.11, 17.0, 16.5, 0.13],
    }
    for code, day in (("P01", 0), ("P02", 1)):
        sid = db.start_session(code, day, [], protocol="demo")
        db.end_session(sid, "done")
        for i, (kind, status) in enumerate(
            (("practice", "complete"), ("calibration", "incomplete"), ("validation", "complete"), ("robot", "complete"))
        ):
            e = errors.get((code, kind))
            row = dict(session_id=sid, phase_index=i + 1, phase_kind=kind, block=0, run=0, attempt=0, status=status)
            if timing and e is not None:
                row["cue_onset_errors_ms"] = json.dumps(e)
            db.add_run(**row)
    db.close()


def test_the_timing_table_per_run_matches_the_stored_onset_errors(tmp_path):
    data = tmp_path / "data"
    make_study(data)
    rep = R.build_report(data, tmp_path / "out")
    conn = sqlite3.connect(data / DB_NAME)
    stored = conn.execute(
        "select sessions.participant, sessions.day_index, runs.phase_kind, runs.status, runs.cue_onset_errors_ms "
        "from runs join sessions on runs.session_id = sessions.id where runs.cue_onset_errors_ms is not null "
        "order by sessions.participant, runs.phase_index"
    ).fetchall()
    conn.close()
    assert len(stored) == 3  # the robot runs have none: no row for them
    rows = read_csv(tmp_path / "out" / "stimulus_timing.csv")
    assert [(r["participant"], int(r["day_index"]), r["phase_kind"], r["status"]) for r in rows] == [
        s[:4] for s in stored
    ]
    for r, s in zip(rows, stored):
        e = np.array(json.loads(s[4]))
        assert int(r["n_cues"]) == e.size
        assert float(r["median_ms"]) == np.median(e)
        assert float(r["p95_ms"]) == np.percentile(e, 95)
        assert float(r["max_ms"]) == e.max()
        assert int(r["n_later_than_frame"]) == int((e > FRAME_MS).sum())
    assert [int(r["n_later_than_frame"]) for r in rows] == [1, 0, 1]  # 16.5 ms is within the frame, 17.0 is not
    page = (tmp_path / "out" / "report.html").read_text(encoding="utf-8")
    assert "<h2 id='timing'>Stimulus timing</h2>" in page
    # the practice run of P01: 6 cues, median 0.28, max 25.50, 1 late
    assert "<td>P01</td><td>0</td><td>practice</td><td>1.1</td><td>0</td><td>complete</td><td>6</td>" in page
    assert "<td>0.28</td>" in page and "<td>25.50</td><td>1</td></tr>" in page
    assert "stimulus_timing.csv" in page
    text = (tmp_path / "out" / "report.txt").read_text(encoding="utf-8")
    assert "Stimulus timing: 14 cues in 3 runs, worst onset error 25.50 ms, 2 later than 16.7 ms" in text
    assert len(rep.timing) == 3


def test_a_schema_5_database_is_still_reported_and_says_it_has_no_timing(tmp_path):
    data = tmp_path / "data"
    make_study(data, migrations=MIGRATIONS[:5])
    before = (data / DB_NAME).read_bytes()
    R.build_report(data, tmp_path / "out")
    assert (data / DB_NAME).read_bytes() == before  # read as it is, never migrated
    assert read_csv(tmp_path / "out" / "stimulus_timing.csv") == []
    text = (tmp_path / "out" / "report.txt").read_text(encoding="utf-8")
    assert "stimulus timing: not recorded in this database (schema 5" in text
    assert "id='timing'" not in (tmp_path / "out" / "report.html").read_text(encoding="utf-8")


def test_every_run_of_the_autopilot_study_has_its_timing_row(autopilot_study, tmp_path):
    R.build_report(autopilot_study.data, tmp_path / "out")
    rows = {int(r["run_id"]): r for r in read_csv(tmp_path / "out" / "stimulus_timing.csv")}
    conn = sqlite3.connect(f"file:{autopilot_study.data / DB_NAME}?mode=ro", uri=True)
    runs = conn.execute("select id, schedule from runs where status = 'complete'").fetchall()
    conn.close()
    assert runs and {rid for rid, _ in runs} <= set(rows)
    for rid, schedule in runs:
        assert int(rows[rid]["n_cues"]) == len(json.loads(schedule))
