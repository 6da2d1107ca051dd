"""The BDF+ recording file: round trip, MNE as an external reader, crash safety, recovery."""

from __future__ import annotations

import errno
import inspect
import os
import signal
import subprocess
import sys
import textwrap
import time
from datetime import UTC, datetime

import numpy as np
import pytest

from drivers.eeg import recording as rec
from drivers.eeg import unicorn
from drivers.eeg.recording import RecordingError, RecordingWriter, read_recording, recover
from tests import REPO

GROUPS = {"D1": list(range(8)), "D2": list(range(8, 16))}
START = datetime(2025, 3, 4, 5, 6, 7, tzinfo=UTC)
STEP = 2 * unicorn.INPUT_RANGE_UV / (2**24 - 1)  # uV per digital step
HALF_STEP = STEP / 2 * (1 + 1e-9)
SPR = 125


def signal_block(start: int, n: int) -> np.ndarray:
    """Deterministic 16-channel test signal in uV (DC offsets of tens of mV, EEG-sized noise),
    with a device-1 dropout at samples 480-549 and a device-2 dropout at 1240-1259."""
    import numpy as np

    i = np.arange(start, start + n)[:, None]
    ch = np.arange(16)[None, :]
    x = (
        30_000.0 * np.sin(ch + 1.0)
        + 40.0 * np.sin(2 * np.pi * (i / 250.0) * (3 + ch))
        + 0.37 * ((i * 7 + ch * 13) % 11)
    )
    x[(i[:, 0] >= 480) & (i[:, 0] < 550), :8] = np.nan
    x[(i[:, 0] >= 1240) & (i[:, 0] < 1260), 8:] = np.nan
    return x


def make_writer(path, **kw) -> RecordingWriter:
    kw.setdefault("gap_groups", GROUPS)
    kw.setdefault("subject_code", "P07")
    kw.setdefault("start_time", START)
    return RecordingWriter(path, unicorn.CHANNEL_NAMES, **kw)


def write_file(path, n=1400, chunk=50, markers=((300, 250, "cue/R"), (1000, 0, "cue/end"))):
    """Write ``n`` samples of signal_block in ``chunk``-sized appends; each marker is
    annotated just before the append that reaches its onset."""
    todo = sorted(markers)
    with make_writer(path) as w:
        for s in range(0, n, chunk):
            while todo and todo[0][0] < s + chunk:
                w.annotate(*todo.pop(0))
            w.append(signal_block(s, min(chunk, n - s)))
        for m in todo:
            w.annotate(*m)
    return w.close()


def assert_equal_within_quantisation(got: np.ndarray, want: np.ndarray) -> None:
    assert got.shape == want.shape
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    err = np.abs(np.nan_to_num(got) - np.nan_to_num(want))
    assert err.max() <= HALF_STEP, err.max()


# ---------------------------------------------------------------------------- round trip


def test_round_trip_values_gaps_markers(tmp_path):
    path = tmp_path / "r.bdf"
    summary = write_file(path)
    want = signal_block(0, 1400)
    assert summary.n_samples == 1400 and summary.n_records == 12 and summary.n_padding == 100
    assert summary.duration == pytest.approx(5.6)
    assert summary.n_gap_samples == {"D1": 70, "D2": 20}
    assert summary.n_clipped == 0
    r = read_recording(path)
    assert r.channel_names == list(unicorn.CHANNEL_NAMES)
    assert r.sfreq == 250.0 and r.start_time == START and r.complete
    assert r.n_padding == 100
    assert_equal_within_quantisation(r.data, want)
    assert r.annotations == [(1.2, 1.0, "cue/R"), (4.0, 0.0, "cue/end")]
    # both dropouts cross a record boundary: stored in two pieces each, merged on read
    assert r.gaps == {"D1": [(480, 70)], "D2": [(1240, 20)]}
    assert r.gap_groups == {g: [unicorn.CHANNEL_NAMES[i] for i in ix] for g, ix in GROUPS.items()}
    assert r.data.dtype == np.float64


def test_header_fields(tmp_path):
    path = tmp_path / "h.bdf"
    write_file(path, n=500, markers=())
    head = path.read_bytes()[: 256 * 18]
    assert head[:8] == b"\xffBIOSEMI"
    assert head[8:88].decode().rstrip() == "P07 X X X"
    assert head[88:168].decode().rstrip() == "Startdate 04-MAR-2025 X X mi-teleop"
    assert head[168:184] == b"04.03.2505.06.07"
    assert head[184:192].decode().strip() == str(256 * 18)
    assert head[192:197] == b"BDF+C"
    assert head[236:244].decode().strip() == "4"
    assert head[244:252].decode().strip() == "0.5"
    assert head[252:256].decode().strip() == "17"
    labels = [head[256 + 16 * i : 256 + 16 * (i + 1)].decode().strip() for i in range(17)]
    assert labels == [*unicorn.CHANNEL_NAMES, "BDF Annotations"]
    sig = head[256:]
    units = [sig[17 * 96 + 8 * i : 17 * 96 + 8 * (i + 1)].decode().strip() for i in range(17)]
    assert units[:16] == ["uV"] * 16
    pmin = [sig[17 * 104 + 8 * i : 17 * 104 + 8 * (i + 1)].decode().strip() for i in range(16)]
    dmin = [sig[17 * 120 + 8 * i : 17 * 120 + 8 * (i + 1)].decode().strip() for i in range(16)]
    assert set(pmin) == {"-750000"} and set(dmin) == {"-8388608"}


def test_mne_reads_the_finished_file(tmp_path):
    import mne  # the external reference reader (a test extra)

    path = tmp_path / "m.bdf"
    write_file(path)
    raw = mne.io.read_raw(path, preload=True, verbose="error")
    assert raw.ch_names == list(unicorn.CHANNEL_NAMES)
    assert raw.info["sfreq"] == 250.0
    assert raw.info["meas_date"] == START
    assert raw.n_times == 1500  # 1400 samples + 100 padding
    volts = raw.get_data().T
    want = signal_block(0, 1400)
    ok = ~np.isnan(want)
    err = np.abs(volts[:1400] - np.nan_to_num(want) * 1e-6)[ok]
    assert err.max() <= HALF_STEP * 1e-6 * (1 + 1e-6)
    ann = sorted(zip(raw.annotations.onset, raw.annotations.duration, raw.annotations.description))
    by = lambda text: [(round(o, 6), round(d, 6)) for o, d, t in ann if t == text]  # noqa: E731
    assert by("cue/R") == [(1.2, 1.0)]
    assert by("cue/end") == [(4.0, 0.0)]
    assert by("BAD_gap_D1") == [(1.92, 0.08), (2.0, 0.2)]  # split at the record boundary (2.0 s)
    assert by("BAD_gap_D2") == [(4.96, 0.04), (5.0, 0.04)]
    assert by("BAD_pad") == [(5.6, 0.4)]


def test_chunk_sizes_give_byte_identical_files(tmp_path):
    digests = set()
    for chunk in (1, 7, 125, 1000):
        digests.add(write_file(tmp_path / f"c{chunk}.bdf", n=1310, chunk=chunk).sha256)
    assert len(digests) == 1


def test_disk_at_most_one_record_behind(tmp_path):
    path = tmp_path / "d.bdf"
    w = make_writer(path)
    header = 256 * 18
    assert path.stat().st_size == header  # header on disk at open, record count -1
    assert path.read_bytes()[236:244].strip() == b"-1"
    w.append(signal_block(0, 124))
    assert w.n_samples_on_disk == 0
    w.append(signal_block(124, 1))
    assert w.n_samples_on_disk == 125
    w.append(signal_block(125, 300))
    assert w.n_samples_on_disk == 375
    assert path.stat().st_size == header + 3 * w._record_bytes
    # a reader sees the complete records of the still-open file
    r = read_recording(path)
    assert not r.complete
    assert_equal_within_quantisation(r.data, signal_block(0, 375))
    w.close()


def test_clipping_is_counted(tmp_path):
    path = tmp_path / "clip.bdf"
    x = np.zeros((125, 16))
    x[0, 0], x[1, 3], x[2, 5] = 800_000, -1e9, np.inf
    x[3, 0], x[4, 0] = 750_000, -750_000  # exactly at the range: kept
    with make_writer(path) as w:
        w.append(x)
    assert w.n_clipped == 3
    assert w.close().n_clipped == 3
    d = read_recording(path).data
    assert d[0, 0] == pytest.approx(750_000) and d[1, 3] == pytest.approx(-750_000)
    assert d[2, 5] == pytest.approx(750_000)
    assert d[3, 0] == pytest.approx(750_000) and d[4, 0] == pytest.approx(-750_000)
    assert abs(d[5, 0]) <= HALF_STEP


def test_ungrouped_channels_share_bad_gap(tmp_path):
    path = tmp_path / "u.bdf"
    x = np.ones((250, 16))
    x[10:20, 12] = np.nan  # channel 12 is in no group here
    x[30:35, 2] = np.nan
    with make_writer(path, gap_groups={"D1": range(8)}) as w:
        w.append(x)
    s = w.close()
    assert s.n_gap_samples == {"D1": 5, rec.UNGROUPED: 10}
    r = read_recording(path)
    assert r.gaps == {rec.UNGROUPED: [(10, 10)], "D1": [(30, 5)]}
    assert np.isnan(r.data[10:20, 8:]).all() and not np.isnan(r.data[10:20, :8]).any()
    assert np.isnan(r.data[30:35, :8]).all() and not np.isnan(r.data[30:35, 8:]).any()


def test_pathological_dropouts_are_merged_never_lost(tmp_path):
    """Every other sample missing: too many runs for one record's annotation space; the
    closest runs merge, so the reader marks a superset of the missing samples."""
    path = tmp_path / "p.bdf"
    x = np.ones((250, 16))
    x[::2, :8] = np.nan
    x[1::2, 8:] = np.nan
    with make_writer(path) as w:
        w.append(x)
    r = read_recording(path)
    assert np.isnan(r.data[np.isnan(x)]).all()


def test_annotations_carry_over_and_extra_records_at_close(tmp_path):
    path = tmp_path / "a.bdf"
    w = make_writer(path)
    minimum = w.annotation_bytes - rec._MARKER_ROOM
    w.close()
    path.unlink()
    w = make_writer(path, annotation_bytes=minimum)  # room for about 10 markers per record
    texts = [f"cue/R trial {i}" for i in range(60)]
    for i, t in enumerate(texts):
        w.annotate(10 + i, 0, t)
    w.append(signal_block(0, 375))  # 3 records: not enough room for 60 markers
    s = w.close()
    assert s.n_samples == 375 and s.n_records > 3
    assert s.n_padding == (s.n_records - 3) * SPR  # extra records are padding only
    r = read_recording(path)
    assert [t for _, _, t in r.annotations] == texts
    assert [o for o, _, _ in r.annotations] == [pytest.approx((10 + i) / 250) for i in range(60)]
    assert len(r.data) == 375 and r.n_padding == s.n_padding
    assert_equal_within_quantisation(r.data, signal_block(0, 375))


def test_marker_goes_into_the_record_of_its_onset(tmp_path):
    path = tmp_path / "o.bdf"
    w = make_writer(path)
    w.annotate(600, 0, "cue/L")  # a later record's marker does not hold back earlier ones
    w.annotate(10, 0, "cue/R")
    w.append(signal_block(0, 250))
    assert read_recording(path).annotations == [(0.04, 0.0, "cue/R")]  # on disk already
    w.annotate(20, 0, "late")  # its record is on disk: goes into the next one
    w.append(signal_block(250, 125))
    assert [t for _, _, t in read_recording(path).annotations] == ["cue/R", "late"]
    w.append(signal_block(375, 250))
    assert read_recording(path).annotations == [(0.04, 0.0, "cue/R"), (0.08, 0.0, "late"), (2.4, 0.0, "cue/L")]
    w.close()


def test_marker_validation_and_closed_writer(tmp_path):
    w = make_writer(tmp_path / "v.bdf")
    for bad in ("", "a\x14b", "BAD_gap_D1", "BAD_pad", "mi-teleop/gap_groups x"):
        with pytest.raises(ValueError):
            w.annotate(0, 0, bad)
    with pytest.raises(ValueError):
        w.annotate(-1, 0, "cue/R")
    with pytest.raises(ValueError):
        w.append(np.zeros((5, 15)))
    w.annotate(0, 0, "Übung")  # UTF-8 is allowed in EDF+ annotations
    w.close()
    assert w.close() is w.close()  # idempotent
    with pytest.raises(RecordingError, match="closed"):
        w.append(np.zeros((1, 16)))
    assert read_recording(tmp_path / "v.bdf").annotations == [(0.0, 0.0, "Übung")]
    with pytest.raises(RecordingError, match="already exists"):
        make_writer(tmp_path / "v.bdf")
    with pytest.raises(ValueError):
        RecordingWriter(tmp_path / "x.bdf", ["C3", "C3"])
    with pytest.raises(ValueError):
        RecordingWriter(tmp_path / "x.bdf", ["C3"], subject_code="Jane Doe")


# ---------------------------------------------------------------------------- disk full


def test_disk_full_keeps_complete_records(tmp_path, monkeypatch):
    path = tmp_path / "full.bdf"
    w = make_writer(path)
    header, rb = 256 * 18, w._record_bytes
    real_pwrite = os.pwrite
    limit = header + 4 * rb  # the "disk" holds the header and 4 records

    def pwrite(fd, data, offset):
        room = limit - offset
        if room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_pwrite(fd, bytes(data)[:room], offset)  # a short write, then ENOSPC

    w.append(signal_block(0, 300))
    monkeypatch.setattr(os, "pwrite", pwrite)
    limit = header + 4 * rb + rb // 2  # the 5th record only half fits
    with pytest.raises(RecordingError) as info:
        w.append(signal_block(300, 500))
    msg = str(info.value)
    assert msg.startswith(f"the disk holding {path} is full: No space left on device")
    assert "2.0 s" in msg and "500 samples" in msg
    assert path.stat().st_size == header + 4 * rb  # the partial record was cut off
    with pytest.raises(RecordingError):  # later appends fail the same way
        w.append(signal_block(800, 10))
    # readable as is (a crash now would leave exactly this)
    assert_equal_within_quantisation(read_recording(path).data, signal_block(0, 500))
    summary = w.close()  # finalises what is on disk
    monkeypatch.undo()
    assert summary.error and summary.n_samples == 500 and summary.n_records == 4
    r = read_recording(path)
    assert r.complete and r.annotations == []
    assert_equal_within_quantisation(r.data, signal_block(0, 500))
    assert recover(path).changed is False


def test_disk_full_at_open(tmp_path, monkeypatch):
    def pwrite(fd, data, offset):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "pwrite", pwrite)
    with pytest.raises(RecordingError, match="disk holding .* is full: .*header.*No space left.*nothing is recorded"):
        make_writer(tmp_path / "f.bdf")
    assert not (tmp_path / "f.bdf").exists()  # nothing recorded: no file left behind


# ---------------------------------------------------------------------------- recovery


def test_recover_partial_trailing_record_and_idempotence(tmp_path):
    path = tmp_path / "c.bdf"
    w = make_writer(path)
    w.append(signal_block(0, 625))  # 5 records on disk, header count -1
    rb = w._record_bytes
    crashed = path.read_bytes() + b"\x12" * (rb // 3)  # a record cut short by the crash
    os.close(w._fd)  # abandon the writer without closing it (a crash)
    path.write_bytes(crashed)
    r = read_recording(path)  # the reader takes the complete records of a crashed file
    assert not r.complete and len(r.data) == 625
    res = recover(path)
    assert res.changed and res.n_records == 5 and res.header_count_before == -1
    assert res.truncated_bytes == rb // 3 and res.n_samples == 625
    fixed = path.read_bytes()
    assert len(fixed) == 256 * 18 + 5 * rb and fixed[236:244].strip() == b"5"
    res2 = recover(path)
    assert not res2.changed and path.read_bytes() == fixed
    assert res.sha256 == res2.sha256 == rec.file_sha256(path)
    r = read_recording(path)
    assert r.complete
    assert_equal_within_quantisation(r.data, signal_block(0, 625))


def test_recover_leaves_a_complete_file_untouched(tmp_path):
    path = tmp_path / "ok.bdf"
    write_file(path, n=500, markers=())
    before = path.read_bytes()
    mtime = path.stat().st_mtime_ns
    res = recover(path)
    assert not res.changed and res.n_records == 4 and res.truncated_bytes == 0
    assert path.read_bytes() == before and path.stat().st_mtime_ns == mtime


@pytest.mark.parametrize(
    "content, problem",
    [
        (b"EEG 1,EEG 2\n" + b"1.5,2.5\n" * 40, "signature"),
        (b"", "less than"),
        (b"\xffBIOSEMI" + b" " * 100, "less than"),
        (None, "corrupted"),
    ],
)
def test_recover_and_read_reject_non_bdf(tmp_path, content, problem):
    path = tmp_path / "bad.bdf"
    if content is None:  # a real header with a garbled signal count
        write_file(path, n=125)
        b = bytearray(path.read_bytes())
        b[252:256] = b"x7  "
        content = bytes(b)
    path.write_bytes(content)
    for fn in (recover, read_recording):
        with pytest.raises(RecordingError, match=problem) as info:
            fn(path)
        assert str(path) in str(info.value)
    assert path.read_bytes() == content  # nothing was changed
    with pytest.raises(FileNotFoundError):
        recover(tmp_path / "missing.bdf")


# ---------------------------------------------------------------------------- kill -9

CHILD = """
import sys, time
import numpy as np
sys.path.insert(0, {repo!r})
from datetime import datetime, timezone
from drivers.eeg import unicorn
from drivers.eeg.recording import RecordingWriter
{source}
w = RecordingWriter({path!r}, unicorn.CHANNEL_NAMES, gap_groups={groups!r}, subject_code="P07",
                    start_time=datetime(2025, 3, 4, 5, 6, 7, tzinfo=timezone.utc))
n = 0
while True:
    if n <= 300 < n + 10:
        w.annotate(300, 250, "cue/R")
    w.append(signal_block(n, 10))
    n += 10
    print(n, flush=True)
    time.sleep(0.008)
"""


def test_kill_9_during_recording_then_recover(tmp_path):
    import mne  # the external reference reader (a test extra)

    path = tmp_path / "killed.bdf"
    code = CHILD.format(
        repo=str(REPO), source=textwrap.dedent(inspect.getsource(signal_block)), path=str(path), groups=GROUPS
    )
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    reported = 0
    deadline = time.monotonic() + 30
    try:
        while reported < 1600 and time.monotonic() < deadline:
            line = child.stdout.readline()
            if not line:
                break
            reported = int(line)
    finally:
        os.kill(child.pid, signal.SIGKILL)
        rest = child.stdout.read().split()
        child.wait()
    reported = int(rest[-1]) if rest else reported
    assert child.returncode == -signal.SIGKILL
    assert reported >= 1600

    res = recover(path)
    assert res.changed and res.header_count_before == -1
    on_disk = res.n_samples
    assert reported - on_disk <= 250  # at most the last second is missing
    assert on_disk >= (reported // SPR) * SPR  # every record appended before was fsynced
    want = signal_block(0, on_disk)
    r = read_recording(path)
    assert_equal_within_quantisation(r.data, want)
    assert r.annotations == [(1.2, 1.0, "cue/R")] and r.gaps["D1"] == [(480, 70)]

    raw = mne.io.read_raw(path, preload=True, verbose="error")
    assert raw.ch_names == list(unicorn.CHANNEL_NAMES) and raw.n_times == on_disk
    ok = ~np.isnan(want)
    assert np.abs(raw.get_data().T - np.nan_to_num(want) * 1e-6)[ok].max() <= HALF_STEP * 1e-6 * (1 + 1e-6)
    descs = list(raw.annotations.description)
    assert "cue/R" in descs and descs.count("BAD_gap_D1") == 2
    before = path.read_bytes()
    assert not recover(path).changed and path.read_bytes() == before


def test_reading_is_fast(tmp_path, monkeypatch):
    """Ten minutes of 16-channel data decode in well under a second (vectorised 24-bit)."""
    path = tmp_path / "long.bdf"
    n = 250 * 600  # 10 minutes
    monkeypatch.setattr(os, "fsync", lambda fd: None)  # only the reading is timed here
    with make_writer(path) as w:
        w.append(np.tile(signal_block(0, 1250), (n // 1250, 1)))
    t = time.process_time()  # CPU time: a loaded machine stretches the wall clock, not the work
    r = read_recording(path)
    assert time.process_time() - t < 1.0
    assert r.data.shape == (n, 16)
