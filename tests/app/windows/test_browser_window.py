"""The study browser (app/results/browser_model.py, widgets/study_browser.py, app/windows/browser_window.py) on a
study made by the real autopilot: it shows the database's participants, days, sessions, runs and
models, and browsing leaves every file of the study exactly as it was."""

import argparse
import hashlib
import shutil
import sqlite3

import pytest
from PySide6 import QtCore, QtGui, QtWidgets

from app.cli import results_cmds
from app.paths import DB_NAME
from app.results.browser_model import StudyBrowserError, StudyCatalog
from app.storage.db import SCHEMA_VERSION, Database
from app.windows.browser_window import BrowserWindow
from widgets.study_browser import RUN_COLUMNS, StudyBrowser
from widgets.study_panel import STATUS_COLORS

NO_EDIT = QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers


def _state(folder):
    """Everything browsing could change: the database's bytes and mtime, and the folder's entries."""
    db = folder / DB_NAME
    return {
        "sha256": hashlib.sha256(db.read_bytes()).hexdigest(),
        "mtime_ns": db.stat().st_mtime_ns,
        "files": sorted(p.name for p in folder.iterdir()),
    }


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def _expected(data, tmp_path):
    """The database's rows, read from a private copy (so this reading cannot touch the study)."""
    work = tmp_path / "expected"
    work.mkdir()
    for p in data.iterdir():
        if p.name.startswith(DB_NAME):
            shutil.copy2(p, work / p.name)
    conn = sqlite3.connect(work / DB_NAME)
    conn.row_factory = sqlite3.Row
    try:
        sessions = [dict(r) for r in conn.execute("select * from sessions order by id")]
        runs = {
            s["id"]: [
                dict(r)
                for r in conn.execute(
                    "select * from runs where session_id = ? order by phase_index, block, run, attempt, id", [s["id"]]
                )
            ]
            for s in sessions
        }
        models = [dict(r) for r in conn.execute("select * from models order by id")]
    finally:
        conn.close()
    return sessions, runs, models


def _column(table, name, columns):
    j = columns.index(name)
    return [table.item(i, j).text() for i in range(table.rowCount())]


def _tree(browser):
    """{participant label: {day label: [session labels]}}"""
    out = {}
    for i in range(browser.tree.topLevelItemCount()):
        p = browser.tree.topLevelItem(i)
        out[p.text(0)] = {
            p.child(k).text(0): [p.child(k).child(m).text(0) for m in range(p.child(k).childCount())]
            for k in range(p.childCount())
        }
    return out


@pytest.fixture
def window(qtbot, autopilot_study):
    win = BrowserWindow(autopilot_study.data)
    qtbot.addWidget(win)
    win.show()
    yield win
    win.close()


@pytest.mark.timeout(1500)
def test_tree_lists_the_participant_with_days_0_and_1(window):
    tree = _tree(window.browser)
    assert list(tree) == ["P01"]
    assert list(tree["P01"]) == ["day 0", "day 1"]
    assert all(len(sessions) == 1 for sessions in tree["P01"].values())
    assert "demo" in tree["P01"]["day 0"][0] and "demo-dayN" in tree["P01"]["day 1"][0]
    assert len(window.browser.session_ids()) == 2


@pytest.mark.timeout(1500)
def test_runs_table_of_each_session_has_the_database_rows(qtbot, window, autopilot_study, tmp_path):
    sessions, runs, _ = _expected(autopilot_study.data, tmp_path)
    b = window.browser
    for s in sessions:
        with qtbot.waitSignal(b.session_selected, timeout=2000) as sig:
            b.select_session(s["id"])
        assert sig.args == [s["id"]]
        rows = runs[s["id"]]
        assert b.runs_table.rowCount() == len(rows) > 0
        assert b.tabs.tabText(0) == f"Runs ({len(rows)})"
        statuses = _column(b.runs_table, "status", RUN_COLUMNS)
        assert statuses == [r["status"] for r in rows]
        assert _column(b.runs_table, "robot acc.", RUN_COLUMNS) == [
            "" if r["robot_accuracy"] is None else f"{100 * r['robot_accuracy']:.1f} %" for r in rows
        ]
        assert _column(b.runs_table, "signal quality", RUN_COLUMNS) == [r["quality"] or "" for r in rows]
        assert _column(b.runs_table, "recording", RUN_COLUMNS) == ["on disk"] * len(rows)
        j = RUN_COLUMNS.index("status")
        for i, st in enumerate(statuses):  # coloured like the study panel's
            if st in STATUS_COLORS:
                assert b.runs_table.item(i, j).foreground().color() == QtGui.QColor(STATUS_COLORS[st])
        robot = [r for r in rows if r["phase_kind"] == "robot"]
        assert robot and all(r["robot_accuracy"] is not None for r in robot)
        assert "read-only: finished session" in b.header.text()
        mean = sum(r["robot_accuracy"] for r in robot) / len(robot)
        assert f"robot accuracy mean {100 * mean:.1f} %" in b.summary.text()


@pytest.mark.timeout(1500)
def test_models_table_shows_the_group_model_and_the_finetuned_models_with_their_parent(
    qtbot, window, autopilot_study, tmp_path
):
    from widgets.study_browser import MODEL_COLUMNS

    _, _, models = _expected(autopilot_study.data, tmp_path)
    pre = [m for m in models if m["kind"] == "pretrained"]  # the shipped demo group model, registered
    fine = [m for m in models if m["kind"] == "finetuned"]  # day 0 and day 1, each fine-tuned from it
    assert len(pre) == 1 and len(fine) == 2 and all(f["parent_id"] == pre[0]["id"] for f in fine)
    b = window.browser
    b.select_session(b.session_ids()[1])
    b.tabs.setCurrentWidget(b.models_table)
    t = b.models_table
    assert t.rowCount() == 3  # P01's two models and the group model they started from
    assert _column(t, "kind", MODEL_COLUMNS) == ["pretrained", "finetuned", "finetuned"]
    assert _column(t, "parent", MODEL_COLUMNS) == ["—"] + [f"model {pre[0]['id']} (pretrained)"] * 2
    assert _column(t, "this session", MODEL_COLUMNS) == ["", "", "trained + used here"]
    data = _column(t, "data", MODEL_COLUMNS)
    assert "SIM-01" in data[0] and f"{pre[0]['n_windows']} windows" in data[0]
    assert "day 0" in data[1] and f"{fine[0]['n_windows']} windows" in data[1]
    assert "day 1" in data[2] and f"{fine[1]['n_windows']} windows" in data[2]
    import json

    for m, acc, kappa in zip(models, _column(t, "validation acc.", MODEL_COLUMNS), _column(t, "kappa", MODEL_COLUMNS)):
        val = json.loads(m["metrics"])["validation"]
        assert acc == f"{100 * val['balanced_accuracy']:.1f} %"
        assert kappa == f"{val['kappa']:.2f}"


@pytest.mark.timeout(1500)
def test_browsing_every_session_and_tab_leaves_the_study_byte_identical(qtbot, autopilot_study):
    data = autopilot_study.data
    before = _state(data)
    win = BrowserWindow(data)
    qtbot.addWidget(win)
    win.show()
    b = win.browser
    for sid in b.session_ids():
        b.select_session(sid)
        for k in range(b.tabs.count()):
            b.tabs.setCurrentIndex(k)
            qtbot.wait(20)
    win.reload()
    cat = win.catalog
    for p in cat.participants():
        cat.days(p["code"])
        cat.models(p["code"])
    for s in cat.sessions():
        cat.runs(s["id"]), cat.notes(s["id"]), cat.summary(s["id"])
    win.close()
    after = _state(data)
    assert after == before
    assert not any(n.endswith("-journal") for n in after["files"])
    assert (f"{DB_NAME}-wal" in after["files"]) == (f"{DB_NAME}-wal" in before["files"])


def test_a_database_no_app_has_open_is_read_without_creating_any_file(qtbot, tmp_path):
    """A cleanly closed WAL database (no -wal beside it): a plain read-only connection would create
    -wal and -shm; the catalog creates nothing."""
    db = Database(tmp_path / DB_NAME)
    db.add_participant("P02")
    sid = db.start_session("P02", 0, ["A", "B"], protocol="demo")
    db.end_session(sid, status="done")
    db.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == [DB_NAME]
    before = _state(tmp_path)
    w = StudyBrowser()
    qtbot.addWidget(w)
    w.load(StudyCatalog(tmp_path))
    assert w.session_ids() == [sid] and "read-only: finished session" in w.header.text()
    assert _state(tmp_path) == before


def test_a_session_the_app_is_writing_is_followed(qtbot, tmp_path):
    """The app has the database open (its WAL holds commits): the catalog reads through it."""
    db = Database(tmp_path / DB_NAME)
    try:
        sid = db.start_session("P03", 0, ["A", "B"], protocol="demo")
        cat = StudyCatalog(tmp_path)
        assert cat.session(sid)["in_progress"]
        db.add_events([{"session_id": sid, "kind": "note", "value": "electrode gel refreshed"}])
        assert [n["text"] for n in cat.notes(sid)] == ["electrode gel refreshed"]
        w = StudyBrowser()
        qtbot.addWidget(w)
        w.load(cat)
        assert w.header.text() == "session in progress (open)"
        db.end_session(sid, status="ended")
        w.load(cat)
        assert w.header.text() == "read-only: finished session (ended)"
    finally:
        db.close()


@pytest.mark.timeout(1500)
def test_tables_are_not_editable(window):
    b = window.browser
    assert b.tree.editTriggers() == NO_EDIT
    for t in (b.runs_table, b.models_table, b.notes_table):
        assert t.editTriggers() == NO_EDIT
    for sid in b.session_ids():
        b.select_session(sid)
        for t in (b.runs_table, b.models_table, b.notes_table):
            for i in range(t.rowCount()):
                for j in range(t.columnCount()):
                    assert not t.item(i, j).flags() & QtCore.Qt.ItemFlag.ItemIsEditable
    editors = (
        QtWidgets.QLineEdit,
        QtWidgets.QTextEdit,
        QtWidgets.QPlainTextEdit,
        QtWidgets.QPushButton,
        QtWidgets.QCheckBox,
        QtWidgets.QRadioButton,
        QtWidgets.QAbstractSpinBox,
        QtWidgets.QComboBox,
    )
    assert not [w for cls in editors for w in b.findChildren(cls)]  # nothing to type into or press


@pytest.mark.timeout(1500)
def test_a_database_from_a_newer_app_gives_a_clear_message(qtbot, autopilot_study, tmp_path, capsys):
    data = _copy(autopilot_study.data, tmp_path / "newer")
    conn = sqlite3.connect(data / DB_NAME)
    with conn:
        conn.execute("update meta set value = '999' where key = 'schema_version'")
    conn.close()
    before = _state(data)
    with pytest.raises(StudyBrowserError) as e:
        StudyCatalog(data)
    msg = str(e.value)
    assert "999" in msg and "newer mi-teleop" in msg and f"up to {SCHEMA_VERSION}" in msg and str(data) in msg
    with pytest.raises(StudyBrowserError, match="newer mi-teleop"):
        BrowserWindow(data)
    assert results_cmds.run_browse(argparse.Namespace(data_dir=str(data))) == 1
    assert "newer mi-teleop" in capsys.readouterr().err
    assert _state(data) == before


def test_a_missing_database_gives_a_clear_message(tmp_path, capsys):
    missing = tmp_path / "no-such-study"
    with pytest.raises(StudyBrowserError) as e:
        StudyCatalog(missing)
    assert str(missing / DB_NAME) in str(e.value) and "no study database" in str(e.value)
    assert results_cmds.run_browse(argparse.Namespace(data_dir=str(missing))) == 1
    assert "no study database" in capsys.readouterr().err
    assert not missing.exists()  # browsing creates no folder either


def test_the_browse_command_parses():
    parser = argparse.ArgumentParser()
    results_cmds.add_browse_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["browse", "--data-dir", "/x", "--session", "3"])
    assert (args.command, args.data_dir, args.session) == ("browse", "/x", 3)


@pytest.mark.timeout(1500)
def test_an_open_session_shows_as_in_progress(qtbot, autopilot_study, tmp_path):
    data = _copy(autopilot_study.data, tmp_path / "open")
    conn = sqlite3.connect(data / DB_NAME)
    with conn:
        sid = conn.execute("select max(id) from sessions").fetchone()[0]
        conn.execute("update sessions set status = 'open', ended_at = null where id = ?", [sid])
        run_id, rec = conn.execute(
            "select r.id, rec.path from runs r join recordings rec on rec.id = r.recording_id "
            "where r.session_id = ? order by r.id limit 1",
            [sid],
        ).fetchone()
        conn.execute("update runs set status = 'bad', note = 'participant moved' where id = ?", [run_id])
        conn.execute(
            "insert into events (session_id, kind, value, wall_time) values (?, 'note', ?, ?)",
            [sid, "the participant asked for a break", "2099-01-01T00:00:00.000+00:00"],
        )
    conn.close()
    (data / rec).unlink()
    win = BrowserWindow(data)
    qtbot.addWidget(win)
    win.show()
    b = win.browser
    b.select_session(sid)
    assert b.header.text() == "session in progress (open)"
    tree = _tree(b)
    assert list(tree) == ["P01  (in progress)"]
    assert any("in progress" in label for labels in tree["P01  (in progress)"].values() for label in labels)
    assert _column(b.runs_table, "status", RUN_COLUMNS)[0] == "bad"
    assert b.runs_table.item(0, RUN_COLUMNS.index("status")).foreground().color() == QtGui.QColor(STATUS_COLORS["bad"])
    assert _column(b.runs_table, "note", RUN_COLUMNS)[0] == "participant moved"
    assert _column(b.runs_table, "recording", RUN_COLUMNS)[0] == "missing"
    assert win.catalog.summary(sid)["in_progress"] is True
    b.tabs.setCurrentWidget(b.notes_table)
    texts = [b.notes_table.item(i, 2).text() for i in range(b.notes_table.rowCount())]
    assert texts[-1] == "the participant asked for a break"
    others = [s for s in b.session_ids() if s != sid]
    b.select_session(others[0])
    assert b.header.text().startswith("read-only: finished session")
