"""Import labelled EDF/EDF+/BDF recordings into the app's montage, rate and cue vocabulary.

What it does, in order:

1. Checks the fixed header (so a truncated or non-EDF file fails with a message naming it;
   MNE alone silently reads the complete records of a truncated file).
2. Reads the file with MNE (``read_raw_edf`` / ``read_raw_bdf``, chosen by the header's first
   byte, not by the extension).
3. Picks the 16 montage channels (:data:`drivers.eeg.unicorn.CHANNEL_NAMES`, in that order)
   *by name*: case-insensitive, dots and spaces stripped (PhysioNet's ``C3..``, ``Fc3.``), an
   ``EEG`` prefix and a reference suffix such as ``-REF``/``-LE``/``-A1`` dropped
   (``EEG C3-REF``). A montage channel the file lacks is an :class:`EdfImportError` that names
   it and lists what the file has.
4. Converts to float64 µV (MNE already applied the file's physical dimension) and resamples to
   250 Hz with :func:`scipy.signal.resample_poly` (160 -> 250 Hz is up 25 / down 16; the
   polyphase filter's own anti-alias design; ``padtype="line"`` so DC offsets do not ring at
   the ends).
5. Translates the file's events through ``event_map`` (event text -> class ``R``/``L``/``K``/``N``)
   into the app's markers: ``cue/<class>`` at the onset and ``cue/end`` at onset + duration
   (a zero-duration event ends at the next event or at the end of the file). Events not in the
   map are dropped and counted in :attr:`ImportedRun.notes`, as are mapped texts the file lacks.
   A map that gives no cue at all is an :class:`EdfImportError` naming the map and the events
   the file has (nothing to train on, so nothing is imported).

No filtering besides the resampler's anti-alias filter: the app's causal high-pass
(:func:`drivers.eeg.filters.highpass`) is applied by whoever uses the data, exactly as live.

The PhysioNet EEG Motor Movement/Imagery dataset (eegmmidb) is supported by
:func:`eegmmidb_event_map` (its T0/T1/T2 codes per run) and :func:`eegmmidb_runs` (its folder
layout ``<folder>/S001/S001R04.edf``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np
from scipy import signal

from drivers.eeg.unicorn import CHANNEL_NAMES, SFREQ
from protocols.markers import CLASSES, CUE_END, CUE_PREFIX, cue_marker

__all__ = [
    "EdfImportError",
    "ImportedRun",
    "read_labelled_edf",
    "normalise_channel_name",
    "eegmmidb_event_map",
    "eegmmidb_runs",
    "eegmmidb_describe",
    "EEGMMIDB_IMAGERY_RUNS",
]


class EdfImportError(ValueError):
    """The file cannot be imported: unreadable, truncated, missing montage channels, or no cue
    in it through the event map."""


@dataclass
class ImportedRun:
    data: np.ndarray  #: float64 (n_samples, n_channels) µV at :attr:`sfreq`, montage order
    annotations: list[tuple[float, float, str]]  #: (onset_s, duration_s, text): cue/X and cue/end
    source: Path
    source_sfreq: float
    source_channels: list[str]  #: every channel label of the file, as written there
    sfreq: float = SFREQ
    channel_names: list[str] = field(default_factory=lambda: list(CHANNEL_NAMES))
    notes: list[str] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return len(self.data) / self.sfreq

    def cues(self) -> list[tuple[float, float, str]]:
        """``(onset_s, duration_s, class)`` of every cue (``cue/end`` markers left out)."""
        out = []
        for onset, dur, text in self.annotations:
            if text.startswith(CUE_PREFIX) and text != CUE_END:
                out.append((onset, dur, text[len(CUE_PREFIX) :]))
        return out


# ----------------------------------------------------------------------------- channel names

_REF_SUFFIX = re.compile(r"-(REF|LE|RE|AR|AVG|AV|CAR|A1|A2|M1|M2|A1A2|M1M2|LINKED)$", re.IGNORECASE)
_EEG_PREFIX = re.compile(r"^EEG[\s_:-]*", re.IGNORECASE)


def normalise_channel_name(label: str) -> str:
    """Comparable form of a channel label: ``"C3.."``, ``"EEG C3-REF"``, ``"c3"`` -> ``"C3"``."""
    name = label.strip()
    name = _EEG_PREFIX.sub("", name) if len(name) > 3 else name
    name = _REF_SUFFIX.sub("", name.strip())
    name = name.replace(".", "").replace(" ", "")
    return name.upper()


def _match_channels(labels: Sequence[str], wanted: Sequence[str], path: Path) -> list[int]:
    by_norm: dict[str, list[int]] = {}
    for i, lab in enumerate(labels):
        by_norm.setdefault(normalise_channel_name(lab), []).append(i)
    picks, missing, ambiguous = [], [], []
    for name in wanted:
        hits = by_norm.get(normalise_channel_name(name), [])
        if not hits:
            missing.append(name)
        elif len(hits) > 1:
            ambiguous.append(f"{name} ({', '.join(repr(labels[i]) for i in hits)})")
        else:
            picks.append(hits[0])
    if missing or ambiguous:
        problems = []
        if missing:
            problems.append(f"missing montage channel(s) {', '.join(missing)}")
        if ambiguous:
            problems.append(f"ambiguous channel(s) {'; '.join(ambiguous)}")
        raise EdfImportError(
            f"{path}: {' and '.join(problems)}; the montage needs {', '.join(wanted)}; "
            f"the file has {len(labels)} channel(s): {', '.join(labels)}"
        )
    return picks


# ----------------------------------------------------------------------------- header check


def _check_header(path: Path) -> str:
    """Return ``"edf"`` or ``"bdf"``; raise :class:`EdfImportError` for a non-EDF or truncated file."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            fixed = fh.read(256)
            if len(fixed) < 256:
                raise EdfImportError(f"{path}: not an EDF/BDF file (only {size} bytes; the fixed header alone is 256)")
            if fixed[:8] == b"\xffBIOSEMI":
                kind, bytes_per_sample = "bdf", 3
            elif fixed[:8] == b"0       ":
                kind, bytes_per_sample = "edf", 2
            else:
                raise EdfImportError(f"{path}: not an EDF/BDF file (version field {fixed[:8]!r})")
            try:
                header_bytes = int(fixed[184:192].decode("ascii").strip())
                n_records = int(fixed[236:244].decode("ascii").strip())
                n_signals = int(fixed[252:256].decode("ascii").strip())
            except ValueError as exc:
                raise EdfImportError(f"{path}: corrupt EDF/BDF header ({exc})") from None
            if n_signals <= 0 or header_bytes != 256 * (n_signals + 1):
                raise EdfImportError(
                    f"{path}: corrupt EDF/BDF header ({n_signals} signals but {header_bytes} header bytes)"
                )
            rest = fh.read(256 * n_signals)
        if len(rest) < 256 * n_signals:
            raise EdfImportError(f"{path}: truncated EDF/BDF header ({size} bytes, header needs {header_bytes})")
        off = 216 * n_signals  # samples-per-record fields follow label..prefiltering (216 bytes/signal)
        try:
            spr = [int(rest[off + 8 * i : off + 8 * i + 8].decode("ascii").strip()) for i in range(n_signals)]
        except ValueError as exc:
            raise EdfImportError(f"{path}: corrupt EDF/BDF header (samples per record: {exc})") from None
    except OSError as exc:
        raise EdfImportError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    record_bytes = sum(spr) * bytes_per_sample
    if n_records >= 0 and record_bytes > 0:
        have = (size - header_bytes) // record_bytes
        if have < n_records:
            raise EdfImportError(
                f"{path}: truncated {kind.upper()} file: the header declares {n_records} data records, "
                f"the file holds {have} ({size} bytes, {header_bytes + n_records * record_bytes} expected)"
            )
    return kind


# ----------------------------------------------------------------------------- import


def _resample(x: np.ndarray, sfreq_in: float, sfreq_out: float, notes: list[str]) -> np.ndarray:
    if abs(sfreq_in - sfreq_out) < 1e-9:
        return x
    ratio = Fraction(sfreq_out / sfreq_in).limit_denominator(1000)
    if abs(float(ratio) * sfreq_in - sfreq_out) > 1e-6 * sfreq_out:
        notes.append(
            f"resampled {sfreq_in:g} -> {sfreq_out:g} Hz by the nearest ratio {ratio} "
            f"({float(ratio) * sfreq_in:.4f} Hz)"
        )
    else:
        notes.append(f"resampled {sfreq_in:g} -> {sfreq_out:g} Hz (up {ratio.numerator}, down {ratio.denominator})")
    return signal.resample_poly(x, ratio.numerator, ratio.denominator, axis=0, padtype="line")


def _cue_text(value: str, key: str) -> str:
    v = value.strip()
    if v.startswith(CUE_PREFIX):
        v = v[len(CUE_PREFIX) :]
    if v not in CLASSES:
        raise ValueError(f"event_map[{key!r}] = {value!r}: not one of the classes {', '.join(CLASSES)}")
    return cue_marker(v)


def read_labelled_edf(
    path: str | Path,
    event_map: Mapping[str, str],
    channel_names: Sequence[str] = CHANNEL_NAMES,
    sfreq: float = SFREQ,
    *,
    describe: str | None = None,
) -> ImportedRun:
    """Read an EDF/EDF+/BDF file into the montage at ``sfreq`` with cue markers.

    ``event_map`` maps the file's annotation texts (e.g. ``"T1"``) to classes (``"L"``, or
    ``"cue/L"``). ``describe`` names the run in notes (e.g. ``"run 6 (both fists / feet)"``).
    """
    import mne  # heavy; only needed here

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    cue_of = {str(k): _cue_text(v, str(k)) for k, v in event_map.items()}
    kind = _check_header(path)
    reader = mne.io.read_raw_bdf if kind == "bdf" else mne.io.read_raw_edf
    try:
        raw = reader(path, preload=True, verbose="error")
    except Exception as exc:  # MNE raises ValueError, RuntimeError, struct errors... on bad files
        raise EdfImportError(f"{path}: cannot read as {kind.upper()} ({type(exc).__name__}: {exc})") from None

    notes: list[str] = []
    labels = list(raw.ch_names)
    picks = _match_channels(labels, channel_names, path)
    src_sfreq = float(raw.info["sfreq"])
    x = raw.get_data(picks=picks).T * 1e6  # V -> µV, (n_samples, n_channels)
    x = np.ascontiguousarray(_resample(x, src_sfreq, float(sfreq), notes), dtype=np.float64)
    n_src = raw.n_times
    duration = len(x) / sfreq

    # events: onsets relative to the first sample
    ann = raw.annotations
    t0 = raw.first_time if ann.orig_time is not None else 0.0
    events = sorted(
        (float(o) - t0, float(d), str(t).strip()) for o, d, t in zip(ann.onset, ann.duration, ann.description)
    )
    annotations: list[tuple[float, float, str]] = []
    unmapped: dict[str, int] = {}
    name = describe or path.name
    for k, (onset, dur, text) in enumerate(events):
        if text not in cue_of:
            unmapped[text] = unmapped.get(text, 0) + 1
            continue
        if onset < 0 or onset >= n_src / src_sfreq:
            notes.append(f"{text} at {onset:.3f} s lies outside the recording: dropped")
            continue
        if dur <= 0:
            nxt = [e[0] for e in events[k + 1 :] if e[0] > onset]
            dur = (nxt[0] if nxt else duration) - onset
        end = onset + dur
        if end > duration:
            end, dur = duration, duration - onset
        annotations.append((onset, dur, cue_of[text]))
        annotations.append((end, 0.0, CUE_END))
    annotations.sort(key=lambda a: (a[0], a[2] != CUE_END))  # an end before a cue at the same time
    if not annotations:
        raise EdfImportError(_no_cues(path, event_map, events))
    for text, n in sorted(unmapped.items()):
        notes.append(f"{text} of {name} not mapped: {n} event(s) ignored")
    present = {t for _o, _d, t in events}
    for key in cue_of:
        if key not in present:
            notes.append(f"{key} (mapped to {cue_of[key][len(CUE_PREFIX) :]}) does not occur in {name}")
    return ImportedRun(
        data=x,
        annotations=annotations,
        source=path,
        source_sfreq=src_sfreq,
        source_channels=labels,
        sfreq=float(sfreq),
        channel_names=list(channel_names),
        notes=notes,
    )


def _no_cues(path: Path, event_map: Mapping[str, str], events: list[tuple[float, float, str]]) -> str:
    mapping = ",".join(f"{k}={str(v).strip().removeprefix(CUE_PREFIX)}" for k, v in event_map.items())
    counts: dict[str, int] = {}
    for _o, _d, text in events:
        counts[text] = counts.get(text, 0) + 1
    if not counts:
        has = "the file has no events (annotations) at all"
    else:
        shown = sorted(counts.items())[:30]
        has = (
            "the file's events are "
            + ", ".join(f"{t!r} ({n}x)" for t, n in shown)
            + (f" and {len(counts) - 30} more" if len(counts) > 30 else "")
        )
        if any(t in event_map for t in counts):
            has += " (the mapped ones all lie outside the recording)"
    return f"{path}: the event mapping {mapping} gives no cue in this file; {has}"


# ----------------------------------------------------------------------------- eegmmidb

#: imagery runs of eegmmidb -> what T1 / T2 mean there
EEGMMIDB_IMAGERY_RUNS = {
    4: ("left fist", "right fist"),
    8: ("left fist", "right fist"),
    12: ("left fist", "right fist"),
    6: ("both fists", "both feet"),
    10: ("both fists", "both feet"),
    14: ("both fists", "both feet"),
}
_EEGMMIDB_TASK = {
    1: "baseline, eyes open",
    2: "baseline, eyes closed",
    3: "executed left/right fist",
    7: "executed left/right fist",
    11: "executed left/right fist",
    5: "executed both fists/feet",
    9: "executed both fists/feet",
    13: "executed both fists/feet",
}


def eegmmidb_event_map(run: int) -> dict[str, str] | None:
    """The paper's classes in eegmmidb run ``run``; None for runs without imagined hand/feet cues.

    Runs 4, 8, 12 (imagined left / right fist): T0 = N, T1 = L, T2 = R.
    Runs 6, 10, 14 (imagined both fists / both feet): T0 = N, T2 = K (T1, both fists, is no
    class of the paper and stays unmapped).
    """
    if run in (4, 8, 12):
        return {"T0": "N", "T1": "L", "T2": "R"}
    if run in (6, 10, 14):
        return {"T0": "N", "T2": "K"}
    return None


def eegmmidb_describe(run: int) -> str:
    if run in EEGMMIDB_IMAGERY_RUNS:
        t1, t2 = EEGMMIDB_IMAGERY_RUNS[run]
        return f"run {run} (imagined {t1} / {t2})"
    return f"run {run} ({_EEGMMIDB_TASK.get(run, 'unknown task')})"


_RUN_FILE = re.compile(r"^S(\d{3})R(\d{2})\.(edf|bdf)$", re.IGNORECASE)


def eegmmidb_runs(folder: str | Path, subject: str | int) -> dict[int, Path]:
    """``{run number: path}`` of one subject in an eegmmidb-layout folder (``<folder>/S001/S001R04.edf``).

    ``subject`` is ``"S001"``, ``"s1"``, ``"1"`` or ``1``. Raises FileNotFoundError naming
    the folder when the subject has no folder or no run files.
    """
    folder = Path(folder)
    s = str(subject).strip().upper().lstrip("S")
    if not s.isdigit():
        raise ValueError(f"subject {subject!r}: expected e.g. S001 or 1")
    code = f"S{int(s):03d}"
    sub = folder / code
    if not sub.is_dir():
        cands = [p for p in folder.iterdir() if p.is_dir() and p.name.upper() == code] if folder.is_dir() else []
        if not cands:
            raise FileNotFoundError(f"{sub}: no such subject folder (expected <folder>/{code}/{code}Ryy.edf)")
        sub = cands[0]
    runs: dict[int, Path] = {}
    for p in sorted(sub.iterdir()):
        m = _RUN_FILE.match(p.name)
        if m and m.group(1) == code[1:] and p.is_file():
            runs[int(m.group(2))] = p
    if not runs:
        raise FileNotFoundError(f"{sub}: no run files named {code}Ryy.edf")
    return dict(sorted(runs.items()))
