import sqlite3

import pytest

from app.storage.db import MIGRATIONS, SCHEMA_VERSION, Database, DatabaseError, SchemaTooNewError, validate_code
from drivers.eeg.quality import assess


def test_a_new_database_has_the_current_schema_and_keeps_rows_across_reopen(tmp_path):
    p = tmp_path / "s.sqlite"
    db = Database(p)
    sid = db.start_session("P07", 0, ["UN-1", "UN-2"], protocol="paper-day0.yaml")
    rid = db.add_recording("recordings/P07/x.bdf", sid, channel_names=["C3", "Cz"])
    db.update_recording(rid, status="complete", n_samples=250, gaps=[{"device": 1, "start": 3, "length": 2}])
    db.close()
    db = Database(p)
    assert db.schema_version() == SCHEMA_VERSION
    assert db.session(sid)["participant"] == "P07"
    r = db.recording(rid)
    assert r["status"] == "complete" and r["n_samples"] == 250 and r["n_channels"] == 2
    assert '"length": 2' in r["gaps"]


def test_an_old_database_migrates_forward_without_losing_rows(tmp_path):
    p = tmp_path / "old.sqlite"
    old = Database(p, migrations=MIGRATIONS[:1])  # as written by the first release
    sid = old.start_session("A", 0, ["UN-1", "UN-2"])
    old.db["recordings"].insert({"session_id": sid, "path": "r.bdf", "status": "complete"})
    old.close()
    cols_before = {row[1] for row in sqlite3.connect(p).execute("pragma table_info(recordings)")}
    assert "n_clipped" not in cols_before
    db = Database(p)
    assert db.schema_version() == SCHEMA_VERSION
    r = db.recordings()[0]
    assert r["path"] == "r.bdf" and r["n_clipped"] == 0
    assert db.session(sid)["participant"] == "A"


def test_a_database_from_a_newer_app_is_refused_unchanged(tmp_path):
    p = tmp_path / "new.sqlite"
    Database(p).db["meta"].upsert({"key": "schema_version", "value": "99"}, pk="key")
    before = p.read_bytes()
    with pytest.raises(SchemaTooNewError, match="newer mi-teleop"):
        Database(p)
    assert p.read_bytes() == before


def test_a_file_that_is_not_a_database_gets_a_clear_error(tmp_path):
    p = tmp_path / "junk.sqlite"
    p.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(DatabaseError, match="not a mi-teleop database"):
        Database(p)


@pytest.mark.parametrize("code", ["A", "D", "P07", "SUB-012", "X1"])
def test_pseudonymous_codes_are_accepted(code):
    assert validate_code(code) == code


@pytest.mark.parametrize("code", ["Alice", "JOHN", "john smith", "", "p07", "A" * 20, "Smith-1970-01-01 "])
def test_names_and_odd_codes_are_refused(tmp_path, code):
    with pytest.raises(ValueError, match="pseudonymous"):
        Database(tmp_path / "x.sqlite").add_participant(code)


def test_quality_verdicts_are_stored_per_electrode(tmp_path):
    import numpy as np

    db = Database(tmp_path / "q.sqlite")
    x = np.random.default_rng(0).normal(0, 5, (500, 2))
    x[:, 1] *= 40
    db.add_quality_check(assess(x, ["C3", "Cz"]), accepted=True)
    rows = list(db.db["quality_checks"].rows)
    assert [(r["channel"], r["verdict"], r["accepted"]) for r in rows] == [("C3", "good", 1), ("Cz", "out_of_range", 1)]
