"""The `mi-teleop` command: help on every subcommand, clear errors for bad input."""

import subprocess
import sys

import pytest

from app.cli import main
from tests import REPO
from tests.fakes.lsl import FakeHeadset


@pytest.mark.parametrize(
    "command,expect",
    [
        ("demo", "--headsets"),
        ("gui", "--participant-screen"),
        ("sim-eeg", "--skill"),
        ("replay", "--speed"),
        ("record", "--seconds"),
        ("study", "--autopilot"),
        ("protocol check", "--json"),
    ],
)
def test_every_subcommand_has_help(command, expect):
    res = subprocess.run(
        [sys.executable, "-m", "app.cli", *command.split(), "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0 and expect in res.stdout
    if command in ("demo", "gui", "record", "study"):  # the commands that store study data
        assert "--data-dir" in res.stdout


def test_top_level_help_lists_the_commands():
    res = subprocess.run(
        [sys.executable, "-m", "app.cli", "--help"], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0
    for c in ("demo", "gui", "sim-eeg", "replay", "record", "study", "protocol"):
        assert c in res.stdout


def test_record_refuses_a_name_as_participant_code(tmp_path, capsys):
    rc = main(
        ["record", "--seconds", "1", "--headsets", "A1,A2", "--participant", "Alice", "--data-dir", str(tmp_path)]
    )
    assert rc == 2 and "pseudonymous" in capsys.readouterr().err


def test_headsets_option_needs_two_different_serials(capsys):
    with pytest.raises(SystemExit) as e:
        main(["record", "--seconds", "1", "--headsets", "UN-1"])
    assert e.value.code == 2 and "two serials" in capsys.readouterr().err


def test_record_without_streams_says_so_and_writes_nothing(tmp_path, serials, capsys):
    rc = main(
        [
            "record",
            "--seconds",
            "1",
            "--headsets",
            ",".join(serials),
            "--data-dir",
            str(tmp_path),
            "--connect-timeout",
            "1",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 1 and "no headset stream found" in err and serials[0] in err
    assert not list((tmp_path / "recordings").rglob("*.bdf"))


def test_record_names_a_stream_that_is_not_a_unicorn(tmp_path, serials, capsys):
    wrong = FakeHeadset(serials[0], 0, channels=24)
    rc = main(
        [
            "record",
            "--seconds",
            "1",
            "--headsets",
            ",".join(serials),
            "--data-dir",
            str(tmp_path),
            "--connect-timeout",
            "3",
        ]
    )
    err = capsys.readouterr().err
    del wrong
    assert rc == 1
    assert f"source_id {serials[0]!r}" in err and "24 channels" in err


def test_study_refuses_a_malformed_protocol_before_starting_anything(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text((REPO / "protocols" / "demo.yaml").read_text().replace("command: forward", "command: jump"))
    rc = main(
        ["study", "--protocol", str(bad), "--participant", "P01", "--day", "0", "--data-dir", str(tmp_path / "d")]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "bad.yaml:" in err and "classes.K.command" in err and "jump" in err
    assert not (tmp_path / "d").exists()  # nothing started, nothing written


def test_study_refuses_a_day_the_protocol_is_not_for(tmp_path, capsys):
    rc = main(["study", "--protocol", "paper-dayN", "--participant", "P01", "--day", "0", "--data-dir", str(tmp_path)])
    assert rc == 2 and "not day 0" in capsys.readouterr().err
