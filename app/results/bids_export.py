"""``mi-teleop export-bids``: the study as a BIDS-EEG dataset (through MNE-BIDS).

Layout of the dataset::

    README  dataset_description.json  participants.tsv/.json
    sub-<code>/sub-<code>_sessions.tsv/.json
    sub-<code>/ses-day<N>/sub-<code>_ses-day<N>_scans.tsv/.json
    sub-<code>/ses-day<N>/eeg/sub-<code>_ses-day<N>_task-<task>_run-<NN>_eeg.bdf (+ _eeg.json,
        _channels.tsv, _events.tsv/.json) and the session's _space-CapTrak_electrodes.tsv/coordsystem.json

* one subject per participant (``sub-`` + the pseudonymous code without its non-alphanumerics:
  ``SUB-012`` -> ``sub-SUB012``), one BIDS session per study day (``ses-day0``, ``ses-day1``; two
  app sessions of one day share it), one task per phase (``practice``, ``calibration``,
  ``validation``, ``robotcontrol``), runs numbered per task in study order (``run-01`` ...);
* only runs whose status is ``complete``; the others (incomplete or bad attempts, the runs of a
  session still running, missing or changed files) are left out and the report says why;
* the data file is the app's own BDF+ recording copied byte for byte (MNE-BIDS copies a BIDS-ready
  BDF instead of converting it), so the 24-bit samples round-trip exactly and the copy has the
  sha256 the database stored;
* ``events.tsv``: every cue from the database's marker rows (``trial_type`` right_hand, left_hand,
  feet, no_movement with ``value`` 1-4, onset and duration from cue start to cue end, 7 s in the
  paper's protocol), ``run_start``/``run_end``, and the dropouts (``BAD_gap_D1``/``BAD_gap_D2``: the
  samples of headset 1 or 2 are missing there and stored as 0; ``BAD_pad``: padding, not data);
* ``channels.tsv``: ``status`` good/bad and ``status_description`` from the signal check made at
  the run's start (bad = any verdict but good: gaps, flat, out_of_range, line_noise);
* electrode positions: MNE's standard 10-20 template (``standard_1020``, called ``colin27_1020``
  since MNE 1.13), not measured positions.

Nothing in the data folder is changed, and nothing is made there: the database is read
read-only (no writer lock, so an export also runs while a study goes on, and on a read-only copy;
one of an older schema from a migrated copy in a temporary folder), and the dataset is written
to a temporary folder beside ``--out`` that takes its place only when it is complete.
No Qt here; the command line (its options, messages and exit codes) is in :mod:`app.cli.results_cmds`.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import re
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from app import __version__
from app.paths import DB_NAME, stored_path
from app.storage import queries
from app.storage.db import Database
from app.storage.readonly import open_current
from drivers.eeg.recording import RecordingError, file_sha256, read_recording

#: phase kind (runs.phase_kind) -> BIDS task label
TASKS = {"practice": "practice", "calibration": "calibration", "validation": "validation", "robot": "robotcontrol"}
TASK_DESCRIPTIONS = {
    "practice": "Practice run before the recorded runs: the participant performs real and imagined movements as cued.",
    "calibration": "Calibration (training-data) run: cued motor imagery, 7 s per cue, N followed by one "
    "of R, L, K; the robot moves as cued (the shown label is sent to it).",
    "validation": "Validation run: cued motor imagery like calibration, held out to evaluate the decoder.",
    "robotcontrol": "Robot-control run: cued motor imagery; the decoded class (one decision per second "
    "over the last 7 s) steers the Unitree Go1, whose camera the participant watches.",
}
_WATCH = (
    "Watch the robot's camera view on the monitor and keep your eyes on the crosshair; imagine the movement "
    "its arrow shows for as long as it is shown (plain crosshair: no movement)."
)
TASK_INSTRUCTIONS = {
    "practice": "Perform, then imagine, the cued movements: right hand, left hand, kicking, none. " + _WATCH,
    "calibration": _WATCH,
    "validation": _WATCH,
    "robotcontrol": _WATCH + " The robot now follows the decoded class.",
}
#: cue class -> events.tsv trial_type
CUE_NAMES = {"R": "right_hand", "L": "left_hand", "K": "feet", "N": "no_movement"}
CUE_LEVELS = {
    "right_hand": "cue R: imagine moving the right hand (fingers or arm); robot yaw turn",
    "left_hand": "cue L: imagine moving the left hand; robot yaw turn the other way",
    "feet": "cue K: imagine kicking (feet); robot walks forward",
    "no_movement": "cue N: no movement imagined; robot stands still",
}
EVENT_ID = {"right_hand": 1, "left_hand": 2, "feet": 3, "no_movement": 4, "run_start": 10, "run_end": 11}
RUN_MARKERS = {"run/start": "run_start", "run/end": "run_end"}
BAD_PAD = "BAD_pad"
#: verdicts of a signal check (drivers.eeg.quality.VERDICTS) and what they mean in channels.tsv
VERDICT_TEXT = {
    "good": "within +-50 uV",
    "gaps": "samples missing",
    "flat": "flat line (electrode or channel dead)",
    "out_of_range": "beyond +-50 uV",
    "line_noise": "mains noise dominates",
}
#: session states in which the app is in the middle of the day (a run, its countdown, a rest...)
LIVE_STATES = ("signal_check", "get_ready", "running", "rest", "training")
GENERATOR = "mi-teleop"


class ExportError(RuntimeError):
    """The export cannot be done (the message says why); nothing was written."""


class UsageError(ExportError):
    """Arguments that cannot work (exit 2)."""


@dataclass
class ExportedRun:
    run_id: int
    session_id: int
    participant: str
    day_index: int
    phase_kind: str
    subject: str
    session: str
    task: str
    run: int
    bids_file: Path  #: the data file, in the output folder
    source: Path  #: the recording in the data folder
    n_samples: int
    n_cues: int
    bad_channels: list[str]


@dataclass
class LeftOut:
    run_id: int
    session_id: int
    participant: str
    day_index: int
    phase_kind: str
    status: str
    reason: str
    problem: bool  #: False: an expected leftover (an incomplete or bad attempt, redone later)

    @property
    def label(self) -> str:
        return f"{self.participant} day {self.day_index} {self.phase_kind} (run id {self.run_id})"


@dataclass
class ExportReport:
    out_dir: Path
    subjects: list[str] = field(default_factory=list)
    sessions: list[str] = field(default_factory=list)  #: "sub-P01/ses-day0"
    runs: list[ExportedRun] = field(default_factory=list)
    left_out: list[LeftOut] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  #: session-level problems (e.g. still running)
    written: bool = False

    @property
    def ok(self) -> bool:
        return self.written and not self.problems and not any(x.problem for x in self.left_out)

    def summary(self) -> str:
        lines = []
        if self.written:
            lines.append(
                f"export-bids: {len(self.subjects)} subject(s), {len(self.sessions)} session(s), "
                f"{len(self.runs)} run(s) written to {self.out_dir}"
            )
            for s in self.sessions:
                n = sum(1 for r in self.runs if f"sub-{r.subject}/ses-{r.session}" == s)
                lines.append(f"  {s}: {n} run(s)")
        else:
            lines.append(f"export-bids: nothing written ({self.out_dir} was not created or changed)")
        for p in self.problems:
            lines.append(f"  problem: {p}")
        if self.left_out:
            lines.append(f"  left out {len(self.left_out)} run(s):")
            for x in self.left_out:
                lines.append(f"    {x.label}: {x.reason}")
        return "\n".join(lines)


# ----------------------------------------------------------------------------- helpers


def subject_label(code: str) -> str:
    """The BIDS subject label of a participant code: its letters and digits."""
    label = re.sub(r"[^A-Za-z0-9]", "", code)
    if not label:
        raise ExportError(f"participant code {code!r} has no letters or digits for a BIDS subject label")
    return label


def _inside(a: Path, b: Path) -> bool:
    """``a`` is ``b`` or inside it (both resolved)."""
    a, b = a.resolve(), b.resolve()
    return a == b or b in a.parents


def _read_db(db_path: Path, tmp: Path) -> Database:
    """The database, read-only (:func:`app.storage.readonly.open_readonly`: no lock, no migration,
    no file made in the data folder). One of an older schema is read from a migrated copy in
    ``tmp`` instead (outside the data folder), so an old study can be exported as it is
    (:func:`app.storage.readonly.open_current`)."""
    if not db_path.is_file():
        raise UsageError(f"no mi-teleop database at {db_path} (is --data-dir the app's data folder?)")
    return open_current(db_path, tmp, "export it")


def _quality(db: Database, recording_id: int) -> dict[str, dict]:
    """channel -> row of the signal check done at the run's start (the first check linked to
    the recording)."""
    rows = queries.quality_checks(db, recording_id)
    if not rows:
        return {}
    first = rows[0]["checked_at"]
    return {r["channel"]: r for r in rows if r["checked_at"] == first}


def _channel_status(names: list[str], checks: dict[str, dict]) -> tuple[list[str], list[str]]:
    status, desc = [], []
    for ch in names:
        q = checks.get(ch)
        if q is None:
            status.append("good")
            desc.append("no signal check of this electrode stored for the run's start")
            continue
        verdict = q["verdict"] or "n/a"
        bad = verdict != "good"
        text = f"signal check at run start: {verdict}"
        if verdict in VERDICT_TEXT:
            text += f" ({VERDICT_TEXT[verdict]})"
        nums = [f"{k} {q[c]:.1f} uV" for k, c in (("peak", "peak_uv"), ("rms", "rms_uv")) if q[c] is not None]
        if nums:
            text += "; " + ", ".join(nums)
        if bad and q.get("accepted"):
            text += "; the researcher started the run anyway"
        status.append("bad" if bad else "good")
        desc.append(text)
    return status, desc


def _annotations(markers: list[tuple[int, str]], rec, sfreq: float):
    """(onsets_s, durations_s, descriptions, n_cues): cues, run start/end, gaps and padding."""
    from decoder.windows import cues_from_annotations

    n_samples = len(rec.data)
    marker_ann = [(s / sfreq, 0.0, v) for s, v in markers]
    cues = cues_from_annotations(marker_ann, sfreq, n_samples)
    items = [(c.start, c.stop - c.start, CUE_NAMES[c.cls]) for c in cues]
    items += [(s, 0, RUN_MARKERS[v]) for s, v in markers if v in RUN_MARKERS]
    for group, spans in rec.gaps.items():
        name = "BAD_gap" + (f"_{group}" if group else "")
        items += [(s, n, name) for s, n in spans]
    if rec.n_padding:
        items.append((n_samples, rec.n_padding, BAD_PAD))
    items.sort(key=lambda it: (it[0], it[2]))
    return ([s / sfreq for s, _, _ in items], [n / sfreq for _, n, _ in items], [d for _, _, d in items], len(cues))


def _montage():
    import mne

    name = "colin27_1020" if "colin27_1020" in mne.channels.get_builtin_montages() else "standard_1020"
    return mne.channels.make_standard_montage(name)


def _read_tsv(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f, delimiter="\t"))
    return rows[0], rows[1:]


def _write_tsv(path: Path, header: list[str], rows: list[list]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, delimiter="\t", lineterminator="\n")
        w.writerow(header)
        w.writerows([["n/a" if v is None or v == "" else v for v in r] for r in rows])


def _write_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=4, ensure_ascii=False) + "\n", encoding="utf-8")


def _update_json(path: Path, **entries) -> None:
    obj = json.loads(path.read_text(encoding="utf-8"))
    obj.update(entries)
    _write_json(path, obj)


def _is_our_dataset(folder: Path) -> bool:
    try:
        desc = json.loads((folder / "dataset_description.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return any(isinstance(g, dict) and g.get("Name") == GENERATOR for g in desc.get("GeneratedBy", []))


# ----------------------------------------------------------------------------- export


def export_bids(data_dir, out_dir, participant: str | None = None, overwrite: bool = False) -> ExportReport:
    """Write the study of ``data_dir`` (its database and recordings) as a BIDS-EEG dataset in
    ``out_dir``; ``participant``: only this participant (code, or ``sub-`` label).

    Raises :class:`UsageError` for arguments that cannot work (no database, an output folder
    inside the data folder or one that is not empty without ``overwrite``, an unknown participant),
    :class:`~app.storage.db.SchemaTooNewError` / :class:`~app.storage.db.DatabaseError` for a database
    it cannot read; nothing is written then. Runs that cannot be exported are listed in the
    report's ``left_out``; when no run can be, nothing is written (``report.written`` False)."""
    data_dir, out_dir = Path(data_dir).expanduser(), Path(out_dir).expanduser()
    if not data_dir.is_dir():
        raise UsageError(f"data folder {data_dir} does not exist")
    if _inside(out_dir, data_dir):
        raise UsageError(f"the output folder {out_dir} is inside the data folder {data_dir}; choose one outside it")
    if _inside(data_dir, out_dir):
        raise UsageError(f"the data folder {data_dir} is inside the output folder {out_dir}; choose another one")
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        if not overwrite:
            raise UsageError(f"{out_dir} exists and is not empty; pass --overwrite to replace an earlier export")
        if not _is_our_dataset(out_dir):
            raise UsageError(
                f"{out_dir} is not empty and is not a dataset exported by mi-teleop; "
                "it is not replaced, choose another folder"
            )
    missing = [m for m in ("mne", "mne_bids") if importlib.util.find_spec(m) is None]
    if missing:
        raise ExportError(
            f"export-bids needs MNE and MNE-BIDS ({', '.join(missing)} not installed); install "
            "them with pip install 'mi-teleop[bids]'"
        )

    report = ExportReport(out_dir=out_dir)
    with tempfile.TemporaryDirectory(prefix="mi-teleop-export-") as tmp:
        db = _read_db(data_dir / DB_NAME, Path(tmp))
        try:
            with db.snapshot():  # one consistent read, even while a study writes
                plan = _plan(db, data_dir, participant, report)
                if not plan:
                    if not report.problems:
                        report.problems.append("no complete run to export")
                    return report
                out_dir.parent.mkdir(parents=True, exist_ok=True)
                stage = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=out_dir.parent))
                try:
                    _write(db, data_dir, stage, plan, report)
                    if out_dir.exists():
                        shutil.rmtree(out_dir) if out_dir.is_dir() else out_dir.unlink()
                    os.replace(stage, out_dir)
                except BaseException:
                    shutil.rmtree(stage, ignore_errors=True)
                    raise
        finally:
            db.close()
    report.written = True
    for r in report.runs:
        r.bids_file = out_dir / r.bids_file.relative_to(stage)
    return report


@dataclass
class _Planned:
    row: dict  #: the run row joined with its session and recording
    subject: str
    session: str
    task: str
    run: int
    path: Path


def _plan(db: Database, data_dir: Path, participant: str | None, report: ExportReport) -> list[_Planned]:
    sessions = queries.sessions_by_day(db)
    codes = sorted({s["participant"] for s in sessions} | {p["code"] for p in db.participants()})
    if participant is not None:
        want = participant.strip()
        want = want[4:] if want.lower().startswith("sub-") else want
        match = [c for c in codes if c == want] or [c for c in codes if subject_label(c).lower() == want.lower()]
        if not match:
            raise UsageError(
                f"participant {participant!r} is not in the database"
                + (f" (it has {', '.join(codes)})" if codes else " (it has no participants)")
            )
        codes = match[:1]
    labels: dict[str, str] = {}
    for c in codes:
        lab = subject_label(c)
        other = next((k for k, v in labels.items() if v.lower() == lab.lower()), None)
        if other is not None:
            raise ExportError(
                f"participant codes {other!r} and {c!r} give the same BIDS subject label "
                f"sub-{lab}; export them one at a time with --participant"
            )
        labels[c] = lab

    plan: list[_Planned] = []
    counters: dict[tuple[str, str, str], int] = {}
    for s in sessions:
        if s["participant"] not in labels:
            continue
        runs = queries.runs_with_recordings(db, s["id"])
        live = s["status"] == "open" and (s["state"] or "") in LIVE_STATES
        if live and runs:
            report.problems.append(
                f"session {s['id']} ({s['participant']} day {s['day_index']}, protocol {s['protocol']}) is still "
                f"running in the app (state {s['state']}): its runs were left out; finish or end the day in the "
                "app, then export again"
            )
        for r in runs:
            r["_session"] = s

            def leave(reason: str, problem: bool, r=r, s=s) -> None:
                report.left_out.append(
                    LeftOut(
                        r["id"],
                        s["id"],
                        s["participant"],
                        s["day_index"],
                        r["phase_kind"],
                        r["status"],
                        reason,
                        problem,
                    )
                )

            if live:
                leave(f"session {s['id']} is still running", True)
                continue
            if r["status"] != "complete":
                why = {
                    "incomplete": "incomplete attempt (stopped before its end)",
                    "bad": "marked bad by the researcher",
                    "running": "was running when the app stopped",
                }
                leave(why.get(r["status"], f"status {r['status']}") + (f": {r['note']}" if r["note"] else ""), False)
                continue
            if r["recording_id"] is None or r["rec_path"] is None:
                leave("complete but no recording is linked to it", True)
                continue
            path = stored_path(data_dir, r["rec_path"])
            if r["rec_status"] not in ("complete", "recovered"):
                leave(
                    f"its recording {path} has status {r['rec_status']}"
                    + (f": {r['rec_message']}" if r["rec_message"] else ""),
                    True,
                )
                continue
            if not path.is_file():
                leave(f"recording file missing: {path}", True)
                continue
            if r["rec_sha256"] and file_sha256(path) != r["rec_sha256"]:
                leave(f"recording file changed since it was recorded (sha256 differs from the database): {path}", True)
                continue
            task = TASKS.get(r["phase_kind"]) or re.sub(r"[^A-Za-z0-9]", "", r["phase_kind"] or "") or "unknown"
            sub, ses = labels[s["participant"]], f"day{int(s['day_index'])}"
            key = (sub, ses, task)
            counters[key] = counters.get(key, 0) + 1
            plan.append(_Planned(r, sub, ses, task, counters[key], path))
    return plan


def _write(db: Database, data_dir: Path, root: Path, plan: list[_Planned], report: ExportReport) -> None:
    import mne
    import mne_bids

    montage = _montage()
    _write_readme(root)
    scans_extra: dict[Path, dict[str, list]] = {}
    for p in plan:
        r, s = p.row, p.row["_session"]
        try:
            rec = read_recording(p.path)
        except (RecordingError, OSError) as e:
            report.left_out.append(
                LeftOut(
                    r["id"],
                    s["id"],
                    s["participant"],
                    s["day_index"],
                    r["phase_kind"],
                    r["status"],
                    f"recording unreadable: {e}",
                    True,
                )
            )
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # BDF+ annotation/char details; replaced below
            raw = mne.io.read_raw_bdf(p.path, preload=False, verbose="error")
        if raw.ch_names != rec.channel_names or raw.info["sfreq"] != rec.sfreq:
            report.left_out.append(
                LeftOut(
                    r["id"],
                    s["id"],
                    s["participant"],
                    s["day_index"],
                    r["phase_kind"],
                    r["status"],
                    f"MNE reads {p.path} differently from the app (channels or sampling rate)",
                    True,
                )
            )
            continue
        markers = [
            (m["sample_index"], m["value"])
            for m in db.events(r["recording_id"], kind="marker")
            if m["sample_index"] is not None
        ]
        if not markers:  # e.g. an imported recording: the file's own markers
            markers = [(int(round(on * rec.sfreq)), text) for on, _d, text in rec.annotations]
        onsets, durations, descs, n_cues = _annotations(markers, rec, rec.sfreq)
        raw.set_annotations(mne.Annotations(onsets, durations, descs, orig_time=None))
        raw.set_montage(montage, on_missing="ignore")
        status, status_desc = _channel_status(raw.ch_names, _quality(db, r["recording_id"]))
        raw.info["bads"] = [ch for ch, st in zip(raw.ch_names, status) if st == "bad"]
        event_id = dict(EVENT_ID)
        for i, d in enumerate(sorted({d for d in descs if d not in event_id})):
            event_id[d] = 100 + i
        bp = mne_bids.BIDSPath(
            subject=p.subject, session=p.session, task=p.task, run=f"{p.run:02d}", datatype="eeg", root=root
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            bp = mne_bids.write_raw_bids(
                raw,
                bp,
                event_id={k: v for k, v in event_id.items() if k in descs},
                format="auto",
                overwrite=False,
                verbose="error",
            )
        mne_bids.mark_channels(bp, ch_names=raw.ch_names, status=status, descriptions=status_desc, verbose="error")
        _sidecars(bp, s, rec, descs, event_id)
        scans = bp.copy().update(datatype=None, task=None, run=None, suffix="scans", extension=".tsv").fpath
        extra = scans_extra.setdefault(scans, {})
        extra[f"{bp.datatype}/{bp.fpath.name}"] = [
            s["id"],
            s["protocol"],
            r["phase_kind"],
            _one_based(r["block"]),
            _one_based(r["run"]),
            _one_based(r["attempt"]),
            r["quality"],
            None if r["robot_accuracy"] is None else f"{r['robot_accuracy']:.4f}",
            r["rec_sha256"],
        ]
        report.runs.append(
            ExportedRun(
                r["id"],
                s["id"],
                s["participant"],
                s["day_index"],
                r["phase_kind"],
                p.subject,
                p.session,
                p.task,
                p.run,
                bp.fpath,
                p.path,
                len(rec.data),
                n_cues,
                list(raw.info["bads"]),
            )
        )
    if not report.runs:
        raise ExportError(
            "no run could be exported:\n" + "\n".join(f"  {x.label}: {x.reason}" for x in report.left_out)
        )
    for scans, extra in scans_extra.items():
        _extend_scans(scans, extra)
    _write_sessions(root, plan, report)
    _write_participants(root, report)
    _write_description(root)
    report.subjects = sorted({f"sub-{r.subject}" for r in report.runs})
    report.sessions = sorted({f"sub-{r.subject}/ses-{r.session}" for r in report.runs})


def _sidecars(bp, s: dict, rec, descs: list[str], event_id: dict) -> None:
    eeg_json = bp.copy().update(extension=".json").fpath
    headsets = json.loads(s["headsets"]) if s.get("headsets") else []
    entries = {
        "TaskDescription": TASK_DESCRIPTIONS.get(bp.task, ""),
        "Manufacturer": "g.tec medical engineering",
        "ManufacturersModelName": "Unicorn (two 8-channel headsets merged into one 16-channel recording)",
        "SoftwareVersions": f"mi-teleop {s.get('app_version') or __version__}",
        "SoftwareFilters": "n/a",
        "HardwareFilters": "n/a",
        "RecordingType": "continuous",
        "MISCChannelCount": 0,
        "Instructions": TASK_INSTRUCTIONS.get(bp.task, ""),
    }
    if headsets:
        entries["DeviceSerialNumber"] = ", ".join(headsets)
    _update_json(eeg_json, **{k: v for k, v in entries.items() if v not in ("", None)})
    ev_json = bp.copy().update(suffix="events", extension=".json").fpath
    if ev_json.is_file():
        obj = json.loads(ev_json.read_text(encoding="utf-8"))
        levels = {}
        for d in sorted(set(descs), key=lambda d: event_id[d]):
            if d in CUE_LEVELS:
                levels[d] = CUE_LEVELS[d]
            elif d == "run_start":
                levels[d] = "the run's first cue is about to start (marker run/start)"
            elif d == "run_end":
                levels[d] = "the run's last cue ended (marker run/end)"
            elif d == BAD_PAD:
                levels[d] = "padding at the end of the file: not data"
            elif d.startswith("BAD_gap"):
                group = d[len("BAD_gap_") :]
                chans = rec.gap_groups.get(group)
                levels[d] = "samples missing (Bluetooth dropout), stored as 0" + (
                    f": channels {', '.join(chans)}" if chans else ""
                )
        obj["StimulusPresentation"] = {
            "SoftwareName": GENERATOR,
            "SoftwareVersion": s.get("app_version") or __version__,
            "Code": "cues drawn on the crosshair over the robot's camera view",
        }
        obj.setdefault("trial_type", {})["Levels"] = levels
        obj.setdefault("value", {})["Levels"] = {str(event_id[d]): d for d in levels}
        _write_json(ev_json, obj)


SCANS_COLUMNS = {
    "source_session": "id of the mi-teleop session (database sessions.id)",
    "protocol": "name of the protocol the session ran",
    "phase": "phase kind in the protocol (practice, calibration, validation, robot)",
    "block": "dataset (block) of the phase, 1-based as the app shows it",
    "block_run": "run within the block, 1-based",
    "attempt": "attempt of this run, 1-based (a run that was stopped or marked bad is redone)",
    "quality": "summary of the signal check at the run's start",
    "robot_accuracy": "robot runs: robot-control accuracy (mean per-class recall of the run's scored decisions)",
    "source_sha256": "SHA-256 of the recording as the app stored it (the BDF file here is a byte-for-byte copy)",
}


def _one_based(i):
    return None if i is None else int(i) + 1


def _extend_scans(path: Path, extra: dict[str, list]) -> None:
    header, rows = _read_tsv(path)
    i, t = header.index("filename"), header.index("acq_time") if "acq_time" in header else None
    rows.sort(key=lambda row: (row[t] if t is not None else "", row[i]))  # study order (mne-bids sorts by name)
    _write_tsv(
        path, header + list(SCANS_COLUMNS), [row + extra.get(row[i], [None] * len(SCANS_COLUMNS)) for row in rows]
    )
    _write_json(path.with_suffix(".json"), {k: {"Description": v} for k, v in SCANS_COLUMNS.items()})


def _write_sessions(root: Path, plan: list[_Planned], report: ExportReport) -> None:
    done = {(r.subject, r.session) for r in report.runs}
    by_sub: dict[str, dict[str, list[dict]]] = {}
    for p in plan:
        if (p.subject, p.session) in done:
            sess = by_sub.setdefault(p.subject, {}).setdefault(p.session, [])
            if p.row["_session"] not in sess:
                sess.append(p.row["_session"])
    for sub, sessions in by_sub.items():
        rows = []
        for ses, ss in sorted(sessions.items(), key=lambda kv: int(kv[0][3:])):
            rows.append(
                [
                    f"ses-{ses}",
                    ss[0]["date"],
                    "; ".join(str(x["id"]) for x in ss),
                    "; ".join(x["protocol"] or "n/a" for x in ss),
                    "; ".join(str(x["seed"]) for x in ss),
                    "; ".join(x["status"] or "n/a" for x in ss),
                    "; ".join(x["app_version"] or "n/a" for x in ss),
                ]
            )
        path = root / f"sub-{sub}" / f"sub-{sub}_sessions.tsv"
        _write_tsv(
            path, ["session_id", "acq_date", "source_session", "protocol", "seed", "status", "app_version"], rows
        )
        _write_json(
            path.with_suffix(".json"),
            {
                "session_id": {"Description": "study day: ses-day0 is the first day"},
                "acq_date": {"Description": "date of the day's (first) session"},
                "source_session": {"Description": "id(s) of the mi-teleop session(s) of the day"},
                "protocol": {"Description": "protocol(s) the day ran"},
                "seed": {"Description": "schedule seed(s): the cue order can be rebuilt from protocol and seed"},
                "status": {"Description": "session status in the app (done, ended, open)"},
                "app_version": {"Description": "mi-teleop version that recorded the session"},
            },
        )


def _write_participants(root: Path, report: ExportReport) -> None:
    codes = {}
    for r in report.runs:
        codes.setdefault(r.subject, r.participant)
    _write_tsv(
        root / "participants.tsv",
        ["participant_id", "code"],
        [[f"sub-{sub}", code] for sub, code in sorted(codes.items())],
    )
    _write_json(
        root / "participants.json",
        {
            "participant_id": {
                "Description": "BIDS subject: the pseudonymous participant code without non-alphanumerics"
            },
            "code": {"Description": "pseudonymous participant code as mi-teleop stores it (never a name)"},
        },
    )


def _write_description(root: Path) -> None:
    import mne_bids

    mne_bids.make_dataset_description(
        path=root,
        name="mi-teleop motor-imagery study (robot teleoperation)",
        dataset_type="raw",
        authors=["[Unspecified: the lab lists the authors here]"],
        generated_by=[
            {
                "Name": GENERATOR,
                "Version": __version__,
                "Description": "mi-teleop export-bids: the app's BDF+ recordings copied byte for byte, "
                "events and channel status from its study database",
            },
            {"Name": "MNE-BIDS", "Version": mne_bids.__version__, "CodeURL": "https://mne.tools/mne-bids/"},
        ],
        overwrite=True,
        verbose="error",
    )


def _write_readme(root: Path) -> None:
    (root / "README").write_text(
        f"""\
mi-teleop motor-imagery study
=============================

EEG of a multi-day motor-imagery BCI study in which participants steer a Unitree Go1 quadruped,
exported by mi-teleop {__version__} (`mi-teleop export-bids`). Participants are identified by
pseudonymous codes only.

Recording: two g.tec Unicorn headsets (8 EEG channels each) merged into one 16-channel recording,
250 Hz, 24 bit (BDF+), unfiltered. Headset 1: C3 Cz C4 AF3 AF4 P3 P4 POz; headset 2: C5 FC3 CP3 C1
C2 FC4 CP4 C6. Electrode positions in the electrodes.tsv files are MNE's standard 10-20 template
(standard_1020 / colin27_1020), not measured positions.

Structure: one session per study day (ses-day0 is the first day), one task per phase of the
protocol: practice, calibration (training data), validation, robotcontrol (the decoded class
steers the robot). Runs are numbered per task in the order they were recorded; only complete runs
are included (the scans.tsv files link each run to the app's session, block, run and attempt).

Events (events.tsv): each cue lasts from its onset to the next cue/end marker (7 s in the paper's
protocol): right_hand (R), left_hand (L), feet (K, kicking), no_movement (N); run_start and
run_end; BAD_gap_D1 / BAD_gap_D2 mark samples missing from headset 1 / 2 (Bluetooth dropouts;
stored as 0 in the file, not data), BAD_pad marks padding at the end of a file.

Channel status (channels.tsv): the verdict of the signal check at the run's start (good: within
+-50 uV; bad: gaps, flat, out_of_range or line_noise, with peak and RMS amplitude).

To be completed by the lab: authors, licence, ethics approval, how to acknowledge, the
reference and ground electrodes and the power-line frequency of the recording site.
""",
        encoding="utf-8",
    )
