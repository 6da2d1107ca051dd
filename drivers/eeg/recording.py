"""The recording file: one BDF+ file that is valid while it is being written.

Why BDF+ (24 bit): the Unicorn digitises +-750 mV at 24 bit (0.089 uV per step) and its
EEG channels carry DC offsets of tens of mV, so a 16-bit EDF would clip or lose resolution.
BDF+ is read by MNE (``mne.io.read_raw``), EDFbrowser, EEGLAB and most other tools.

Layout
------
* Header written at open with the number of data records ``-1`` ("unknown", allowed by the
  EDF+ spec) and fsynced. ``close()`` (or :func:`recover` after a crash) writes the real count.
* Patient field per the EDF+ anonymised convention: ``<code> X X X`` (pseudonymous
  participant code; never a name or birthday). Recording field:
  ``Startdate dd-MMM-yyyy X X mi-teleop``. The start time is UTC, whole seconds (the
  fraction of a second of ``start_time`` is dropped, so that every record's time-keeping
  TAL is an exact multiple of the record duration).
* Signals: one per EEG channel (label = channel name, physical dimension ``uV``, physical
  range ``-physical_range_uv .. +physical_range_uv``, digital range -8388608 .. 8388607),
  then one ``BDF Annotations`` signal of :attr:`RecordingWriter.annotation_bytes` bytes per
  record for the TALs.
* Data records of ``record_duration`` seconds (0.5 s = 125 samples at 250 Hz). Each record
  is written, then fsynced, as soon as its last sample is appended: what is on disk is never
  more than one record behind.

Annotations (onsets in seconds from the file start, as EDF+ requires)
--------------------------------------------------------------------
* every record's first TAL is the time-keeping TAL ``+<record start>\\x14\\x14\\x00``;
* record 0 holds ``mi-teleop/gap_groups D1=C3,Cz,...;D2=C5,...`` (onset 0, no duration)
  when gap groups are given: the channel names of each gap group, so the file alone says
  which channels a ``BAD_gap_<group>`` annotation blanks out;
* ``BAD_gap_<group>``: a run of samples where the group's channels are missing (NaN in
  any channel of the group). Channels that form no group share ``BAD_gap``. A gap is
  annotated in the very record that holds its samples (a run crossing a record boundary is
  split there; :func:`read_recording` merges the pieces), so a crash never leaves an
  unannotated gap. The samples themselves are stored as digital 0;
* ``BAD_pad``: samples that are not data (the padding of the last partial record, and the
  records that ``close()`` may add to hold markers that did not fit, see below);
* markers from :meth:`RecordingWriter.annotate` (e.g. ``cue/R``), each in the record that
  contains its onset, or, when that record is already on disk, in the next record written.

Annotation capacity: gap and padding TALs of a record go first; if even they do not fit
(pathological: dozens of separate dropouts within 0.5 s), the closest runs of a group are
merged until they do, which marks a few real samples as missing, never the other way round.
Markers use the space left in FIFO order; a marker that does not fit waits for the next
record, and ``close()`` writes extra records (all samples digital 0, annotated ``BAD_pad``
over the whole record) until every queued marker is on disk: no marker is ever lost.

Write failures (a full disk, an I/O error): a failed write or fsync cuts the record it was
writing (its bytes may or may not have reached the disk), so the file ends on the last record
that was fsynced; the writer stops (later appends raise :class:`RecordingError`) and ``close()``
still writes the header's record count, so the file opens in MNE as it is. The message names
the cause (``the disk holding <path> is full: ...``) and what is safely on disk. If even the
count cannot be written (or the fsync at close fails), the header keeps ``-1`` and
:func:`recover` repairs it later; readers take the complete records meanwhile.

Values are quantised to the 24-bit grid (error <= half a step, 0.045 uV at +-750 mV); values
beyond the physical range are clipped and counted (:attr:`RecordingWriter.n_clipped`).
"""

from __future__ import annotations

import errno
import hashlib
import logging
import os
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from . import unicorn

log = logging.getLogger(__name__)

DIGITAL_MIN = -8388608
DIGITAL_MAX = 8388607
ANNOTATION_LABEL = "BDF Annotations"
GAP_PREFIX = "BAD_gap"
PAD_TEXT = "BAD_pad"
GROUPS_PREFIX = "mi-teleop/gap_groups "
#: key of :attr:`RecordingSummary.n_gap_samples` for the channels that form no gap group
UNGROUPED = ""
EEG_TRANSDUCER = "AgCl electrode"
EQUIPMENT = "mi-teleop"

_VERSION = b"\xffBIOSEMI"
_SUBTYPE = "BDF+C"
_N_RECORDS_OFFSET = 236
_MONTHS = ("JAN", "FEB", "MAR", "APR", "MAY", "JUN", "JUL", "AUG", "SEP", "OCT", "NOV", "DEC")
_INTERNAL_PREFIXES = (GAP_PREFIX, PAD_TEXT, GROUPS_PREFIX.strip())
#: room for onset/duration numbers when sizing the annotation signal (enough for 11 days)
_NUM_CHARS = 14
_TK_MAX = 1 + _NUM_CHARS + 3  # "+<onset>\x14\x14\x00"
_MARKER_ROOM = 256


class RecordingError(Exception):
    """A recording file could not be written, read or recovered (the message says why and
    what is on disk)."""


@dataclass(frozen=True)
class RecordingSummary:
    path: Path
    n_samples: int  #: real samples, without padding
    n_records: int
    duration: float  #: seconds of real samples
    sha256: str
    n_gap_samples: dict[str, int]  #: per gap group (``UNGROUPED`` for channels in no group)
    n_clipped: int  #: values clipped to the physical range
    n_padding: int = 0  #: samples of padding (digital 0, annotated ``BAD_pad``)
    error: str | None = None  #: set when a write failed before close (see RecordingError)


@dataclass(frozen=True)
class RecoveryResult:
    path: Path
    n_records: int
    n_samples: int  #: samples in the complete records (padding, if any, included)
    duration: float
    changed: bool  #: False: the file was complete and was not touched
    header_count_before: int  #: the record count the header had (-1: unknown)
    truncated_bytes: int  #: bytes of a partial trailing record that were cut off
    sha256: str = ""  #: digest of the file after recovery


@dataclass
class Recording:
    path: Path
    data: np.ndarray  #: float64 (n_samples, n_channels) in uV, NaN in gaps, padding removed
    sfreq: float
    channel_names: list[str]
    annotations: list[tuple[float, float, str]]  #: (onset_s, duration_s, text), markers only
    start_time: datetime | None
    n_padding: int
    gap_groups: dict[str, list[str]]  #: group -> channel names (from the file)
    gaps: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    """group (``UNGROUPED`` for ``BAD_gap``) -> merged (start_sample, n_samples) spans"""
    n_records: int = 0
    complete: bool = True  #: False: the header count was unknown or wrong (a crashed file)


# ----------------------------------------------------------------------------- helpers


def _fmt_num(x: float) -> str:
    """Shortest decimal that reads back as ``x`` (never an exponent)."""
    return np.format_float_positional(float(x), trim="-")


def _tal(onset_s: float, duration_s: float, text: str) -> bytes:
    head = "+" + _fmt_num(onset_s)
    if duration_s > 0:
        head += "\x15" + _fmt_num(duration_s)
    return (head + "\x14" + text + "\x14\x00").encode("utf-8")


def _field(text: str, width: int, what: str) -> bytes:
    raw = text.encode("ascii")
    if len(raw) > width:
        raise ValueError(f"{what} {text!r} does not fit the {width}-character BDF header field")
    return raw.ljust(width, b" ")


def _check_ascii_token(text: str, what: str, forbidden: str = "") -> None:
    if not text or not all(32 < ord(c) < 127 for c in text) or any(c in forbidden for c in text):
        raise ValueError(
            f"{what} {text!r} must be non-empty printable ASCII without spaces"
            + (f" or any of {forbidden!r}" if forbidden else "")
        )


def _runs(mask: np.ndarray) -> list[list[int]]:
    """[start, end) of each run of True in a 1-D bool array."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return [[int(s), int(e)] for s, e in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))]


def _encode24(dig: np.ndarray) -> bytes:
    """int32 array -> little-endian 3-byte two's complement, in C order."""
    return np.ascontiguousarray(dig, dtype="<i4").view(np.uint8).reshape(-1, 4)[:, :3].tobytes()


def _decode24(raw: np.ndarray) -> np.ndarray:
    """uint8 array (..., 3) -> int32 (...)."""
    raw = raw.astype(np.int32)
    x = raw[..., 0] | (raw[..., 1] << 8) | (raw[..., 2] << 16)
    return (x ^ 0x800000) - 0x800000


def disk_full(exc: BaseException) -> bool:
    """True for an OSError that means the disk (or the user's quota) is full, on POSIX and on
    Windows (ERROR_HANDLE_DISK_FULL 39, ERROR_DISK_FULL 112)."""
    codes = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)}
    return isinstance(exc, OSError) and (exc.errno in codes or getattr(exc, "winerror", None) in (39, 112))


def describe_write_error(path: Path, exc: OSError) -> str:
    """``the disk holding <path> is full: <reason>`` or ``cannot write recording <path>: <reason>``."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    if disk_full(exc):
        return f"the disk holding {path} is full: {reason}"
    return f"cannot write recording {path}: {reason}"


#: Windows opens files in text mode unless told otherwise (POSIX has no such flag)
_O_BINARY = getattr(os, "O_BINARY", 0)
_seek_lock = threading.Lock()


def _pwrite(fd: int, data, offset: int) -> int:
    """``os.pwrite`` where the OS has it (POSIX); elsewhere (Windows) a seek and a write under a lock."""
    if hasattr(os, "pwrite"):
        return os.pwrite(fd, data, offset)
    with _seek_lock:  # pragma: no cover - Windows
        os.lseek(fd, offset, os.SEEK_SET)
        return os.write(fd, data)


def _pread(fd: int, n: int, offset: int) -> bytes:
    if hasattr(os, "pread"):
        return os.pread(fd, n, offset)
    with _seek_lock:  # pragma: no cover - Windows
        os.lseek(fd, offset, os.SEEK_SET)
        return os.read(fd, n)


def _write_all(fd: int, data: bytes, offset: int) -> None:
    view = memoryview(data)
    while view:
        n = _pwrite(fd, view, offset)
        if n <= 0:  # pragma: no cover - pwrite raises on errors
            raise OSError(f"pwrite wrote {n} bytes")
        view = view[n:]
        offset += n


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 hex digest of a file (as in :attr:`RecordingSummary.sha256`)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ----------------------------------------------------------------------------- header


@dataclass
class _Header:
    header_bytes: int
    n_records: int
    record_duration: float
    labels: list[str]
    units: list[str]
    phys_min: np.ndarray
    phys_max: np.ndarray
    dig_min: np.ndarray
    dig_max: np.ndarray
    n_samps: np.ndarray
    start_time: datetime | None

    @property
    def record_bytes(self) -> int:
        return int(self.n_samps.sum()) * 3

    @property
    def annotation_index(self) -> list[int]:
        return [i for i, lab in enumerate(self.labels) if lab == ANNOTATION_LABEL]


def _parse_header(fd: int, path: Path) -> _Header:
    def bad(problem: str) -> RecordingError:
        return RecordingError(f"{path} is not a readable BDF recording: {problem}")

    head = _pread(fd, 256, 0)
    if len(head) < 256:
        raise bad(f"the file has {len(head)} bytes, less than a BDF header's 256")
    if head[:8] != _VERSION:
        raise bad("it does not start with the BDF signature (0xFF 'BIOSEMI')")
    try:
        text = head[8:].decode("ascii")
        header_bytes = int(text[176:184])
        n_records = int(text[228:236])
        record_duration = float(text[236:244])
        ns = int(text[244:248])
    except (UnicodeDecodeError, ValueError) as exc:
        raise bad(f"corrupted general header ({exc})") from None
    if not 1 <= ns <= 4096 or header_bytes != 256 * (ns + 1):
        raise bad(f"corrupted header: {ns} signals but a header of {header_bytes} bytes")
    if not record_duration > 0:
        raise bad(f"corrupted header: record duration {record_duration}")
    sig = _pread(fd, 256 * ns, 256)
    if len(sig) < 256 * ns:
        raise bad("the signal header is cut short")
    try:
        sig_text = sig.decode("ascii")
    except UnicodeDecodeError:
        raise bad("the signal header is not ASCII") from None

    widths = [16, 80, 8, 8, 8, 8, 8, 80, 8, 32]
    starts = np.concatenate(([0], np.cumsum(widths)))

    def fields(k: int) -> list[str]:
        return [
            sig_text[starts[k] * ns + i * widths[k] : starts[k] * ns + (i + 1) * widths[k]].strip() for i in range(ns)
        ]

    labels = fields(0)
    units = fields(2)
    try:
        pmin, pmax, dmin, dmax = (np.array([float(v) for v in fields(k)]) for k in (3, 4, 5, 6))
        n_samps = np.array([int(v) for v in fields(8)])
    except ValueError as exc:
        raise bad(f"corrupted signal header ({exc})") from None
    if (n_samps <= 0).any() or (dmax <= dmin).any():
        raise bad("corrupted signal header (samples per record or digital range)")

    start = None
    try:
        day, month, yy = text[160:168].split(".")
        hour, minute, second = (int(v) for v in text[168:176].split("."))
        rec = text[80:160].split()
        if len(rec) >= 2 and rec[0] == "Startdate":  # EDF+: the 4-digit year is here
            year = datetime.strptime(rec[1], "%d-%b-%Y").year
        else:
            year = int(yy) + (2000 if int(yy) < 85 else 1900)
        start = datetime(year, int(month), int(day), hour, minute, second, tzinfo=UTC)
    except ValueError:
        pass
    return _Header(header_bytes, n_records, record_duration, labels, units, pmin, pmax, dmin, dmax, n_samps, start)


# ----------------------------------------------------------------------------- writer


def _checked_channel_names(channel_names: Sequence[str]) -> list[str]:
    """The channel names as a list; ValueError names the first that a BDF+ header cannot hold."""
    names = list(channel_names)
    if not names:
        raise ValueError("a recording needs at least one channel")
    for name in names:
        if not name or name != name.strip() or not all(32 <= ord(c) < 127 for c in name):
            raise ValueError(f"channel name {name!r} must be printable ASCII without outer spaces")
        if len(name) > 16 or name == ANNOTATION_LABEL or any(c in ",;=" for c in name):
            raise ValueError(f"channel name {name!r}: at most 16 characters, none of ',;='")
    if len(set(names)) != len(names):
        raise ValueError(f"channel names must be unique: {names}")
    return names


def _utc_whole_seconds(start: datetime) -> datetime:
    """A timezone-aware start time in UTC without its fraction of a second."""
    if start.tzinfo is None:
        raise ValueError("start_time must be timezone-aware (UTC)")
    return start.astimezone(UTC).replace(microsecond=0)


class RecordingWriter:
    """Writes a BDF+ recording incrementally; the file is valid after every record.

    Thread-safe: ``append`` (acquisition thread) and ``annotate`` (marker thread) may be
    called from different threads. Refuses to overwrite an existing file.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        channel_names: Sequence[str],
        sfreq: float = unicorn.SFREQ,
        record_duration: float = 0.5,
        gap_groups: Mapping[str, Sequence[int | str]] | None = None,
        subject_code: str = "X",
        start_time: datetime | None = None,
        physical_range_uv: float = unicorn.INPUT_RANGE_UV,
        annotation_bytes: int | None = None,
    ):
        # every argument is checked before the file is created (a bad one leaves no file)
        self.path = Path(path)
        self.channel_names = _checked_channel_names(channel_names)
        self._n_ch = len(self.channel_names)
        self._set_timing(sfreq, record_duration)
        _check_ascii_token(subject_code, "subject code")
        self.subject_code = subject_code
        self.start_time = _utc_whole_seconds(start_time or datetime.now(UTC))
        self._set_physical_range(physical_range_uv)
        self._set_gap_groups(gap_groups or {})
        self._set_annotation_bytes(annotation_bytes)
        self._record_bytes = self._n_ch * self.samples_per_record * 3 + self.annotation_bytes
        self._header = self._build_header()
        self._header_bytes = len(self._header)
        self._init_state()
        self._create_file()

    # -- construction ---------------------------------------------------------
    def _set_timing(self, sfreq: float, record_duration: float) -> None:
        spr = sfreq * record_duration
        if sfreq <= 0 or record_duration <= 0 or abs(spr - round(spr)) > 1e-9:
            raise ValueError(
                f"sfreq * record_duration must be a whole number of samples; got {sfreq} * {record_duration}"
            )
        self.sfreq = float(sfreq)
        self.record_duration = float(record_duration)
        self.samples_per_record = int(round(spr))

    def _set_physical_range(self, physical_range_uv: float) -> None:
        if not physical_range_uv > 0:
            raise ValueError(f"physical_range_uv must be positive; got {physical_range_uv}")
        self.physical_range_uv = float(physical_range_uv)
        self._pmin, self._pmax = -self.physical_range_uv, self.physical_range_uv
        self._gain = (self._pmax - self._pmin) / (DIGITAL_MAX - DIGITAL_MIN)

    def _set_gap_groups(self, gap_groups: Mapping[str, Sequence[int | str]]) -> None:
        """Gap groups (name -> channel indices), the gap kinds annotated (one per group, plus
        ``BAD_gap`` for the channels in none) and record 0's TAL that names the members."""
        self.gap_groups: dict[str, list[int]] = {}
        used: set[int] = set()
        for gname, members in gap_groups.items():
            _check_ascii_token(gname, "gap group name", ",;=")
            idx = []
            for m in members:
                i = self.channel_names.index(m) if isinstance(m, str) else int(m)
                if not 0 <= i < self._n_ch:
                    raise ValueError(f"gap group {gname!r}: channel index {i} out of range")
                if i in used:
                    raise ValueError(f"channel {self.channel_names[i]!r} is in two gap groups")
                used.add(i)
                idx.append(i)
            if not idx:
                raise ValueError(f"gap group {gname!r} is empty")
            self.gap_groups[gname] = idx
        ungrouped = [i for i in range(self._n_ch) if i not in used]
        self._kinds: list[tuple[str, str, np.ndarray]] = [
            (g, f"{GAP_PREFIX}_{g}", np.array(ix)) for g, ix in self.gap_groups.items()
        ]
        if ungrouped:
            self._kinds.append((UNGROUPED, GAP_PREFIX, np.array(ungrouped)))
        self._mapping_tal = b""
        if self.gap_groups:
            text = GROUPS_PREFIX + ";".join(
                f"{g}=" + ",".join(self.channel_names[i] for i in ix) for g, ix in self.gap_groups.items()
            )
            self._mapping_tal = _tal(0, 0, text)

    def _set_annotation_bytes(self, annotation_bytes: int | None) -> None:
        """Annotation capacity: time keeping + mapping + one TAL per gap kind and padding + markers."""
        self._tal_max = {t: 4 + 2 * _NUM_CHARS + len(t) for _, t, _ in self._kinds}
        self._tal_max[PAD_TEXT] = 4 + 2 * _NUM_CHARS + len(PAD_TEXT)
        minimum = _TK_MAX + len(self._mapping_tal) + sum(self._tal_max.values())
        if annotation_bytes is None:
            annotation_bytes = minimum + _MARKER_ROOM
        elif annotation_bytes < minimum:
            raise ValueError(f"annotation_bytes must be at least {minimum} for this montage")
        self.annotation_bytes = -(-int(annotation_bytes) // 3) * 3

    def _init_state(self) -> None:
        """The writer's running state: the record being filled, counts, queued markers."""
        self._buf = np.empty((self.samples_per_record, self._n_ch))
        self._nbuf = 0
        self._n_appended = 0
        self._records = 0
        self._n_padding = 0
        self._pending: list[tuple[int, bytes]] = []  # (target record, TAL)
        self._gap_counts = {g: 0 for g, _, _ in self._kinds}
        self._n_clipped = 0
        self._error: str | None = None
        self._summary: RecordingSummary | None = None
        self._lock = threading.RLock()

    def _create_file(self) -> None:
        """Create the file (never over an existing one) and write and fsync the header; a
        failure leaves no file behind."""
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _O_BINARY, 0o644)
        except FileExistsError:
            raise RecordingError(f"recording {self.path} already exists; refusing to overwrite it") from None
        except OSError as exc:
            raise RecordingError(f"cannot create recording {self.path}: {exc.strerror}") from exc
        try:
            _write_all(self._fd, self._header, 0)
            os.fsync(self._fd)
        except OSError as exc:
            try:
                os.close(self._fd)
                self.path.unlink()  # it holds nothing: leave no file behind
            except OSError:  # pragma: no cover - best effort
                pass
            if disk_full(exc):
                msg = (
                    f"the disk holding {self.path} is full: cannot write the header of the recording "
                    f"({exc.strerror or exc}); nothing is recorded"
                )
            else:
                msg = f"cannot write the header of recording {self.path}: {exc.strerror or exc}; nothing is recorded"
            raise RecordingError(msg) from exc

    # -- header ---------------------------------------------------------------
    def _build_header(self) -> bytes:
        ns = self._n_ch + 1
        st = self.start_time
        yy = f"{st.year % 100:02d}" if 1985 <= st.year <= 2084 else "yy"
        general = (
            _VERSION
            + _field(f"{self.subject_code} X X X", 80, "patient field")
            + _field(f"Startdate {st.day:02d}-{_MONTHS[st.month - 1]}-{st.year} X X {EQUIPMENT}", 80, "recording field")
            + _field(f"{st.day:02d}.{st.month:02d}.{yy}", 8, "start date")
            + _field(f"{st.hour:02d}.{st.minute:02d}.{st.second:02d}", 8, "start time")
            + _field(str(256 * (ns + 1)), 8, "header size")
            + _field(_SUBTYPE, 44, "reserved")
            + _field("-1", 8, "number of records")
            + _field(_fmt_num(self.record_duration), 8, "record duration")
            + _field(str(ns), 4, "number of signals")
        )
        eeg = self.channel_names
        pmin, pmax = _fmt_num(self._pmin), _fmt_num(self._pmax)
        cols = [
            ([*eeg, ANNOTATION_LABEL], 16, "label"),
            ([EEG_TRANSDUCER] * self._n_ch + [""], 80, "transducer"),
            (["uV"] * self._n_ch + [""], 8, "physical dimension"),
            ([pmin] * self._n_ch + ["-1"], 8, "physical minimum"),
            ([pmax] * self._n_ch + ["1"], 8, "physical maximum"),
            ([str(DIGITAL_MIN)] * ns, 8, "digital minimum"),
            ([str(DIGITAL_MAX)] * ns, 8, "digital maximum"),
            ([""] * ns, 80, "prefiltering"),
            ([str(self.samples_per_record)] * self._n_ch + [str(self.annotation_bytes // 3)], 8, "samples per record"),
            ([""] * ns, 32, "reserved"),
        ]
        signal = b"".join(_field(v, w, what) for values, w, what in cols for v in values)
        return general + signal

    # -- properties -------------------------------------------------------------
    @property
    def n_clipped(self) -> int:
        """Values beyond the physical range that were clipped to it (all channels)."""
        return self._n_clipped

    @property
    def n_samples_on_disk(self) -> int:
        """Real samples (no padding) in complete, fsynced records."""
        return self._records * self.samples_per_record - self._n_padding

    @property
    def n_appended(self) -> int:
        return self._n_appended

    @property
    def n_records(self) -> int:
        return self._records

    @property
    def closed(self) -> bool:
        return self._summary is not None

    @property
    def summary(self) -> RecordingSummary | None:
        """What ``close()`` returned (or would have, when it raised); None while open."""
        return self._summary

    # -- public API -------------------------------------------------------------
    def append(self, data: np.ndarray) -> None:
        """Append ``(n, n_channels)`` samples in uV; NaN marks missing samples."""
        data = np.asarray(data, dtype=np.float64)
        if data.ndim == 1 and data.shape[0] == self._n_ch:
            data = data[None, :]
        if data.ndim != 2 or data.shape[1] != self._n_ch:
            raise ValueError(f"append needs (n, {self._n_ch}) samples; got shape {data.shape}")
        spr = self.samples_per_record
        with self._lock:
            self._check_open()
            i, n = 0, len(data)
            while i < n:
                if self._nbuf == 0 and n - i >= spr:
                    self._write_record(data[i : i + spr], spr)
                    i += spr
                    self._n_appended += spr
                    continue
                take = min(spr - self._nbuf, n - i)
                self._buf[self._nbuf : self._nbuf + take] = data[i : i + take]
                self._nbuf += take
                self._n_appended += take
                i += take
                if self._nbuf == spr:
                    self._nbuf = 0
                    self._write_record(self._buf, spr)

    def annotate(self, onset_sample: int, duration_samples: int, text: str) -> None:
        """Queue a marker (e.g. ``cue/R``) at a sample index; it is written with the record
        that contains its onset, or the next record when that one is already on disk."""
        onset_sample, duration_samples = int(onset_sample), int(duration_samples)
        if onset_sample < 0 or duration_samples < 0:
            raise ValueError(f"annotation {text!r}: onset and duration must be >= 0")
        if not text or any(c in text for c in "\x00\x14\x15"):
            raise ValueError(f"annotation text {text!r} must be non-empty, without NUL/0x14/0x15")
        if text.startswith(_INTERNAL_PREFIXES):
            raise ValueError(f"annotation text {text!r} uses a prefix reserved for the recorder")
        tal = _tal(onset_sample / self.sfreq, duration_samples / self.sfreq, text)
        room = self.annotation_bytes - _TK_MAX - self._tal_max[PAD_TEXT]
        if len(tal) > room:
            raise ValueError(f"annotation {text!r} is too long ({len(tal)} bytes; at most {room})")
        with self._lock:
            self._check_open()
            self._pending.append((onset_sample // self.samples_per_record, tal))

    def close(self) -> RecordingSummary:
        """Write the last partial record (padded, ``BAD_pad``) and any queued markers, set the
        record count, fsync. Idempotent. After a failed write, finalise what is on disk."""
        with self._lock:
            if self._summary is not None:
                return self._summary
            raise_exc: RecordingError | None = None
            if self._error is None:
                try:
                    if self._nbuf or self._pending:
                        self._write_record(self._buf, self._nbuf, force=True)
                    while self._pending:
                        self._write_record(self._buf, 0, force=True)
                except RecordingError as exc:
                    raise_exc = exc
            if raise_exc is None and self._error is None:
                try:
                    _write_all(self._fd, f"{self._records:<8d}".encode(), _N_RECORDS_OFFSET)
                    os.fsync(self._fd)
                except OSError as exc:
                    raise_exc = self._fail(exc, when="header")
            elif self._error is not None:
                # after a failed record: the file keeps its complete records; give it their count
                try:
                    _write_all(self._fd, f"{self._records:<8d}".encode(), _N_RECORDS_OFFSET)
                    os.fsync(self._fd)
                except OSError as exc:
                    self._error += (
                        f"; the record count in the header could not be written either "
                        f"({exc.strerror or exc}): the next start repairs it"
                    )
                    log.error("%s: header count not written: %s", self.path, exc)
            try:
                os.close(self._fd)
            except OSError as exc:  # e.g. ENOSPC reported at close by a network filesystem
                if self._error is None:
                    raise_exc = self._fail(exc, when="close")
            self._summary = RecordingSummary(
                path=self.path,
                n_samples=self.n_samples_on_disk,
                n_records=self._records,
                duration=self.n_samples_on_disk / self.sfreq,
                sha256=file_sha256(self.path),
                n_gap_samples=dict(self._gap_counts),
                n_clipped=self._n_clipped,
                n_padding=self._n_padding,
                error=self._error,
            )
            if raise_exc is not None:
                raise raise_exc
            return self._summary

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals --------------------------------------------------------------
    def _check_open(self) -> None:
        if self._summary is not None:
            raise RecordingError(f"recording {self.path} is closed")
        if self._error is not None:
            raise RecordingError(self._error)

    def _fail(self, exc: OSError, when: str = "record") -> RecordingError:
        """Stop writing after a failed write/fsync: cut the record it was writing (the file ends
        on the last fsynced record) and keep the message. ``when``: ``"record"`` (a data record),
        ``"header"`` (the record count written at close: every record is on disk, the header may
        still say -1) or ``"close"`` (closing the file reported an error)."""
        good = self._header_bytes + self._records * self._record_bytes
        try:
            os.ftruncate(self._fd, good)  # drop a partly written (or un-fsynced) record
        except OSError:
            pass
        secs = self.n_samples_on_disk / self.sfreq
        on_disk = f"{secs:.1f} s ({self.n_samples_on_disk} samples, {self._records} records)"
        if when == "header":
            self._error = (
                f"{describe_write_error(self.path, exc)}: the record count in the header could not be "
                f"written; all {on_disk} are safely on disk and readable, and the next start repairs the header"
            )
        elif when == "close":
            self._error = (
                f"{describe_write_error(self.path, exc)}: closing the file failed; {on_disk} were written "
                f"and fsynced and are readable, and the next start checks the file"
            )
        else:
            self._error = (
                f"{describe_write_error(self.path, exc)}. {on_disk} are safely on disk and readable; "
                f"later samples are lost"
            )
        log.error(self._error)
        return RecordingError(self._error)

    def _quantise(self, block: np.ndarray) -> tuple[np.ndarray, int]:
        with np.errstate(invalid="ignore"):
            clipped = int(np.count_nonzero((block < self._pmin) | (block > self._pmax)))
        x = np.nan_to_num(block, nan=0.0, posinf=self._pmax, neginf=self._pmin)
        dig = np.rint((np.clip(x, self._pmin, self._pmax) - self._pmin) / self._gain + DIGITAL_MIN)
        dig = np.clip(dig, DIGITAL_MIN, DIGITAL_MAX).astype(np.int32)
        dig[np.isnan(block)] = 0
        return dig, clipped

    def _fit_runs(self, runs: dict[str, list[list[int]]], budget: int, start: int) -> list[bytes]:
        """TALs for the runs of one record; merge the closest runs of a kind until they fit."""

        def tals() -> list[bytes]:
            return [
                _tal((start + s) / self.sfreq, (e - s) / self.sfreq, text) for text, rs in runs.items() for s, e in rs
            ]

        out = tals()
        while sum(map(len, out)) > budget:
            best = None
            for text, rs in runs.items():
                for j in range(len(rs) - 1):
                    sep = rs[j + 1][0] - rs[j][1]
                    if best is None or sep < best[0]:
                        best = (sep, text, j)
            if best is None:  # pragma: no cover - the capacity is sized so this cannot happen
                raise RecordingError(f"recording {self.path}: gap annotations do not fit a record")
            _, text, j = best
            rs = runs[text]
            rs[j : j + 2] = [[rs[j][0], rs[j + 1][1]]]
            out = tals()
        return out

    def _write_record(self, block: np.ndarray, n_real: int, force: bool = False) -> None:
        spr, k = self.samples_per_record, self._records
        start = k * spr
        dig = np.zeros((spr, self._n_ch), dtype=np.int32)
        clipped = 0
        runs: dict[str, list[list[int]]] = {}
        if n_real:
            real = block[:n_real]
            dig[:n_real], clipped = self._quantise(real)
            nan = np.isnan(real)
            if nan.any():
                for _, text, idx in self._kinds:
                    r = _runs(nan[:, idx].any(axis=1))
                    if r:
                        runs[text] = r
        if n_real < spr:
            runs[PAD_TEXT] = [[n_real, spr]]

        tk = f"+{_fmt_num(start / self.sfreq)}\x14\x14\x00".encode()
        head = tk + (self._mapping_tal if k == 0 else b"")
        gap_tals = self._fit_runs(runs, self.annotation_bytes - len(head), start)
        ann = bytearray(head + b"".join(gap_tals))
        keep, full = [], False  # markers of later records wait; the rest go in FIFO order
        for item in self._pending:
            target, tal = item
            if (target > k and not force) or full or len(ann) + len(tal) > self.annotation_bytes:
                full = full or target <= k or force
                keep.append(item)
            else:
                ann += tal
        ann += b"\x00" * (self.annotation_bytes - len(ann))

        payload = _encode24(dig.T) + bytes(ann)
        offset = self._header_bytes + k * self._record_bytes
        try:
            _write_all(self._fd, payload, offset)
            os.fsync(self._fd)
        except OSError as exc:
            raise self._fail(exc) from exc
        self._records += 1
        self._n_padding += spr - n_real
        if clipped and not self._n_clipped:
            log.warning(
                "%s: values beyond +-%g uV are clipped (first at sample %d); see n_clipped",
                self.path,
                self.physical_range_uv,
                start,
            )
        self._n_clipped += clipped
        self._pending = keep
        for g, text, _ in self._kinds:
            self._gap_counts[g] += sum(e - s for s, e in runs.get(text, ()))


# ----------------------------------------------------------------------------- recovery


def _open(path: Path, flags: int) -> int:
    """Open a recording; a missing file stays FileNotFoundError, other failures name the file."""
    try:
        return os.open(path, flags | _O_BINARY)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise RecordingError(f"cannot open recording {path}: {exc.strerror}") from exc


def recover(path: str | os.PathLike) -> RecoveryResult:
    """Make a file left by a crash complete: cut a partial trailing record and write the real
    record count into the header, then fsync. Idempotent; a complete file is not touched.
    Raises RecordingError for a file that is not a BDF recording (FileNotFoundError if missing)."""
    path = Path(path)
    fd = _open(path, os.O_RDWR)
    try:
        hdr = _parse_header(fd, path)
        size = os.fstat(fd).st_size
        rb = hdr.record_bytes
        n_complete = (size - hdr.header_bytes) // rb
        if n_complete < 0:
            raise RecordingError(f"{path}: the file is shorter than its header")
        spr = int(hdr.n_samps[0])
        sfreq = spr / hdr.record_duration
        good = hdr.header_bytes + n_complete * rb
        if hdr.n_records == n_complete and size == good:
            changed = False
        else:
            try:
                os.ftruncate(fd, good)
                _write_all(fd, f"{n_complete:<8d}".encode(), _N_RECORDS_OFFSET)
                os.fsync(fd)
            except OSError as exc:
                raise RecordingError(f"cannot repair recording {path}: {exc.strerror}") from exc
            changed = True
        return RecoveryResult(
            path=path,
            n_records=n_complete,
            n_samples=n_complete * spr,
            duration=n_complete * spr / sfreq,
            changed=changed,
            header_count_before=hdr.n_records,
            truncated_bytes=size - good,
            sha256=file_sha256(path),
        )
    finally:
        os.close(fd)


# ----------------------------------------------------------------------------- reader

_UNIT_TO_UV = {"uV": 1.0, "\u00b5V": 1.0, "\u03bcV": 1.0, "mV": 1e3, "V": 1e6, "nV": 1e-3}


def _parse_tals(raw: bytes) -> list[tuple[float, float, str]]:
    out = []
    for piece in raw.split(b"\x00"):
        if not piece or not piece.endswith(b"\x14"):
            continue
        parts = piece.split(b"\x14")
        texts = [t.decode("utf-8", "replace") for t in parts[1:-1] if t]
        if not texts:  # time-keeping TAL
            continue
        head = parts[0].split(b"\x15")
        try:
            onset = float(head[0])
            duration = float(head[1]) if len(head) > 1 and head[1] else 0.0
        except ValueError:
            continue
        out.extend((onset, duration, t) for t in texts)
    return out


def _merge_spans(spans: list[tuple[int, int]]) -> list[tuple[int, int]]:
    merged: list[list[int]] = []
    for s, n in sorted(spans):
        if merged and s <= merged[-1][0] + merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], s + n - merged[-1][0])
        else:
            merged.append([s, n])
    return [(s, n) for s, n in merged]


def read_recording(path: str | os.PathLike) -> Recording:
    """Read a recording (finished, or left by a crash: then its complete records).
    Raises RecordingError for a file that is not a BDF recording (FileNotFoundError if missing)."""
    path = Path(path)
    fd = _open(path, os.O_RDONLY)
    try:
        hdr = _parse_header(fd, path)
        size = os.fstat(fd).st_size
    finally:
        os.close(fd)
    rb = hdr.record_bytes
    n_file = max((size - hdr.header_bytes) // rb, 0)
    n_rec = n_file if hdr.n_records < 0 else min(hdr.n_records, n_file)
    complete = hdr.n_records == n_file and size == hdr.header_bytes + n_file * rb
    eeg_idx, spr = _eeg_signals(hdr, path)
    sfreq = spr / hdr.record_duration
    names = [hdr.labels[i] for i in eeg_idx]
    data, tals = _read_records(path, hdr, n_rec, eeg_idx, spr)
    groups = _gap_groups_of(tals)
    gaps, pads, markers = _sort_annotations(tals, sfreq)
    _blank_gaps(data, gaps, groups, names)
    data, n_pad = _cut_padding(data, pads)
    return Recording(
        path=path,
        data=data,
        sfreq=sfreq,
        channel_names=names,
        annotations=markers,
        start_time=hdr.start_time,
        n_padding=n_pad,
        gap_groups=groups,
        gaps=gaps,
        n_records=n_rec,
        complete=complete,
    )


def _eeg_signals(hdr: _Header, path: Path) -> tuple[list[int], int]:
    """The indices of the data signals (all but the annotation signals) and their samples per record."""
    ann_idx = hdr.annotation_index
    eeg_idx = [i for i in range(len(hdr.labels)) if i not in ann_idx]
    spr_set = {int(hdr.n_samps[i]) for i in eeg_idx}
    if len(spr_set) > 1:
        raise RecordingError(f"{path}: channels with different sampling rates are not supported")
    return eeg_idx, (spr_set.pop() if spr_set else 0)


def _read_records(
    path: Path, hdr: _Header, n_rec: int, eeg_idx: list[int], spr: int
) -> tuple[np.ndarray, list[tuple[float, float, str]]]:
    """The first ``n_rec`` records: the data signals in uV ``(n_rec * spr, channels)`` and the TALs."""
    rb = hdr.record_bytes
    ann_idx = hdr.annotation_index
    raw = np.fromfile(path, dtype=np.uint8, count=n_rec * rb, offset=hdr.header_bytes)
    raw = raw.reshape(n_rec, rb)
    offsets = np.concatenate(([0], np.cumsum(hdr.n_samps * 3)))
    data = np.empty((n_rec * spr, len(eeg_idx)))
    for j, i in enumerate(eeg_idx):
        dig = _decode24(raw[:, offsets[i] : offsets[i + 1]].reshape(n_rec, spr, 3)).reshape(-1)
        gain = (hdr.phys_max[i] - hdr.phys_min[i]) / (hdr.dig_max[i] - hdr.dig_min[i])
        scale = _UNIT_TO_UV.get(hdr.units[i], 1.0)
        data[:, j] = ((dig - hdr.dig_min[i]) * gain + hdr.phys_min[i]) * scale
    tal_bytes = (
        np.concatenate([raw[:, offsets[i] : offsets[i + 1]] for i in ann_idx], axis=1).tobytes() if ann_idx else b""
    )
    return data, _parse_tals(tal_bytes)


def _gap_groups_of(tals: list[tuple[float, float, str]]) -> dict[str, list[str]]:
    """The gap groups named by record 0's ``mi-teleop/gap_groups`` TAL (group -> channel names)."""
    groups: dict[str, list[str]] = {}
    for _, _, text in tals:
        if text.startswith(GROUPS_PREFIX):
            for item in text[len(GROUPS_PREFIX) :].split(";"):
                g, _, members = item.partition("=")
                groups[g] = [m for m in members.split(",") if m]
            break
    return groups


def _sort_annotations(tals: list[tuple[float, float, str]], sfreq: float):
    """Split the TALs into gaps (group -> merged (start, n) sample spans), padding spans
    (start, n) and the markers (onset s, duration s, text), sorted by onset."""
    spans: dict[str, list[tuple[int, int]]] = {}
    pads: list[tuple[int, int]] = []
    markers = []
    for onset, duration, text in tals:
        s, n = int(round(onset * sfreq)), int(round(duration * sfreq))
        if text == PAD_TEXT:
            pads.append((s, n))
        elif text == GAP_PREFIX:
            spans.setdefault(UNGROUPED, []).append((s, n))
        elif text.startswith(GAP_PREFIX + "_"):
            spans.setdefault(text[len(GAP_PREFIX) + 1 :], []).append((s, n))
        elif not text.startswith(GROUPS_PREFIX):
            markers.append((onset, duration, text))
    gaps = {g: _merge_spans(v) for g, v in spans.items()}
    markers.sort(key=lambda a: a[0])
    return gaps, pads, markers


def _blank_gaps(
    data: np.ndarray, gaps: dict[str, list[tuple[int, int]]], groups: dict[str, list[str]], names: list[str]
) -> None:
    """Set the samples of each gap to NaN in its group's channels (in place)."""
    grouped = {m for ms in groups.values() for m in ms}
    ungrouped = [j for j, n in enumerate(names) if n not in grouped]
    for g, sp in gaps.items():
        if g == UNGROUPED:
            cols = ungrouped
        elif g in groups:
            cols = [names.index(m) for m in groups[g] if m in names]
        else:  # a group the file does not describe: blank every channel
            cols = list(range(len(names)))
        for s, n in sp:
            data[s : s + n, cols] = np.nan


def _cut_padding(data: np.ndarray, pads: list[tuple[int, int]]) -> tuple[np.ndarray, int]:
    """Drop the trailing padding; padding inside the data (not written by RecordingWriter)
    becomes NaN. Returns the data and the number of samples dropped."""
    n_total = len(data)
    n_pad = 0
    pad_spans = _merge_spans(pads)
    if pad_spans and sum(pad_spans[-1]) >= n_total:
        n_pad = n_total - min(pad_spans.pop()[0], n_total)
    for s, n in pad_spans:
        data[s : s + n] = np.nan
    return data[: n_total - n_pad], n_pad
