"""The commands that only read (report, browse, models, evaluate, replay-decisions, export-bids):
no writer lock, no migration, no file made in the data folder. They work on a read-only copy of a
data folder (as an unprivileged user, so the permissions are real even when the tests run as
root) and while a writer holds the folder, and they change no byte; what cannot be read is said
as it is (permission denied, damaged, an older schema)."""

import hashlib
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest

from app.cli import main
from app.paths import DB_NAME
from app.results.replay_decisions import replay_run
from app.storage.db import MIGRATIONS, Database
from app.storage.lock import LOCK_NAME
from app.training.offline_runs import write_run
from drivers.eeg.recording import read_recording
from tests import REPO


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A small study made by the commands: P01's day 0 (2 calibration and 2 validation runs, simulated),
    a model pre-trained on it, and a robot run (the second validation run's signal filed as one) with
    the decisions that model makes on it. ``(data folder, robot run id, its accuracy)``."""
    data = tmp_path_factory.mktemp("readonly") / "data"
    dd = ["--data-dir", str(data)]
    assert (
        main(
            [
                "simulate",
                *dd,
                "--participant",
                "P01",
                "--datasets",
                "1",
                "--runs-per-dataset",
                "2",
                "--validation-runs",
                "2",
            ]
        )
        == 0
    )
    assert main(["train", *dd, "--participant", "P01", "--epochs", "1"]) == 0
    db = Database(data / DB_NAME)
    try:
        sid, path = db.db.execute(
            "select runs.session_id, recordings.path from runs join recordings on "
            "runs.recording_id = recordings.id where phase_kind = 'validation' "
            "order by runs.id desc limit 1"
        ).fetchone()
        rec = read_recording(data / path)
        rid, _ = write_run(
            db,
            data,
            sid,
            "P01",
            rec.data,
            rec.annotations,
            phase_kind="robot",
            block=0,
            run=0,
            phase_index=3,
            kind="sim",
        )
        run_id = db.db.execute("select id from runs where recording_id = ?", [rid]).fetchone()[0]
        res = replay_run(db, data, run_id, 1)
        db.add_decisions(
            [
                {**r, "session_id": sid, "recording_id": rid, "end_sample": r["rec_end_sample"], "source": "model"}
                for r in res["rows"]
            ]
        )
        db.db["runs"].update(run_id, {"robot_accuracy": res["accuracy"], "model_id": 1})
    finally:
        db.close()
    assert not [p for p in data.iterdir() if p.name.endswith(("-wal", "-shm"))]
    return data, run_id, res["accuracy"]


def cli(argv, capsys) -> tuple[int, str, str]:
    """``mi-teleop ARGV`` in this process: exit code, stdout, stderr (a SystemExit with a message
    prints it and exits 1, as Python does)."""
    try:
        rc, extra = main(argv), ""
    except SystemExit as e:
        rc, extra = (1, f"{e.code}\n") if isinstance(e.code, str) else (e.code, "")
    out = capsys.readouterr()
    return rc, out.out, out.err + extra


def snapshot(folder: Path) -> dict:
    """Every file's bytes and mtime and every folder's mtime (a file made and removed again
    changes its folder's)."""
    out = {}
    for p in sorted([folder, *folder.rglob("*")]):
        st = p.stat()
        out[str(p.relative_to(folder))] = (
            hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir",
            st.st_mtime_ns,
        )
    return out


#: runs each read-only command with app.cli.main in one interpreter; prints {name: [rc, stdout, stderr]}
RUN_COMMANDS = textwrap.dedent("""
    import contextlib, io, json, sys
    from app.cli import main
    data, out, run_id, which = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4].split(",")
    commands = {
        "report": ["report", "--out", out + "/report"],
        "models": ["models", "--json"],
        "evaluate": ["evaluate", "--model", "1", "--participant", "P01", "--day", "0"],
        "replay-decisions": ["replay-decisions", "--run", run_id, "--model", "1"],
        "export-bids": ["export-bids", "--out", out + "/bids"],
        "browse": ["browse", "--quit-after", "0.5"],
    }
    results = {}
    for name in which:
        o, e = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
            try:
                rc = main([*commands[name], "--data-dir", data])
            except SystemExit as x:
                rc = x.code if isinstance(x.code, int) else (print(x.code, file=sys.stderr) or 1)
        results[name] = [rc, o.getvalue(), e.getvalue()]
    print("RESULTS " + json.dumps(results))
""")
ALL = ("report", "models", "evaluate", "replay-decisions", "export-bids", "browse")


def unprivileged() -> list[str]:
    """A prefix that runs a child without root's right to write anywhere (root ignores file modes);
    none when this process is not root."""
    if getattr(os, "geteuid", lambda: 1)() != 0:
        return []
    assert shutil.which("setpriv"), "running the tests as root needs setpriv (util-linux) to drop root"
    # root without any capability: file modes apply to it as to its owner, and the checkout (which
    # may sit in a folder only root can enter, as a CI clone does) stays readable
    return ["setpriv", "--bounding-set=-all", "--inh-caps=-all", "--"]


def run_commands(data: Path, out: Path, run_id: int, which=ALL, prefix=()) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    (out / "home").mkdir(exist_ok=True)
    os.chmod(out, 0o777)
    os.chmod(out / "home", 0o777)
    env = dict(os.environ, HOME=str(out / "home"), MPLCONFIGDIR=str(out / "home"), QT_QPA_PLATFORM="offscreen")
    res = subprocess.run(
        [*prefix, sys.executable, "-c", RUN_COMMANDS, str(data), str(out), str(run_id), ",".join(which)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    line = [x for x in res.stdout.splitlines() if x.startswith("RESULTS ")]
    assert res.returncode == 0 and line, res.stdout[-3000:] + res.stderr[-3000:]
    return json.loads(line[0][len("RESULTS ") :])


def check_outputs(results: dict, out: Path, run_id: int, accuracy: float, note: str | None = None) -> None:
    for name, (rc, stdout, stderr) in results.items():
        assert rc == 0, (name, stdout, stderr)
    models = json.loads(results["models"][1])
    assert [(m["id"], m["kind"], m["participants"]) for m in models] == [(1, "pretrained", ["P01"])]
    if note is not None:
        assert models[0]["note"] == note  # read through the running writer's WAL
    assert "evaluate: model 1 on P01 day 0 validation:" in results["evaluate"][1]
    assert (
        f"run {run_id}: model 1 robot-control accuracy {accuracy:.1%}" in results["replay-decisions"][1]
        and f"live with model 1: {accuracy:.1%}" in results["replay-decisions"][1]
    )
    assert (out / "report" / "report.html").is_file() and "P01" in (out / "report" / "runs.csv").read_text()
    assert json.loads((out / "bids" / "dataset_description.json").read_text())["Name"]
    assert list((out / "bids").rglob("*task-robotcontrol_run-01_eeg.bdf"))


def make_read_only(folder: Path) -> None:
    for p in [folder, *folder.rglob("*")]:
        os.chmod(p, p.stat().st_mode & ~0o222)


def make_writable(folder: Path) -> None:
    for p in [folder, *folder.rglob("*")]:
        os.chmod(p, p.stat().st_mode | 0o200)


@pytest.mark.timeout(900)
def test_on_a_read_only_copy_every_read_only_command_works_and_changes_no_byte(study):
    src, run_id, accuracy = study
    with tempfile.TemporaryDirectory() as tmp:  # a folder of its own, made unwritable below
        os.chmod(tmp, 0o755)
        data = Path(tmp) / "data"
        shutil.copytree(src, data, ignore=shutil.ignore_patterns(LOCK_NAME))
        make_read_only(data)
        before = snapshot(data)
        try:
            results = run_commands(data, Path(tmp) / "out", run_id, prefix=unprivileged())
            after = snapshot(data)
            check_outputs(results, Path(tmp) / "out", run_id, accuracy)
        finally:
            make_writable(data)
    assert after == before  # no byte, no mtime, no -wal/-shm/lock file


@pytest.mark.timeout(900)
def test_while_a_writer_holds_the_folder_they_work_read_its_latest_rows_and_make_no_file(study, tmp_path):
    src, run_id, accuracy = study
    data = tmp_path / "data"
    shutil.copytree(src, data)
    writer = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent("""
        import sys
        from app.storage.db import Database
        from app.storage.lock import lock_data_dir
        lock = lock_data_dir(sys.argv[1], "mi-teleop study")
        db = Database(lock.data_dir / "mi-teleop.sqlite")
        db.update_model(1, note="written by the running app")  # in the WAL, not yet in the file
        print("writing", flush=True)
        sys.stdin.read()
        db.close()
        lock.release()
    """),
            str(data),
        ],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert writer.stdout.readline().strip() == "writing", writer.stderr.read()
        assert main(["simulate", "--data-dir", str(data), "--participant", "P02"]) == 2  # the lock is held
        before = snapshot(data)
        names = sorted(before)
        results = run_commands(data, tmp_path / "out", run_id)
        after = snapshot(data)
        assert writer.poll() is None
    finally:
        writer.communicate("", timeout=60)
    assert writer.returncode == 0
    check_outputs(results, tmp_path / "out", run_id, accuracy, note="written by the running app")
    assert sorted(after) == names and {DB_NAME + "-wal", DB_NAME + "-shm", LOCK_NAME} <= set(names)
    # the database and its WAL are as the writer left them (the -shm is SQLite's shared index, in
    # which readers mark what they read)
    for name in (DB_NAME, DB_NAME + "-wal", "recordings"):
        assert after[name] == before[name], name
    assert {k: v for k, v in after.items() if k.startswith(("recordings/", "models/"))} == {
        k: v for k, v in before.items() if k.startswith(("recordings/", "models/"))
    }


def test_a_database_that_cannot_be_read_is_a_permission_error_not_damaged(study):
    src, run_id, _ = study
    with tempfile.TemporaryDirectory() as tmp:
        os.chmod(tmp, 0o755)
        data = Path(tmp) / "data"
        shutil.copytree(src, data, ignore=shutil.ignore_patterns(LOCK_NAME, "recordings", "models"))
        os.chmod(data / DB_NAME, 0o000)
        try:
            results = run_commands(
                data,
                Path(tmp) / "out",
                run_id,
                which=("models", "report", "evaluate", "export-bids", "browse"),
                prefix=unprivileged(),
            )
        finally:
            os.chmod(data / DB_NAME, 0o644)
    for name, (rc, _out, err) in results.items():
        assert rc == 1 and err == f"{name}: cannot read {data / DB_NAME}: permission denied\n", (name, err)


def test_a_damaged_database_is_said_damaged_and_left_as_it_is(study, tmp_path, capsys):
    src, run_id, _ = study
    data = tmp_path / "data"
    data.mkdir()
    raw = bytearray((src / DB_NAME).read_bytes())
    raw[100:8192] = os.urandom(8092)  # the header stays: SQLite itself finds the damage
    (data / DB_NAME).write_bytes(bytes(raw))
    before = snapshot(data)
    for argv in (
        ["models"],
        ["report", "--out", str(tmp_path / "out")],
        ["replay-decisions", "--run", str(run_id), "--model", "1"],
    ):
        rc, _out, err = cli([*argv, "--data-dir", str(data)], capsys)
        assert rc == 1 and err.startswith(f"{argv[0]}: {data / DB_NAME} is not a mi-teleop database (or is damaged)")
        assert "permission" not in err and "Traceback" not in err, err
    assert snapshot(data) == before


def test_an_older_schema_is_read_when_it_can_be_and_otherwise_says_to_open_it_once(tmp_path, capsys):
    for version in (3, 4):
        data = tmp_path / f"v{version}"
        data.mkdir()
        Database(data / DB_NAME, migrations=MIGRATIONS[:version]).close()
        before = snapshot(data)
        if version == 3:  # no model registry yet
            assert cli(["models", "--data-dir", str(data)], capsys) == (
                1,
                "",
                (
                    f"models: {data / DB_NAME} has schema version 3, from an older mi-teleop (this needs schema 4); it "
                    "is only read here, never changed: open it once with the app (mi-teleop gui or study; on a copy if "
                    "you prefer) to update it, then list its models.\n"
                ),
            )
        else:  # the registry is there: read as it is
            assert cli(["models", "--data-dir", str(data)], capsys) == (0, "models: none registered\n", "")
            rc, _out, err = cli(["report", "--data-dir", str(data), "--out", str(tmp_path / "out")], capsys)
            assert rc == 1 and "schema version 4, from an older mi-teleop" in err and "open it once with the app" in err
        assert snapshot(data) == before
        assert sqlite3.connect(data / DB_NAME).execute(
            "select value from meta where key = 'schema_version'"
        ).fetchone() == (str(version),)


def test_a_data_folder_that_is_not_there_is_never_created(tmp_path, capsys):
    missing = tmp_path / "nothere"
    for argv in (
        ["models"],
        ["evaluate", "--model", "1", "--participant", "P01", "--day", "0"],
        ["replay-decisions", "--run", "1", "--model", "1"],
        ["report", "--out", str(tmp_path / "out")],
        ["browse"],
    ):
        assert cli([*argv, "--data-dir", str(missing)], capsys) == (
            1,
            "",
            (
                f"{argv[0]}: no study database at {missing / DB_NAME}: "
                f"is {missing} the study's data folder (--data-dir)?\n"
            ),
        )
    rc, _out, err = cli(["export-bids", "--data-dir", str(missing), "--out", str(tmp_path / "bids")], capsys)
    assert rc == 2 and err == f"export-bids: data folder {missing} does not exist\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == []
