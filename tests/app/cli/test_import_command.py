"""`mi-teleop import`: public labelled EEG filed as calibration runs that training can use."""

import pytest

from app.cli import main
from app.storage.db import Database
from app.training.job import load_windows, select_runs
from drivers.eeg.recording import read_recording
from drivers.eeg.unicorn import CHANNEL_NAMES
from tests import SHARED_DATA

EEGMMIDB = SHARED_DATA / "eegmmidb"


def test_eegmmidb_subject_becomes_six_calibration_runs_with_the_four_classes(tmp_path, capsys):
    assert (
        main(
            [
                "import",
                "--data-dir",
                str(tmp_path),
                "--participant",
                "S001",
                "--eegmmidb",
                str(EEGMMIDB),
                "--subject",
                "S001",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert out.count("resampled 160 -> 250 Hz") == 6 and "T1 of run 6" in out  # both fists: not a class here
    db = Database(tmp_path / "mi-teleop.sqlite")
    runs = select_runs(db, "S001", day_index=0)
    assert len(runs) == 6
    rec = read_recording(tmp_path / runs[0]["path"])
    assert rec.channel_names == list(CHANNEL_NAMES) and rec.sfreq == 250
    assert abs(len(rec.data) / 250 - 125.0) < 1.0  # the 2-minute run
    ws, rep = load_windows(db, tmp_path, runs)
    counts = ws.counts()
    assert min(counts.values()) > 30 and len(set(counts.values())) == 1  # all four classes, balanced
    assert db.session(runs[0]["session_id"])["protocol"] == "import"


def test_files_need_an_event_mapping_and_bad_mappings_are_named(tmp_path, capsys):
    f = str(EEGMMIDB / "S001" / "S001R04.edf")
    assert main(["import", "--data-dir", str(tmp_path), "--participant", "X01", f]) == 2
    assert "--events" in capsys.readouterr().err
    assert main(["import", "--data-dir", str(tmp_path), "--participant", "X01", f, "--events", "T1=Q"]) == 2
    assert "'T1=Q' is not ANNOTATION=CLASS" in capsys.readouterr().err
    assert main(["import", "--data-dir", str(tmp_path), "--participant", "X01", f, "--events", "T0=N,T1=L,T2=R"]) == 0
    assert main(["import", "--data-dir", str(tmp_path), "--participant", "Jane Smith", f, "--events", "T0=N"]) == 2
    assert "code" in capsys.readouterr().err.lower()


@pytest.mark.parametrize("name", ["missing.edf"])
def test_a_missing_file_is_named(tmp_path, capsys, name):
    assert (
        main(["import", "--data-dir", str(tmp_path), "--participant", "X02", str(tmp_path / name), "--events", "T0=N"])
        == 2
    )
    assert name in capsys.readouterr().err
