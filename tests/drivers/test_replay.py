"""Replay: Unicorn Recorder CSV parsing, replay sources, a real LSL round trip, the CLI."""

from __future__ import annotations

import argparse
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pylsl
import pytest

from drivers.eeg import unicorn
from drivers.eeg.recording import RecordingWriter, read_recording
from drivers.eeg.replay import (
    Replay,
    ReplayError,
    add_arguments,
    load_source,
    read_unicorn_csv,
    run,
)
from tests import SHARED_DATA

GTEC_DIR = SHARED_DATA / "unicorn_recorder_gtec"
GTEC_FILES = sorted(GTEC_DIR.glob("*.csv"))


def require_gtec():
    """g.tec's example CSVs may not be redistributed in the repo; they live beside it."""
    assert GTEC_FILES, f"no Unicorn Recorder CSVs in {GTEC_DIR} (set MI_TELEOP_SHARED_DATA to the shared data folder)"


HEADER = ",".join(unicorn.STREAM_COLUMNS)


def make_bdf(path: Path, n: int = 500, gap=(200, 250)) -> np.ndarray:
    """A 16-channel recording with a device-1 dropout; returns what was appended."""
    i = np.arange(n)[:, None]
    x = 20_000.0 * np.cos(np.arange(16))[None, :] + 10 * np.sin(i / 7.0 + np.arange(16)) + i * 0.01
    x[gap[0] : gap[1], :8] = np.nan
    with RecordingWriter(
        path,
        unicorn.CHANNEL_NAMES,
        gap_groups={"D1": range(8), "D2": range(8, 16)},
        start_time=datetime(2025, 1, 2, tzinfo=UTC),
    ) as w:
        w.append(x)
    return x


def write_csv(path: Path, counters, header: str = HEADER) -> np.ndarray:
    rows = np.zeros((len(counters), 17))
    rows[:, :8] = np.arange(len(counters))[:, None] * 0.5 + np.arange(8)
    rows[:, 9] = 1.0
    rows[:, 14] = 87
    rows[:, 15] = counters
    rows[:, 16] = 1
    path.write_text(header + "\n" + "\n".join(",".join(f"{v:.3f}" for v in r) for r in rows) + "\n")
    return rows.astype(np.float32)


# ---------------------------------------------------------------------------- CSV


def test_reads_gtec_recorder_csvs():
    require_gtec()
    assert len(GTEC_FILES) == 3
    for f in GTEC_FILES:
        d = read_unicorn_csv(f)
        n_lines = sum(1 for line in f.read_text().splitlines() if line.strip())
        assert d.dtype == np.float32 and d.shape == (n_lines - 1, 17)
        assert 15 < len(d) / unicorn.SFREQ < 45  # the README's 17.5 s .. 42.6 s
        counter = d[:, unicorn.COUNTER_INDEX]
        assert (np.diff(counter) == 1).all()  # 250 Hz, no dropped samples
        assert (d[:, unicorn.BATTERY_INDEX] <= 100).all()
        acc = np.linalg.norm(d[:, unicorn.ACC_SLICE], axis=1)
        assert np.median(acc) == pytest.approx(1.0, abs=0.1)  # gravity, in g
        assert np.abs(d[:, unicorn.EEG_SLICE]).max() < unicorn.INPUT_RANGE_UV


def test_csv_errors_name_file_and_problem(tmp_path):
    bad_header = tmp_path / "cols.csv"
    write_csv(bad_header, [1, 2], header=HEADER.replace(",Validation Indicator", ""))
    with pytest.raises(ReplayError, match=r"cols\.csv.*header.*16.*missing \['Validation Indicator'\]"):
        read_unicorn_csv(bad_header)
    bad_cell = tmp_path / "cell.csv"
    write_csv(bad_cell, [1, 2, 3])
    lines = bad_cell.read_text().splitlines()
    lines[2] = lines[2].replace("1.000", "abc", 1)  # line 3, column 'Accelerometer Y'
    bad_cell.write_text("\n".join(lines))
    with pytest.raises(ReplayError, match=r"cell\.csv, line 3, column 'Accelerometer Y': 'abc' is not a number"):
        read_unicorn_csv(bad_cell)
    short_row = tmp_path / "short.csv"
    short_row.write_text(HEADER + "\n" + ",".join(["1"] * 17) + "\n" + ",".join(["1"] * 12) + "\n")
    with pytest.raises(ReplayError, match=r"short\.csv, line 3: 12 cells, expected 17"):
        read_unicorn_csv(short_row)
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ReplayError, match="empty"):
        read_unicorn_csv(empty)
    only_header = tmp_path / "h.csv"
    only_header.write_text(HEADER + "\n")
    with pytest.raises(ReplayError, match="no samples"):
        read_unicorn_csv(only_header)
    binary = tmp_path / "b.csv"
    binary.write_bytes(b"\xff\xfe\x00\x81" * 50)
    with pytest.raises(ReplayError, match="not a text file"):
        read_unicorn_csv(binary)
    with pytest.raises(ReplayError, match="no such file"):
        read_unicorn_csv(tmp_path / "missing.csv")


# ---------------------------------------------------------------------------- sources


def test_bdf_source_rebuilds_counters_and_dropouts(tmp_path):
    x = make_bdf(tmp_path / "r.bdf")
    src = load_source([tmp_path / "r.bdf"])
    assert src.n_streams == 2 and src.n_slots == 500
    rows, delivered = src(600)  # asks past the end: gets what there is
    assert rows.shape == (500, 2, 17) and delivered.shape == (500, 2)
    assert not delivered[200:250, 0].any() and delivered[:200, 0].all() and delivered[250:, 0].all()
    assert delivered[:, 1].all()
    assert (rows[:, :, unicorn.COUNTER_INDEX] == np.arange(1, 501)[:, None]).all()
    np.testing.assert_array_equal(rows[:, :, unicorn.ACC_SLICE][0], [[0, 1, 0], [0, 1, 0]])
    assert (rows[:, :, unicorn.GYRO_SLICE] == 0).all()
    assert (rows[:, :, unicorn.BATTERY_INDEX] == 100).all() and (rows[:, :, unicorn.VALIDATION_INDEX] == 1).all()
    ok = delivered[:, 0]
    np.testing.assert_allclose(rows[ok, 0, :8], x[ok, :8], atol=0.05)
    np.testing.assert_allclose(rows[:, 1, :8], x[:, 8:], atol=0.05)
    with pytest.raises(StopIteration):
        src(10)


def test_csv_source_keeps_counter_gaps_and_loops(tmp_path):
    counters = [10, 11, 12, 16, 17]  # samples 13-15 were dropped in the recording
    rows = write_csv(tmp_path / "a.csv", counters)
    src = load_source([tmp_path / "a.csv"], loop=True)
    assert src.n_streams == 1 and src.n_slots == 8
    out, delivered = src(16)
    assert delivered[:, 0].tolist() == [True] * 3 + [False] * 3 + [True] * 2 + [True] * 3 + [False] * 3 + [True] * 2
    got = out[delivered[:, 0], 0]
    np.testing.assert_array_equal(got[:5, :8], rows[:, :8])
    np.testing.assert_array_equal(got[:5, 8:15], rows[:, 8:15])
    # counters: the file's, then, after the loop, the same pattern 8 further on
    assert got[:, unicorn.COUNTER_INDEX].tolist() == counters + [c + 8 for c in counters]


def test_two_csvs_two_streams_and_bad_counters(tmp_path):
    write_csv(tmp_path / "1.csv", np.arange(100, 110))
    write_csv(tmp_path / "2.csv", np.arange(5, 12))
    src = load_source([tmp_path / "1.csv", tmp_path / "2.csv"])
    out, delivered = src(20)
    assert out.shape == (10, 2, 17)
    assert delivered[:, 0].all() and delivered[:7, 1].all() and not delivered[7:, 1].any()
    assert out[0, :, unicorn.COUNTER_INDEX].tolist() == [100, 5]
    write_csv(tmp_path / "back.csv", [5, 6, 6, 7])
    with pytest.raises(ReplayError, match=r"back\.csv, line 4: the counter does not increase"):
        load_source([tmp_path / "back.csv"])
    make_bdf(tmp_path / "x.bdf", n=125)
    with pytest.raises(ReplayError, match="one .bdf recording or one or two"):
        load_source([tmp_path / "1.csv", tmp_path / "x.bdf"])
    with pytest.raises(ReplayError, match="one BDF recording at a time"):
        load_source([tmp_path / "x.bdf", tmp_path / "x.bdf"])


# ---------------------------------------------------------------------------- LSL


def _inlet(serial: str) -> pylsl.StreamInlet:
    found = pylsl.resolve_byprop("source_id", serial, 1, 10.0)
    assert found, f"no LSL stream with source_id {serial}"
    inlet = pylsl.StreamInlet(found[0], max_buflen=30)
    inlet.open_stream(10.0)
    return inlet


def _pull(inlet: pylsl.StreamInlet, n: int, timeout: float = 15.0) -> np.ndarray:
    got = []
    deadline = time.monotonic() + timeout
    while sum(len(c) for c in got) < n and time.monotonic() < deadline:
        chunk, _ = inlet.pull_chunk(timeout=0.2)
        if chunk:
            got.append(np.asarray(chunk, np.float32))
    return np.concatenate(got) if got else np.empty((0, 17), np.float32)


def test_lsl_round_trip_of_a_recording_with_a_gap(tmp_path, serials):
    path = tmp_path / "r.bdf"
    make_bdf(path, n=500, gap=(200, 250))
    want = read_recording(path).data.astype(np.float32)
    replay = Replay([path], serials=serials, speed=4.0).open()
    try:
        inlets = [_inlet(s) for s in serials]
        info = inlets[0].info()
        assert (info.type(), info.channel_count(), info.nominal_srate()) == ("Data", 17, 250.0)
        replay.start()
        assert replay.wait(10.0)
        dev1, dev2 = _pull(inlets[0], 450), _pull(inlets[1], 500)
    finally:
        replay.stop()
    assert dev1.shape == (450, 17) and dev2.shape == (500, 17)
    c1 = dev1[:, unicorn.COUNTER_INDEX]
    assert c1.tolist() == list(range(1, 201)) + list(range(251, 501))  # jumps over the dropout
    assert np.diff(c1).max() == 51
    assert dev2[:, unicorn.COUNTER_INDEX].tolist() == list(range(1, 501))
    idx1 = c1.astype(int) - 1
    np.testing.assert_array_equal(dev1[:, :8], want[idx1, :8])  # channels by position
    np.testing.assert_array_equal(dev2[:, :8], want[:, 8:])
    np.testing.assert_array_equal(dev1[:, unicorn.BATTERY_INDEX], 100)


def test_lsl_replay_of_a_gtec_csv(serials):
    require_gtec()
    f = GTEC_FILES[0]
    want = read_unicorn_csv(f)
    replay = Replay([f], serials=serials, speed=10.0).open()
    try:
        inlet = _inlet(serials[0])
        replay.start()
        got = _pull(inlet, 500)
    finally:
        replay.stop()
    assert len(got) >= 500
    np.testing.assert_array_equal(got[:500], want[:500])  # original counters kept


# ---------------------------------------------------------------------------- CLI


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="mi-teleop replay")
    add_arguments(parser)
    return parser.parse_args(list(argv))


def test_cli_errors_exit_2(tmp_path, capsys):
    assert run(_args(str(tmp_path / "missing.bdf"))) == 2
    assert "missing.bdf: no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.bdf"
    junk.write_bytes(b"not a bdf" * 100)
    assert run(_args(str(junk))) == 2
    assert "junk.bdf is not a readable BDF recording" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert run(_args(str(bad))) == 2
    assert "bad.csv is not a Unicorn Recorder CSV" in capsys.readouterr().err
    make_bdf(tmp_path / "ok.bdf", n=125)
    assert run(_args(str(tmp_path / "ok.bdf"), "--headsets", "ONLYONE")) == 2
    assert "--headsets needs two serials" in capsys.readouterr().err
    for speed in ("0", "nan", "inf", "-1"):  # refused while parsing, before anything is opened
        with pytest.raises(SystemExit) as exc:
            _args(str(tmp_path / "ok.bdf"), "--speed", speed)
        assert exc.value.code == 2 and "argument --speed: must be a finite number > 0" in capsys.readouterr().err
    with pytest.raises(ReplayError, match="speed must be a finite number > 0"):
        Replay([tmp_path / "ok.bdf"], speed=float("inf"))


def test_cli_replays_a_file_to_the_end(tmp_path, serials, capsys):
    make_bdf(tmp_path / "ok.bdf", n=250)
    t = time.monotonic()
    assert run(_args(str(tmp_path / "ok.bdf"), "--headsets", ",".join(serials), "--speed", "10")) == 0
    assert time.monotonic() - t < 5
    out = capsys.readouterr().out
    assert f"{serials[0]} (device 1)" in out and f"{serials[1]} (device 2)" in out
