"""Bad input to any `mi-teleop` command: exit 2, a message naming the value, no traceback, and
nothing filed (no database rows, no recording files, no data folder when there was none)."""

from __future__ import annotations

import argparse
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.cli import main
from app.cli.study_cmd import check_robot_and_camera, parse_robot_address
from app.paths import DB_NAME
from drivers.robot.base import RobotLimits
from tests import REPO, SHARED_DATA

R04 = SHARED_DATA / "eegmmidb" / "S001" / "S001R04.edf"
TABLES = ("sessions", "runs", "recordings", "phases")


def run_cli(argv, capsys):
    """main(argv) in this process: (exit status, stdout, stderr); argparse's exit counts."""
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:
        rc = e.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def filed(data_dir: Path) -> dict:
    """What is in a data folder: the row counts and the recording files (None: no database)."""
    db = data_dir / DB_NAME
    rows = None
    if db.exists():
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        try:
            rows = {t: con.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in TABLES}
        finally:
            con.close()
    files = (
        sorted(
            str(p.relative_to(data_dir))
            for p in data_dir.rglob("*")
            if p.is_file() and p.suffix.lower() in (".bdf", ".edf", ".csv")
        )
        if data_dir.exists()
        else []
    )
    return {"rows": rows, "files": files}


def refused(argv, capsys, *words):
    rc, out, err = run_cli(argv, capsys)
    assert rc == 2, (argv, rc, out, err)
    assert "Traceback" not in err and "Traceback" not in out
    for w in words:
        assert w in err, (argv, err)
    return err


@pytest.fixture(scope="module")
def populated(tmp_path_factory):
    """A data folder with one simulated session (one calibration run) of P01 on day 0."""
    data = tmp_path_factory.mktemp("populated")
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "simulate",
            "--data-dir",
            str(data),
            "--participant",
            "P01",
            "--datasets",
            "1",
            "--runs-per-dataset",
            "1",
            "--validation-runs",
            "0",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    before = filed(data)
    assert before["rows"]["sessions"] == 1 and before["rows"]["runs"] == 1 and len(before["files"]) == 1
    return data, before


# ---- record ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "option,value,words",
    [
        ("--seconds", "0", ["argument --seconds", "> 0", "'0'"]),
        ("--seconds", "-1", ["argument --seconds", "'-1'"]),
        ("--seconds", "nan", ["argument --seconds: must be a finite number > 0", "not 'nan'"]),
        ("--seconds", "inf", ["argument --seconds", "'inf'"]),
        ("--seconds", "1e9", ["argument --seconds", "<= 86400", "'1e9'"]),
        ("--seconds", "0.001", ["--seconds 0.001 is shorter than one sample"]),
        ("--day", "-1", ["argument --day", "from 0 to", "'-1'"]),
        ("--connect-timeout", "nan", ["argument --connect-timeout", "'nan'"]),
        ("--connect-timeout", "0", ["argument --connect-timeout", "'0'"]),
    ],
)
def test_record_refuses_bad_numbers_before_it_creates_anything(tmp_path, capsys, option, value, words):
    options = {"--seconds": "1", "--day": "0", "--connect-timeout": "1", option: value}
    argv = [
        "record",
        "--headsets",
        "UN-A,UN-B",
        "--data-dir",
        tmp_path / "d",
        *[x for kv in options.items() for x in kv],
    ]
    refused(argv, capsys, *words)
    assert not (tmp_path / "d").exists()  # no database, no recordings folder, no file


def test_record_refuses_an_out_folder_inside_a_file(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    for out in (tmp_path / "afile", tmp_path / "afile" / "sub"):
        refused(
            ["record", "--seconds", "1", "--headsets", "UN-A,UN-B", "--out", out, "--data-dir", tmp_path / "d"],
            capsys,
            f"{tmp_path / 'afile'} is a file, not a folder",
        )
    assert not (tmp_path / "d").exists()


# ---- simulate, import, train ----------------------------------------------------------------
@pytest.mark.parametrize(
    "extra,words",
    [
        (["--day", "-4"], ["argument --day", "'-4'"]),
        (["--skill", "nan"], ["argument --skill", "'nan'"]),
        (["--skill", "1.5"], ["argument --skill", "<= 1", "'1.5'"]),
        (["--datasets", "0"], ["argument --datasets", "from 1 to 50", "'0'"]),
        (["--datasets", "1000000"], ["argument --datasets", "'1000000'"]),
        (["--runs-per-dataset", "-6"], ["argument --runs-per-dataset", "'-6'"]),
        (["--seed", "-1"], ["argument --seed", "'-1'"]),
    ],
)
def test_simulate_refuses_bad_numbers_and_files_nothing(populated, capsys, extra, words):
    data, before = populated
    refused(["simulate", "--data-dir", data, "--participant", "P01", *extra], capsys, *words)
    assert filed(data) == before


def test_simulate_day_minus_4_in_a_fresh_process_has_no_traceback(tmp_path):
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "simulate",
            "--data-dir",
            str(tmp_path / "d"),
            "--participant",
            "P01",
            "--day",
            "-4",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "argument --day: must be an integer from 0 to 10000, not '-4'" in res.stderr
    assert not (tmp_path / "d").exists()


def test_import_refuses_a_mapping_that_gives_no_cue_and_files_nothing(populated, capsys):
    data, before = populated
    err = refused(
        ["import", "--data-dir", data, "--participant", "X01", R04, "--events", "T9=N"],
        capsys,
        "S001R04.edf",
        "the event mapping T9=N gives no cue",
        "'T0' (15x)",
        "'T1' (8x)",
        "'T2' (7x)",
    )
    assert filed(data) == before  # no session, no run, no copied recording
    # with one file that maps and one that does not, neither is filed
    refused(
        [
            "import",
            "--data-dir",
            data,
            "--participant",
            "X01",
            R04,
            "--eegmmidb",
            SHARED_DATA / "eegmmidb",
            "--subject",
            "S001",
            "--events",
            "T7=L",
        ],
        capsys,
        "T7=L gives no cue",
    )
    assert filed(data) == before
    assert "Traceback" not in err


def test_import_refuses_a_negative_day(populated, capsys):
    data, before = populated
    refused(
        ["import", "--data-dir", data, "--participant", "X01", R04, "--events", "T0=N", "--day", "-1"],
        capsys,
        "argument --day",
        "'-1'",
    )
    assert filed(data) == before


def test_import_of_a_wrong_mapping_in_a_fresh_process(tmp_path):
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "import",
            "--data-dir",
            str(tmp_path / "d"),
            "--participant",
            "X01",
            str(R04),
            "--events",
            "T9=N",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 2 and "Traceback" not in res.stderr and "T9=N" in res.stderr
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    "argv,words",
    [
        (["train", "--participant", "P01", "--epochs", "-1"], ["argument --epochs", "from 0 to 10000", "'-1'"]),
        (["train", "--participant", "P01", "--epochs", "1e3"], ["argument --epochs", "'1e3'"]),
        (["finetune", "--participant", "P01", "--day", "-2"], ["argument --day", "'-2'"]),
        (
            ["finetune", "--participant", "P01", "--day", "1", "--epochs", "99999999"],
            ["argument --epochs", "'99999999'"],
        ),
        (["train", "--participant", "P01", "--device", "gpu"], ["--device 'gpu' is not a torch device"]),
        (["train", "--participant", "Jane Doe"], ["'Jane Doe'"]),
        (["evaluate", "--model", "0", "--participant", "P01", "--day", "0"], ["argument --model", "'0'"]),
        (["evaluate", "--model", "1", "--participant", "Jane Doe", "--day", "0"], ["'Jane Doe'", "pseudonymous"]),
        (["replay-decisions", "--run", "-1", "--model", "1"], ["argument --run", "'-1'"]),
    ],
)
def test_decoder_commands_refuse_bad_values(populated, capsys, argv, words):
    data, before = populated
    refused([*argv, "--data-dir", data], capsys, *words)
    assert filed(data) == before


# ---- study and demo: nothing opened, no session row -----------------------------------------
STUDY = ["study", "--protocol", "demo", "--participant", "P01", "--robot", "sim"]


@pytest.mark.parametrize(
    "extra,words",
    [
        (["--forward-speed", "0.8"], ["argument --forward-speed", "<= 0.5", "hard limit", "'0.8'"]),
        (["--forward-speed", "nan"], ["argument --forward-speed", "'nan'"]),
        (["--forward-speed", "-0.1"], ["argument --forward-speed", "'-0.1'"]),
        (["--yaw-rate", "1.5"], ["argument --yaw-rate", "<= 1", "hard limit", "'1.5'"]),
        (["--yaw-rate", "inf"], ["argument --yaw-rate", "'inf'"]),
        (
            ["--robot-address", "192.168.123.161:99999"],
            ["argument --robot-address", "'192.168.123.161:99999'", "port must be an integer from 1 to 65535"],
        ),
        (["--robot-address", "192.168.123.161:"], ["argument --robot-address", "port"]),
        (["--robot-address", "bad host:8082"], ["argument --robot-address", "'bad host'"]),
        (["--robot-address", "0.0.0.0:8082"], ["argument --robot-address", "not a robot's address"]),
        (["--skill", "2"], ["argument --skill", "'2'"]),
        (["--seed", "-5"], ["argument --seed", "'-5'"]),
        (["--day", "-1"], ["argument --day", "'-1'"]),
        (["--camera", "go1:0"], ["--camera 'go1:0'", "1 to 65535"]),
        (["--camera", "nothing-like-a-camera"], ["--camera 'nothing-like-a-camera'"]),
        (["--camera", "missing/stream.sdp"], ["missing/stream.sdp", "does not exist"]),
        (["--partner", "Jane"], ["'Jane'", "pseudonymous"]),
        (["--device", "gpu"], ["--device 'gpu'"]),
        (["--participant-screen", "-1"], ["argument --participant-screen", "'-1'"]),
    ],
)
def test_study_refuses_bad_arguments_before_any_session_row(populated, capsys, extra, words):
    data, before = populated
    day = [] if extra[0] == "--day" else ["--day", "0"]
    refused([*STUDY, *day, "--data-dir", data, *extra], capsys, *words)
    assert filed(data) == before


@pytest.mark.parametrize(
    "extra,words",
    [
        ([], ["--camera sim shows the simulated robot's view", "--robot sim"]),  # go1 robot, camera sim
        (["--robot-address", "no-such-robot.invalid:8082"], ["cannot resolve", "no-such-robot.invalid"]),
    ],
)
def test_study_with_a_go1_checks_its_address_and_camera_first(tmp_path, capsys, extra, words):
    argv = [
        "study",
        "--protocol",
        "demo",
        "--participant",
        "P01",
        "--day",
        "0",
        "--robot",
        "go1",
        "--camera",
        "sim" if not extra else "none",
        *extra,
        "--data-dir",
        tmp_path / "d",
    ]
    refused(argv, capsys, *words)
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    "protocol,words",
    [
        ("nope", ["nope: no such file or bundled protocol", "paper-day0"]),
        ("{tmp}", ["is a directory"]),
        ("{tmp}/million.yaml", ["million.yaml:", "phases[1].runs: must be an integer from 1 to 50, got 1000000"]),
        ("{tmp}/tiny-cue.yaml", ["tiny-cue.yaml:", "cue_seconds", "from 0.5 to 30", "got 1e-300"]),
        ("{tmp}/deep.yaml", ["deep.yaml:", "nested more than 20 levels deep"]),
    ],
)
def test_study_refuses_bad_protocols_quickly_and_before_anything(tmp_path, capsys, protocol, words):
    demo = (REPO / "protocols" / "demo.yaml").read_text()
    (tmp_path / "million.yaml").write_text(demo.replace("kind: practice, runs: 1,", "kind: practice, runs: 1000000,"))
    (tmp_path / "tiny-cue.yaml").write_text(demo.replace("cue_seconds: 7", "cue_seconds: 1.0e-300"))
    (tmp_path / "deep.yaml").write_text(demo + "x: " + "[" * 5000 + "]" * 5000 + "\n")
    t0 = time.monotonic()
    refused(
        [
            "study",
            "--protocol",
            protocol.format(tmp=tmp_path),
            "--participant",
            "P01",
            "--day",
            "0",
            "--robot",
            "sim",
            "--data-dir",
            tmp_path / "d",
        ],
        capsys,
        *words,
    )
    assert time.monotonic() - t0 < 5.0
    assert not (tmp_path / "d").exists()


def test_demo_refuses_bad_simulation_values(tmp_path, capsys):
    for extra, words in (
        (["--skill", "nan"], ["argument --skill", "'nan'"]),
        (["--dropouts", "-1"], ["argument --dropouts", "'-1'"]),
        (["--dropouts", "1e6"], ["argument --dropouts", "<= 60"]),
        (["--seed", "x"], ["argument --seed", "'x'"]),
        (["--bad-electrode", "Fp1"], ["argument --bad-electrode", "'Fp1'"]),
        (["--camera", "foo"], ["--camera 'foo'"]),
    ):
        refused(["demo", "--data-dir", tmp_path / "d", *extra], capsys, *words)
        assert not (tmp_path / "d").exists()


def test_study_speed_flag_in_a_fresh_process(tmp_path):
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            *STUDY,
            "--day",
            "0",
            "--forward-speed",
            "0.8",
            "--data-dir",
            str(tmp_path / "d"),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert (
        "argument --forward-speed: must be a finite number >= 0 and <= 0.5 (m/s, the hard limit), not '0.8'"
        in res.stderr
    )
    assert not (tmp_path / "d").exists()


# ---- the simulated participant, replay, protocol check --------------------------------------
@pytest.mark.parametrize(
    "argv,words",
    [
        (["sim-eeg", "--duration", "nan"], ["argument --duration", "'nan'"]),
        (["sim-eeg", "--duration", "0"], ["argument --duration", "'0'"]),
        (["sim-eeg", "--dropouts", "inf"], ["argument --dropouts", "'inf'"]),
        (["sim-eeg", "--skill", "-0.5"], ["argument --skill", "'-0.5'"]),
        (["sim-eeg", "--fatigue", "1"], ["argument --fatigue", "< 1", "'1'"]),
        (["sim-eeg", "--day", "-1"], ["argument --day", "'-1'"]),
        (["sim-eeg", "--seed", "1.5"], ["argument --seed", "'1.5'"]),
        (["replay", "x.bdf", "--speed", "0"], ["argument --speed", "> 0", "'0'"]),
        (["replay", "x.bdf", "--speed", "nan"], ["argument --speed", "'nan'"]),
        (["replay", "x.bdf", "--speed", "1e6"], ["argument --speed", "<= 100"]),
        (["protocol", "check", "demo", "--seed", "-1"], ["argument --seed", "'-1'"]),
    ],
)
def test_other_commands_refuse_bad_numbers(capsys, argv, words):
    refused(argv, capsys, *words)


def test_a_long_value_is_shortened_in_the_message(capsys):
    err = refused(["sim-eeg", "--seed", "9" * 5000], capsys, "argument --seed")
    assert len(err.splitlines()[-1]) < 200


# ---- the checks behind the options ----------------------------------------------------------
def test_robot_limits_refuse_what_the_options_refuse():
    for bad in ({"forward": 0.51}, {"yaw_rate": 1.2}, {"forward": float("nan")}, {"yaw_rate": -0.1}):
        with pytest.raises(ValueError):
            RobotLimits(**bad)
    ns = argparse.Namespace(robot="sim", sim=True, forward_speed=0.5, yaw_rate=1.0, robot_address=None, camera=None)
    spec = check_robot_and_camera(ns)  # opens nothing
    assert (spec.kind, spec.limits, spec.camera) == ("sim", RobotLimits(0.5, 1.0), "sim")
    ns.forward_speed = 0.7  # a caller that bypasses argparse is still refused
    with pytest.raises(ValueError, match="above the hard limit of 0.5 m/s"):
        check_robot_and_camera(ns)


def test_robot_address_parsing():
    assert parse_robot_address("192.168.12.1:8082") == ("192.168.12.1", 8082)
    assert parse_robot_address("192.168.12.1") == ("192.168.12.1", 8082)  # the Go1's port by default
    assert parse_robot_address("go1.local:9000") == ("go1.local", 9000)
    for bad in (
        "192.168.12.1:0",
        "192.168.12.1:65536",
        "192.168.12.1:http",
        ":8082",
        "a b:1",
        "1.2.3:80",
        "255.255.255.255:8082",
        "224.0.0.1:8082",
        "0.0.0.0:8082",
    ):
        with pytest.raises(ValueError, match="--robot-address"):
            parse_robot_address(bad)
