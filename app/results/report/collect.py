"""``mi-teleop report``: the paper's tables and figures from the study database (no Qt).

Everything is computed from the stored rows, never from typed-in numbers:

* **Table** (the paper's Tables II/III): per participant and day the validation accuracy and the
  robot-control accuracy, the mean ± sd over the later days (day 1 and on, Table III) per
  participant, and the mean ± sd over participants (the paper's "Total average").
  *Validation* is the accuracy stored with the model that the day's robot runs used
  (``runs.model_id`` -> ``models.metrics["validation"]["balanced_accuracy"]``, the mean per-class
  recall on the balanced windows of the validation dataset it was validated on when trained); a
  day without robot runs shows its own trained model's. *Robot control* is the mean over the
  day's complete robot runs of each run's accuracy, recomputed from the run's ``decisions`` rows
  with ``scored = 1`` (the first window of each cue is not scored) with the paper's metric (mean
  per-class recall over the cued classes present; a window without a decision counts as wrong).
  sd is the population standard deviation (ddof = 0), as in the paper's tables.
* **Confusion matrices** per day: the robot-control decisions (cued x decoded, plus a "none"
  column for windows without a decision) and the validation confusion stored with the model.
* **Fig. 2/3**: robot-control accuracy per run (run numbers across the day's robot sessions:
  session s run r is ``(s - 1) * runs_per_session + r``, from the session's stored protocol),
  one line per day, rests between sessions as dashed vertical lines, chance (25 %) dotted.
* **Fig. 4**: decoded vs cued class over the run for the participant's best, median (the lower
  one for an even count) and worst robot run, correct and wrong decisions marked. Time is the
  window end in seconds after the run's first cue (its ``cue/`` marker in ``events``).
* **Calibration time** per day: recorded minutes (``recordings.n_samples / sfreq``) of the
  complete calibration and validation runs, and the reduction against day 0 in %.

Choices for imperfect data: only ``complete`` runs count (``incomplete``, ``bad`` and
``running`` robot runs are listed in ``runs.csv`` with ``included = 0``); a session that is still
open (``sessions.status = 'open'``) is included and its day marked "in progress"; a complete
robot run without scored decisions is listed but left out of the means; a missing recording file
changes nothing (minutes come from the database rows, accuracies from the decisions) and is
noted. The database is opened read-only (``mode=ro``, ``query_only``; ``immutable`` when no app has
it open, so no ``-wal``/``-shm`` files appear) and never migrated; its sha256 is recorded before
and after. A database written by a newer app raises :class:`~app.storage.db.SchemaTooNewError`,
a file that is not a study database :class:`~app.storage.db.DatabaseError`.

Output files in ``out_dir``: ``report.html`` (self-contained: PNGs as base64 data URIs),
``report.txt``, PNGs, and CSVs ``runs.csv``, ``days.csv``, ``summary.csv``, ``calibration.csv``,
``confusion_robot_<P>_day<d>.csv``, ``confusion_validation_<P>_day<d>.csv``. PNG sizes (pixels,
fixed: drawn with the Agg canvas directly, no pyplot, no GUI backend): see :data:`PNG_SIZES`.
"""
from __future__ import annotations

import argparse
import base64
import csv
import html
import io
import math
import sqlite3
import statistics
import sys
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from decoder.live_scores import live_accuracy
from protocols.markers import CLASSES

from drivers.eeg.recording import file_sha256

from app.paths import default_data_dir, locate_database, read_data_dir, stored_path
from app.storage.db import SCHEMA_VERSION, DatabaseError, sqlite_failure
from app.storage.readonly import connect_readonly, json_field as _json, schema_version

#: PNG sizes in pixels (width, height); every figure is drawn at DPI with figsize = size / DPI
#: (``decoded`` with all three of best, median and worst; with n < 3 distinct runs it is
#: :func:`decoded_png_size` (n): 1200 x (100 + 300 n))
PNG_SIZES = {"accuracy": (1000, 560), "decoded": (1200, 1000), "confusion": (1200, 520)}
DPI = 100
CHANCE = 0.25
STEP_S = 1.0  #: one decision a second (decision k's window ends (k + 1) s after the first cue)
DEFAULT_IMAGERY = {"R": "right hand", "L": "left hand", "K": "kicking", "N": "no movement"}
NONE_LABEL = "none"

TABLE_CAPTION = (
    "Accuracy (%) as the paper's Tables II/III: mean per-class recall. Validation: the accuracy stored "
    "with the model the day's robot runs used (models.metrics.validation, on the balanced windows of the "
    "validation dataset that model was validated on when trained; on a day without robot runs the day's "
    "own trained model). Robot control: mean over the day's complete robot runs of each run's accuracy, "
    "recomputed from its decision rows with scored = 1 (the first window of each cue excluded; a window "
    "without a decision counts as wrong). 'Days ≥ 1': mean ± sd over the participant's later days "
    "(Table III); 'All participants': mean ± sd over participants. sd: population (ddof = 0), as the paper.")


class ReportError(RuntimeError):
    """The report cannot be made (the output folder cannot be written, ...)."""


# ----------------------------------------------------------------------------- results


@dataclass
class RunResult:
    participant: str
    day_index: int
    session_id: int
    run_id: int
    phase_index: int
    block: int
    run: int
    attempt: int
    status: str
    run_number: int  #: 1.. across the day's robot sessions (the paper's runs 1-12)
    included: bool  #: complete with at least one scored decision
    accuracy: float | None
    stored_accuracy: float | None
    n_decisions: int
    n_scored: int
    n_correct: int
    n_none: int
    model_id: int | None
    session_in_progress: bool
    started_at: str | None
    decisions: list = field(default_factory=list, repr=False)  #: (t_s, cued, decoded, scored)
    schedule: list = field(default_factory=list, repr=False)  #: (onset_s, duration_s, cls)


@dataclass
class DayResult:
    participant: str
    day_index: int
    session_ids: list
    in_progress: bool
    runs: list  #: RunResult, robot runs of any status, in run order
    robot_mean: float | None
    robot_sd: float | None
    n_robot_runs: int  #: included runs
    validation_accuracy: float | None
    validation_kappa: float | None
    validation_windows: int | None
    validation_model_id: int | None
    validation_model_kind: str | None
    validation_source: str  #: "robot runs' model", "day's trained model" or "none"
    validation_confusion: list | None
    validation_classes: list | None
    robot_confusion: list  #: 4 x 5 counts: cued R L K N x decoded R L K N none
    rests: list  #: x positions (run numbers + 0.5) of the rests between robot sessions
    n_slots: int  #: planned robot runs of the day (the x axis of Fig. 2/3)

    @property
    def included_runs(self) -> list:
        return [r for r in self.runs if r.included]


@dataclass
class CalibrationDay:
    participant: str
    day_index: int
    calibration_min: float
    validation_min: float
    n_calibration_runs: int
    n_validation_runs: int
    n_calibration_datasets: int
    reduction_pct: float | None  #: (1 - total / day-0 total) * 100; None on day 0 or without day 0
    calibration_reduction_pct: float | None

    @property
    def total_min(self) -> float:
        return self.calibration_min + self.validation_min


@dataclass
class Summary:
    participant: str  #: a code, or "all" for the mean over participants
    metric: str  #: "validation" | "robot"
    scope: str  #: "day 0" | "days>=1" | "day N"
    mean: float | None
    sd: float | None
    n: int


@dataclass
class Report:
    data_dir: Path
    out_dir: Path
    db_path: Path
    db_sha256: str
    db_sha256_after: str
    schema_version: int
    participants: list  #: codes reported
    days: list  #: DayResult
    calibration: list  #: CalibrationDay
    summaries: list  #: Summary
    notes: list  #: texts the report shows (missing files, exclusions, in-progress days, ...)
    messages: dict  #: participant -> why it has no figures (no robot runs, unknown participant)
    files: dict = field(default_factory=dict)  #: name -> path of every file written
    found: bool = True  #: False when the asked-for participant is not in the database

    @property
    def html_path(self) -> Path:
        return self.out_dir / "report.html"

    @property
    def runs(self) -> list:
        return [r for d in self.days for r in d.runs]

    def text(self) -> str:
        return _text_report(self)


# ----------------------------------------------------------------------------- reading


def db_path_of(data_dir: str | Path) -> Path:
    return locate_database(data_dir)


def _schema_version(conn: sqlite3.Connection, db_path: Path) -> int:
    # the report needs the robot-run decisions of the newest schema; an older database is never
    # migrated here: the message says to open it once with the app
    return schema_version(conn, db_path, "make the report", needs=SCHEMA_VERSION)


def _rows(conn, sql: str, args=()) -> list[dict]:
    return [dict(r) for r in conn.execute(sql, list(args))]


def _robot_layout(session: dict, robot_runs: list[dict]) -> dict[int, tuple[int, int]]:
    """phase_index -> (blocks, runs_per_block) of the session's robot phases: from the stored
    protocol text, else from the runs themselves."""
    out: dict[int, tuple[int, int]] = {}
    text = session.get("protocol_text")
    if text:
        try:
            from protocols.schema import parse_protocol

            proto = parse_protocol(text, session.get("protocol") or "<stored protocol>")
            for ph in proto.phases:
                if ph.kind == "robot":
                    out[ph.index] = (ph.blocks, ph.runs_per_block)
        except ValueError:  # ProtocolError: an unreadable stored protocol; fall back to the runs
            out = {}
    for r in robot_runs:
        blocks, per = out.get(r["phase_index"], (0, 0))
        out[r["phase_index"]] = (max(blocks, r["block"] + 1), max(per, r["run"] + 1))
    return out


def _mean_sd(values) -> tuple[float | None, float | None]:
    vals = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if not vals:
        return None, None
    return statistics.fmean(vals), statistics.pstdev(vals)


def _validation(model: dict | None) -> dict | None:
    if not model:
        return None
    val = (_json(model.get("metrics"), {}) or {}).get("validation")
    return val if isinstance(val, dict) else None


def _first_cue_samples(conn, recording_ids) -> dict[int, int]:
    ids = [int(i) for i in recording_ids if i is not None]
    if not ids:
        return {}
    q = ",".join("?" * len(ids))
    rows = conn.execute(
        f"select recording_id, min(sample_index) from events where recording_id in ({q}) and kind = 'marker' "
        "and value like 'cue/%' and value != 'cue/end' group by recording_id", ids).fetchall()
    return {int(r[0]): int(r[1]) for r in rows if r[1] is not None}


def _decision_times(rows: list[dict], anchor: int | None, sfreq: float) -> list[float]:
    """Seconds after the run's first cue at which each decision's window ended."""
    if rows and all(r["rec_end_sample"] is not None for r in rows):
        if anchor is None:  # decision k's window ends (k + 1) steps after the first cue
            r0 = rows[0]
            anchor = int(r0["rec_end_sample"]) - int(round((r0["k"] + 1) * STEP_S * sfreq))
        return [(int(r["rec_end_sample"]) - anchor) / sfreq for r in rows]
    return [(r["k"] + 1) * STEP_S for r in rows]


def _robot_confusion(runs: list[RunResult]) -> list[list[int]]:
    cm = [[0] * (len(CLASSES) + 1) for _ in CLASSES]
    for r in runs:
        for _t, cued, decoded, scored in r.decisions:
            if not scored or cued not in CLASSES:
                continue
            j = CLASSES.index(decoded) if decoded in CLASSES else len(CLASSES)
            cm[CLASSES.index(cued)][j] += 1
    return cm


def collect(conn, data_dir: Path, participant: str | None, notes: list, messages: dict):
    """(participants, days, calibration) from the database."""
    all_codes = sorted({r["participant"] for r in _rows(conn, "select participant from sessions")}
                       | {r["code"] for r in _rows(conn, "select code from participants")})
    if participant is not None:
        if participant not in all_codes:
            messages[participant] = (f"no participant {participant!r} in this database"
                                     + (f" (participants: {', '.join(all_codes)})" if all_codes else " (it has none)"))
            return [], [], [], False
        codes = [participant]
    else:
        codes = all_codes
    models = {r["id"]: r for r in _rows(conn, "select * from models order by id")}
    recordings = {r["id"]: r for r in _rows(conn, "select id, path, status, n_samples, sfreq from recordings")}
    days: list[DayResult] = []
    calibration: list[CalibrationDay] = []
    for code in codes:
        sessions = _rows(conn, "select * from sessions where participant = ? order by day_index, id", [code])
        if not sessions:
            messages[code] = f"{code}: no study sessions in this database"
            continue
        day_indices = sorted({int(s["day_index"]) for s in sessions})
        for day in day_indices:
            day_sessions = [s for s in sessions if int(s["day_index"]) == day]
            days.append(_day(conn, data_dir, code, day, day_sessions, models, recordings, notes))
            calibration.append(_calibration(conn, data_dir, code, day, day_sessions, recordings, notes))
        mine = [d for d in days if d.participant == code]
        if not any(d.n_robot_runs for d in mine):
            robot = [r for d in mine for r in d.runs]
            counts = Counter(r.status for r in robot)
            detail = (", ".join(f"{n} {s}" for s, n in sorted(counts.items())) if robot else "none recorded")
            unscored = sum(1 for r in robot if r.status == "complete" and not r.included)
            messages[code] = (f"{code}: no complete robot runs with scored decisions, so there is no robot-control "
                              f"accuracy and nothing to plot (robot runs: {detail}"
                              + (f"; {unscored} complete without scored decisions" if unscored else "") + ")")
        day0 = next((c for c in calibration if c.participant == code and c.day_index == 0), None)
        for c in calibration:
            if c.participant != code or c.day_index == 0 or day0 is None:
                continue
            if day0.total_min > 0:
                c.reduction_pct = (1.0 - c.total_min / day0.total_min) * 100.0
            if day0.calibration_min > 0:
                c.calibration_reduction_pct = (1.0 - c.calibration_min / day0.calibration_min) * 100.0
    return codes, days, calibration, True


def _day(conn, data_dir, code, day, day_sessions, models, recordings, notes) -> DayResult:
    sids = [int(s["id"]) for s in day_sessions]
    in_progress = any((s.get("status") or "open") == "open" for s in day_sessions)
    if in_progress:
        notes.append(f"{code} day {day}: session {', '.join(str(s['id']) for s in day_sessions if (s.get('status') or 'open') == 'open')} "
                     "is still in progress (not ended); its complete runs so far are included")
    runs: list[RunResult] = []
    rests: list[float] = []
    offset = 0
    for s in day_sessions:
        robot = _rows(conn, "select * from runs where session_id = ? and phase_kind = 'robot' "
                      "order by phase_index, block, run, attempt, id", [s["id"]])
        if not robot:
            continue
        if offset:
            rests.append(offset + 0.5)  # a new session on the same day
        layout = _robot_layout(s, robot)
        anchors = _first_cue_samples(conn, [r["recording_id"] for r in robot])
        for phase_index in sorted(layout):
            blocks, per = layout[phase_index]
            rests.extend(offset + k * per + 0.5 for k in range(1, blocks))
            for r in (x for x in robot if x["phase_index"] == phase_index):
                runs.append(_run(conn, code, day, s, r, offset + r["block"] * per + r["run"] + 1,
                                 anchors.get(r["recording_id"]), recordings))
            offset += blocks * per
    for r in runs:
        if r.status == "complete" and not r.included:
            notes.append(f"{code} day {day} run {r.run_number} (run id {r.run_id}) is complete but has no scored "
                         "decisions: left out of the means")
        if r.included and r.stored_accuracy is not None and abs(r.stored_accuracy - r.accuracy) > 1e-9:
            notes.append(f"{code} day {day} run {r.run_number}: the accuracy stored at the end of the run "
                         f"({r.stored_accuracy:.1%}) differs from the one recomputed from its decisions "
                         f"({r.accuracy:.1%}); the report uses the recomputed one")
    included = [r for r in runs if r.included]
    mean, sd = _mean_sd(r.accuracy for r in included)
    # validation: the model the day's robot runs used, else the day's own trained model
    used = Counter(r.model_id for r in included if r.model_id is not None)
    source, model = "none", None
    if used:
        mid = used.most_common(1)[0][0]
        model, source = models.get(mid), "robot runs' model"
        if len(used) > 1:
            notes.append(f"{code} day {day}: the robot runs used models {', '.join(map(str, sorted(used)))}; the "
                         f"validation column shows model {mid} (used by most runs)")
        if model is not None and model.get("session_id") is not None and model["session_id"] not in sids:
            notes.append(f"{code} day {day}: the robot runs used model {mid}, trained in session {model['session_id']} "
                         "(another day); its validation accuracy is from that day's validation dataset")
    if model is None:
        own = [m for m in models.values() if m.get("session_id") in sids and (m.get("status") or "ok") == "ok"]
        if own:
            model, source = own[-1], "day's trained model"
    val = _validation(model)
    if model is not None and val is None:
        notes.append(f"{code} day {day}: model {model['id']} has no stored validation (no validation dataset)")
    return DayResult(
        participant=code, day_index=day, session_ids=sids, in_progress=in_progress, runs=runs,
        robot_mean=mean, robot_sd=sd, n_robot_runs=len(included),
        validation_accuracy=_float(val.get("balanced_accuracy")) if val else None,
        validation_kappa=_float(val.get("kappa")) if val else None,
        validation_windows=val.get("n_windows") if val else None,
        validation_model_id=model["id"] if model else None, validation_model_kind=model["kind"] if model else None,
        validation_source=source if val else "none",
        validation_confusion=val.get("confusion") if val else None,
        validation_classes=list(val.get("classes") or CLASSES) if val else None,
        robot_confusion=_robot_confusion(included), rests=rests, n_slots=offset)


def _float(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(f) else f


def _run(conn, code, day, session, r, number, anchor, recordings) -> RunResult:
    rows = _rows(conn, "select k, rec_end_sample, cued, scored, cls from decisions where run_id = ? order by k, id",
                 [r["id"]])
    rec = recordings.get(r["recording_id"]) or {}
    sfreq = float(rec.get("sfreq") or 250.0)
    times = _decision_times(rows, anchor, sfreq)
    acc, n_scored, n_correct, n_none = live_accuracy(
        (d["cued"], d["cls"], bool(d["scored"])) for d in rows if d["cued"] is not None)
    schedule = [(float(c["onset"]), float(c["duration"]), c["cls"]) for c in _json(r.get("schedule"), [])
                if isinstance(c, dict) and {"onset", "duration", "cls"} <= set(c)]
    return RunResult(
        participant=code, day_index=day, session_id=int(session["id"]), run_id=int(r["id"]),
        phase_index=int(r["phase_index"]), block=int(r["block"]), run=int(r["run"]), attempt=int(r["attempt"] or 0),
        status=r["status"] or "", run_number=number, included=r["status"] == "complete" and acc is not None,
        accuracy=acc, stored_accuracy=_float(r.get("robot_accuracy")), n_decisions=len(rows), n_scored=n_scored,
        n_correct=n_correct, n_none=n_none, model_id=r.get("model_id"),
        session_in_progress=(session.get("status") or "open") == "open", started_at=r.get("started_at"),
        decisions=[(t, d["cued"], d["cls"], bool(d["scored"])) for t, d in zip(times, rows)], schedule=schedule)


def _calibration(conn, data_dir, code, day, day_sessions, recordings, notes) -> CalibrationDay:
    sids = [int(s["id"]) for s in day_sessions]
    q = ",".join("?" * len(sids))
    rows = _rows(conn, f"select * from runs where session_id in ({q}) and status = 'complete' and phase_kind in "
                 "('calibration', 'validation') order by session_id, phase_index, block, run", sids)
    minutes = {"calibration": 0.0, "validation": 0.0}
    counts = {"calibration": 0, "validation": 0}
    datasets = set()
    missing: list[str] = []
    for r in rows:
        counts[r["phase_kind"]] += 1
        if r["phase_kind"] == "calibration":
            datasets.add((r["session_id"], r["phase_index"], r["block"]))
        rec = recordings.get(r["recording_id"])
        where = f"{code} day {day} {r['phase_kind']} dataset {r['block'] + 1} run {r['run'] + 1} (run id {r['id']})"
        if rec is None:
            notes.append(f"{where} has no recording row: it adds no minutes")
            continue
        if not rec.get("sfreq") or rec.get("n_samples") is None:
            notes.append(f"{where}: its recording row has no sample count or rate: it adds no minutes")
            continue
        minutes[r["phase_kind"]] += rec["n_samples"] / float(rec["sfreq"]) / 60.0
        if rec.get("path") and not stored_path(data_dir, rec["path"]).exists():
            missing.append(rec["path"])
    if missing:
        notes.append(f"{code} day {day}: {len(missing)} of the {len(rows)} calibration/validation recording files are "
                     f"missing (e.g. {missing[0]}); the minutes come from the database rows (n_samples / sfreq) and "
                     "the accuracies from the stored decisions and metrics, so the report is unaffected")
    return CalibrationDay(code, day, minutes["calibration"], minutes["validation"], counts["calibration"],
                          counts["validation"], len(datasets), None, None)


def _summaries(codes, days: list[DayResult]) -> list[Summary]:
    out: list[Summary] = []
    for metric, attr in (("validation", "validation_accuracy"), ("robot", "robot_mean")):
        per_scope: dict[str, list] = {}
        for code in codes:
            mine = [d for d in days if d.participant == code]
            for d in mine:
                v = getattr(d, attr)
                if v is not None:
                    per_scope.setdefault(f"day {d.day_index}", []).append(v)
            later = [getattr(d, attr) for d in mine if d.day_index >= 1 and getattr(d, attr) is not None]
            m, s = _mean_sd(later)
            out.append(Summary(code, metric, "days>=1", m, s, len(later)))
            if m is not None:
                per_scope.setdefault("days>=1", []).append(m)
        for scope in sorted((k for k in per_scope if k.startswith("day ")), key=lambda k: int(k.split()[1])) + ["days>=1"]:
            vals = per_scope.get(scope, [])
            m, s = _mean_sd(vals)
            out.append(Summary("all", metric, scope, m, s, len(vals)))
    return out


# ----------------------------------------------------------------------------- figures


def decoded_png_size(n_runs: int) -> tuple[int, int]:
    """Size of the Fig. 4 PNG with ``n_runs`` (1-3) panels."""
    return PNG_SIZES["decoded"][0], 100 + 300 * max(1, min(3, n_runs))


def _figure(kind: str, size: tuple[int, int] | None = None):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    w, h = size or PNG_SIZES[kind]
    fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.canvas.print_png(buf)
    return buf.getvalue()


def _labels(classes=CLASSES) -> list[str]:
    return [f"{c} ({DEFAULT_IMAGERY.get(c, c)})" for c in classes]


def accuracy_figure(code: str, days: list[DayResult]) -> bytes:
    """Fig. 2/3: robot-control accuracy per run, one line per day (broken where a run is missing)."""
    fig = _figure("accuracy")
    ax = fig.add_subplot()
    n_max = max([d.n_slots for d in days] + [max((r.run_number for r in d.included_runs), default=1) for d in days])
    colors = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"]
    markers = ["o", "s", "^", "D", "v", "P", "X", "*"]
    for i, d in enumerate(days):
        runs = d.included_runs
        if not runs:
            continue
        y = [math.nan] * n_max
        for r in runs:
            y[r.run_number - 1] = r.accuracy * 100
        label = f"day {d.day_index}: mean {d.robot_mean * 100:.1f} % ({len(runs)} run{'s' * (len(runs) != 1)})"
        if d.in_progress:
            label += ", in progress"
        ax.plot(range(1, n_max + 1), y, marker=markers[i % len(markers)], color=colors[i % len(colors)],
                linewidth=2, markersize=7, label=label)
    ax.axhline(CHANCE * 100, color="0.35", linestyle=":", linewidth=1.5, label="chance (25 %)")
    rests = sorted({x for d in days for x in d.rests})
    for j, x in enumerate(rests):
        ax.axvline(x, color="0.45", linestyle="--", linewidth=1.2, label="rest between sessions" if j == 0 else None)
    if rests:
        edges = [0.5] + rests + [n_max + 0.5]
        for k, (a, b) in enumerate(zip(edges, edges[1:])):
            ax.text((a + b) / 2, 97, f"session {k + 1}", color="0.3", fontsize=11, ha="center", va="top")
    ax.set_xlim(0.5, n_max + 0.5)
    ax.set_xticks(range(1, n_max + 1))
    ax.set_ylim(0, 100)
    ax.set_yticks(range(0, 101, 10))
    ax.grid(True, axis="y", color="0.9")
    ax.set_xlabel("robot run (numbered across the day's robot sessions)", fontsize=12)
    ax.set_ylabel("robot-control accuracy (%)", fontsize=12)
    ax.set_title(f"{code}: robot-control accuracy per run (mean per-class recall, first window of each cue "
                 "not scored)", fontsize=12)
    ax.tick_params(labelsize=11)
    n_items = sum(1 for d in days if d.included_runs) + 1 + bool(rests)
    fig.legend(loc="outside lower center", ncol=min(n_items, 3), fontsize=10, frameon=False)
    return _png(fig)


def pick_runs(runs: list[RunResult]) -> list[tuple[str, RunResult]]:
    """(label, run) for the best, median and worst included run (fewer when there are fewer runs)."""
    ranked = sorted((r for r in runs if r.included), key=lambda r: (-r.accuracy, r.day_index, r.run_number))
    if not ranked:
        return []
    if len(ranked) == 1:
        return [("only", ranked[0])]
    picks = [("best", ranked[0]), ("median", ranked[(len(ranked) - 1) // 2]), ("worst", ranked[-1])]
    out, seen = [], set()
    for label, r in picks:
        if r.run_id not in seen:
            seen.add(r.run_id)
            out.append((label, r))
    return out


def decoded_figure(code: str, picks: list[tuple[str, RunResult]]) -> bytes:
    """Fig. 4: decoded vs cued class over the run, best / median / worst run."""
    fig = _figure("decoded", decoded_png_size(len(picks)))
    axes = fig.subplots(len(picks), 1, sharex=True, squeeze=False)[:, 0]
    level = {c: i for i, c in enumerate(reversed(CLASSES))}  # N bottom ... R top
    none_y = -1
    t_max = max([t for _l, r in picks for t, *_ in r.decisions] + [e[0] + e[1] for _l, r in picks for e in r.schedule]
                + [1.0])
    for ax, (label, r) in zip(axes, picks):
        if r.schedule:
            xs, ys = [], []
            for onset, dur, cls in r.schedule:
                if cls in level:
                    xs += [onset, onset + dur]
                    ys += [level[cls], level[cls]]
            ax.plot(xs, ys, color="#1f77b4", linewidth=4, alpha=0.55, solid_capstyle="butt", label="cued")
        else:
            ax.step([d[0] for d in r.decisions], [level.get(d[1], none_y) for d in r.decisions], where="pre",
                    color="#1f77b4", linewidth=4, alpha=0.55, label="cued")
        dec = [(t, level.get(dc, none_y), cu, dc, sc) for t, cu, dc, sc in r.decisions if cu is not None]
        # the decoded command holds from its decision until the next one
        ax.step([d[0] for d in dec], [d[1] for d in dec], where="post", color="#ff7f0e", linewidth=1, alpha=0.6)
        ok = [d for d in dec if d[4] and d[2] == d[3]]
        bad = [d for d in dec if d[4] and d[2] != d[3]]
        skip = [d for d in dec if not d[4]]
        ax.plot([d[0] for d in ok], [d[1] for d in ok], "o", color="#ff7f0e", markersize=7, label="decoded, correct")
        ax.plot([d[0] for d in bad], [d[1] for d in bad], "x", color="#c00000", markersize=8, markeredgewidth=2,
                label="decoded, wrong")
        ax.plot([d[0] for d in skip], [d[1] for d in skip], "o", markerfacecolor="none", markeredgecolor="0.45",
                markersize=7, label="first window of a cue (not scored)")
        yt = list(range(len(CLASSES)))
        labels = _labels(tuple(reversed(CLASSES)))
        if any(d[1] == none_y for d in dec):
            yt, labels = [none_y] + yt, ["no decision"] + labels
        ax.set_yticks(yt)
        ax.set_yticklabels(labels, fontsize=11)
        ax.set_ylim(min(yt) - 0.6, len(CLASSES) - 0.4)
        ax.grid(True, axis="x", color="0.92")
        none = f", {r.n_none} without a decision" if r.n_none else ""
        ax.set_title(f"{label} run: day {r.day_index}, run {r.run_number} – accuracy {r.accuracy * 100:.1f} % "
                     f"({r.n_correct} of {r.n_scored} scored decisions correct{none})", fontsize=12, loc="left")
        ax.tick_params(axis="x", labelsize=11)
    axes[0].legend(loc="lower left", bbox_to_anchor=(0.0, 1.13), ncol=4, fontsize=10, frameon=False)
    axes[-1].set_xlabel("time after the run's first cue (s); a decision every second, at the end "
                                            "of its 7 s window", fontsize=11)
    axes[0].set_xlim(0, t_max + 0.5)
    what = {3: "best, median and worst robot run", 2: "best and worst robot run", 1: "its only robot run"}[len(picks)]
    fig.suptitle(f"{code}: decoded vs cued class, {what}", fontsize=13)
    return _png(fig)


def _heatmap(ax, counts, rows, cols, title):
    import numpy as np
    from matplotlib.patches import Rectangle

    cm = np.asarray(counts, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(cm.sum(1, keepdims=True) > 0, cm / np.maximum(cm.sum(1, keepdims=True), 1), 0.0)
    ax.imshow(frac, cmap="Blues", vmin=0, vmax=1, aspect="auto")
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            ax.text(j, i, f"{int(cm[i, j])}\n{frac[i, j] * 100:.0f} %", ha="center", va="center", fontsize=11,
                    color="white" if frac[i, j] > 0.55 else "black")
    for i in range(min(cm.shape)):  # the correct decisions
        ax.add_patch(Rectangle((i - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="#b22222", linewidth=1.5))
    ax.set_xticks(range(len(cols)))
    ax.set_xticklabels(cols, fontsize=11)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels(rows, fontsize=11)
    ax.set_xlabel("decoded", fontsize=11)
    ax.set_ylabel("cued / true", fontsize=11)
    ax.set_title(title, fontsize=11)


def confusion_figure(d: DayResult) -> bytes:
    fig = _figure("confusion")
    a1, a2 = fig.subplots(1, 2, width_ratios=[5, 4])
    n = sum(map(sum, d.robot_confusion))
    acc = f"accuracy {d.robot_mean * 100:.1f} % (mean of runs)" if d.robot_mean is not None else "no robot runs"
    if n:
        _heatmap(a1, d.robot_confusion, _labels(), list(CLASSES) + [NONE_LABEL],
                 f"Robot control, day {d.day_index}: {n} scored decisions\n{acc}")
    else:
        a1.set_axis_off()
        a1.text(0.5, 0.5, f"no complete robot runs with scored decisions\non day {d.day_index}", ha="center",
                va="center", fontsize=12, color="0.3", transform=a1.transAxes)
    if d.validation_confusion:
        cls = d.validation_classes or list(CLASSES)
        _heatmap(a2, d.validation_confusion, _labels(cls), list(cls),
                 f"Validation of model {d.validation_model_id} ({d.validation_model_kind}): "
                 f"{d.validation_windows} windows\naccuracy {d.validation_accuracy * 100:.1f} %")
    else:
        a2.set_axis_off()
        a2.text(0.5, 0.5, "no validation confusion stored\nfor this day's model", ha="center", va="center",
                fontsize=12, color="0.3", transform=a2.transAxes)
    fig.suptitle(f"{d.participant} day {d.day_index}: confusion matrices (counts; colour and % of the row)"
                 + (" – in progress" if d.in_progress else ""), fontsize=13)
    return _png(fig)


# ----------------------------------------------------------------------------- writing


def _pct(v, digits: int = 1) -> str:
    return "—" if v is None else f"{v * 100:.{digits}f}"


def _pm(m, s, n=None) -> str:
    if m is None:
        return "—"
    return f"{m * 100:.1f} ± {s * 100:.1f}" + (f" (n={n})" if n is not None else "")


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return repr(v)
    return v


def _write_csv(path: Path, header: list[str], rows) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(header)
        for row in rows:
            w.writerow([_csv_value(v) for v in row])


def _table_model(rep: Report):
    """(day columns, rows): rows are (metric label, participant, {day: cell}, later-days cell)."""
    day_cols = sorted({d.day_index for d in rep.days})
    by = {(d.participant, d.day_index): d for d in rep.days}
    summ = {(s.participant, s.metric, s.scope): s for s in rep.summaries}
    body = []
    for metric, label, attr in (("validation", "Validation", "validation_accuracy"),
                                ("robot", "Robot control", "robot_mean")):
        codes = [c for c in rep.participants if any(d.participant == c for d in rep.days)]
        for code in codes:
            cells = {}
            for day in day_cols:
                d = by.get((code, day))
                if d is None:
                    cells[day] = ""
                    continue
                v = getattr(d, attr)
                text = _pct(v)
                if metric == "robot" and v is not None:
                    text = f"{_pct(v)} ± {_pct(d.robot_sd)} ({d.n_robot_runs})"
                if d.in_progress:
                    text += " *"
                cells[day] = text
            s = summ.get((code, metric, "days>=1"))
            body.append((label, code, cells, _pm(s.mean, s.sd, s.n) if s else "—"))
        if len(codes) > 0:
            cells = {}
            for day in day_cols:
                s = summ.get(("all", metric, f"day {day}"))
                cells[day] = _pm(s.mean, s.sd, s.n) if s else "—"
            s = summ.get(("all", metric, "days>=1"))
            body.append((label, "All participants", cells, _pm(s.mean, s.sd, s.n) if s else "—"))
    return day_cols, body


def _text_table(rep: Report) -> str:
    day_cols, body = _table_model(rep)
    if not body:
        return "(no days to tabulate)"
    head = ["", "participant"] + [f"day {d}" for d in day_cols] + ["days ≥ 1 mean ± sd"]
    rows = [[lbl, code] + [cells.get(d, "") for d in day_cols] + [later] for lbl, code, cells, later in body]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    lines = [fmt.format(*head), fmt.format(*["-" * w for w in widths])]
    last = None
    for r in rows:
        lines.append(fmt.format(*([r[0] if r[0] != last else ""] + r[1:])))
        last = r[0]
    return "\n".join(lines)


def _text_report(rep: Report) -> str:
    out = ["Robot-control and validation accuracy (%) from " + str(rep.db_path),
           "robot-control cells: mean ± sd over the day's runs (number of runs); * = session in progress", "",
           _text_table(rep), ""]
    if rep.calibration:
        out.append("Calibration + validation recording per day (minutes; reduction against day 0):")
        for c in rep.calibration:
            red = "" if c.reduction_pct is None else f", {c.reduction_pct:.0f} % less than day 0"
            out.append(f"  {c.participant} day {c.day_index}: {c.total_min:.2f} min ({c.calibration_min:.2f} calibration in "
                       f"{c.n_calibration_datasets} dataset(s), {c.validation_min:.2f} validation){red}")
        out.append("")
    for code, msg in rep.messages.items():
        out.append(f"NOTE {msg}")
    for n in rep.notes:
        out.append(f"note: {n}")
    return "\n".join(out).rstrip() + "\n"


def _img(data: bytes, alt: str, name: str) -> str:
    b64 = base64.b64encode(data).decode("ascii")
    return (f'<figure><img src="data:image/png;base64,{b64}" alt="{html.escape(alt)}" '
            f'data-file="{html.escape(name)}"><figcaption>{html.escape(alt)}</figcaption></figure>')


def _html_table(header: list[str], rows: list[list], cls: str = "") -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in header)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>'


CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;max-width:1250px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.6em 0 1.2em}th,td{border:1px solid #bbb;padding:.3em .6em;text-align:center}
th{background:#eef2f7}td:first-child,td:nth-child(2){text-align:left}caption{caption-side:top;text-align:left;
font-size:.92em;color:#444;padding-bottom:.4em;max-width:1100px}
img{max-width:100%;border:1px solid #ddd}figure{margin:1em 0}figcaption{font-size:.9em;color:#555}
.note{background:#fff6e0;border-left:4px solid #e0a800;padding:.4em .8em;margin:.4em 0}
.message{background:#fdecea;border-left:4px solid #d9534f;padding:.5em .8em;margin:.6em 0;font-weight:600}
code{background:#f3f3f3;padding:0 .2em}
"""


def _html(rep: Report, images: dict[str, tuple[bytes, str]]) -> str:
    e = html.escape
    parts = ["<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
             "<title>mi-teleop report</title>", f"<style>{CSS}</style></head><body>",
             "<h1>mi-teleop study report</h1>",
             f"<p>Database <code>{e(str(rep.db_path))}</code> (schema {rep.schema_version}, sha256 "
             f"<code>{rep.db_sha256[:16]}…</code>, opened read-only; "
             + ("unchanged" if rep.db_sha256 == rep.db_sha256_after else "changed by the app that has it open while "
                "it was read") + "), made "
             f"{e(datetime.now(timezone.utc).isoformat(timespec='seconds'))}. Participants: "
             f"{e(', '.join(rep.participants)) or '—'}.</p>"]
    for code, msg in rep.messages.items():
        parts.append(f"<p class='message' data-participant='{e(code)}'>{e(msg)}</p>")
    day_cols, body = _table_model(rep)
    if body:
        header = ["", "participant"] + [f"Day {d} (%)" for d in day_cols] + ["Days ≥ 1: mean ± sd (%)"]
        rows = [[lbl, code] + [cells.get(d, "") for d in day_cols] + [later] for lbl, code, cells, later in body]
        table = _html_table(header, rows, "main")
        cap = (TABLE_CAPTION + " Robot-control cells per day: mean ± sd over the day's runs (number of runs). "
               "* = the day's session is still in progress (its complete runs so far are included).")
        parts.append("<h2 id='table'>Accuracy per participant and day (Tables II/III)</h2>")
        parts.append(table.replace("<thead>", f"<caption>{e(cap)}</caption><thead>", 1))
        vrows = [[d.participant, d.day_index, d.validation_model_id if d.validation_model_id is not None else "—",
                  d.validation_model_kind or "—", d.validation_source, d.validation_windows or "—",
                  _pct(d.validation_accuracy), "—" if d.validation_kappa is None else f"{d.validation_kappa:.2f}"]
                 for d in rep.days]
        parts.append("<h3>Validation: which model</h3>")
        parts.append(_html_table(["participant", "day", "model", "kind", "source", "windows", "accuracy (%)", "kappa"],
                                 vrows))
    if rep.calibration:
        parts.append("<h2 id='calibration'>Calibration time per day</h2>")
        crow = [[c.participant, c.day_index, c.n_calibration_datasets, c.n_calibration_runs, f"{c.calibration_min:.2f}",
                 c.n_validation_runs, f"{c.validation_min:.2f}", f"{c.total_min:.2f}",
                 "—" if c.reduction_pct is None else f"{c.reduction_pct:.1f}",
                 "—" if c.calibration_reduction_pct is None else f"{c.calibration_reduction_pct:.1f}"]
                for c in rep.calibration]
        t = _html_table(["participant", "day", "calibration datasets", "calibration runs", "calibration (min)",
                         "validation runs", "validation (min)", "total (min)", "total: less than day 0 (%)",
                         "calibration: less than day 0 (%)"], crow)
        cap = ("Recorded minutes of the complete calibration and validation runs (recordings.n_samples / sfreq from "
               "the database rows, so a missing recording file changes nothing). The paper: 70 % less calibration "
               "data on later days (3 datasets instead of 10).")
        parts.append(t.replace("<thead>", f"<caption>{e(cap)}</caption><thead>", 1))
    for code in rep.participants:
        mine = [d for d in rep.days if d.participant == code]
        if not mine:
            continue
        parts.append(f"<h2 id='p-{e(code)}'>Participant {e(code)}</h2>")
        if code in rep.messages:
            parts.append(f"<p class='message'>{e(rep.messages[code])}</p>")
        for name in (f"accuracy_runs_{code}.png", f"decoded_{code}.png"):
            if name in images:
                parts.append(_img(images[name][0], images[name][1], name))
        for d in mine:
            name = f"confusion_{code}_day{d.day_index}.png"
            if name in images:
                parts.append(_img(images[name][0], images[name][1], name))
        rrow = [[r.day_index, r.run_number, r.block + 1, r.run + 1, r.attempt, r.status, r.run_id,
                 r.model_id if r.model_id is not None else "—", r.n_scored, r.n_correct, r.n_none,
                 _pct(r.accuracy), "yes" if r.included else "no"] for d in mine for r in d.runs]
        if rrow:
            parts.append("<details><summary>Robot runs</summary>")
            parts.append(_html_table(["day", "run", "session", "run in session", "attempt", "status", "run id", "model",
                                      "scored", "correct", "no decision", "accuracy (%)", "in the means"], rrow))
            parts.append("</details>")
    if rep.notes:
        parts.append("<h2 id='notes'>Notes</h2>")
        parts.extend(f"<p class='note'>{e(n)}</p>" for n in rep.notes)
    csvs = sorted(p.name for p in rep.files.values() if p.suffix == ".csv")
    parts.append("<p>Every number is also in the CSV files beside this page: "
                 + ", ".join(f"<code>{e(n)}</code>" for n in csvs) + ".</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def _write_outputs(rep: Report) -> None:
    out = rep.out_dir
    files = rep.files
    runs = rep.runs
    files["runs.csv"] = out / "runs.csv"
    _write_csv(files["runs.csv"], [
        "participant", "day_index", "session_id", "run_id", "run_number", "session_block", "run_in_block", "attempt",
        "status", "included", "accuracy", "stored_accuracy", "n_decisions", "n_scored", "n_correct", "n_no_decision",
        "model_id", "session_in_progress", "started_at"],
        [[r.participant, r.day_index, r.session_id, r.run_id, r.run_number, r.block + 1, r.run + 1, r.attempt,
          r.status, r.included, r.accuracy, r.stored_accuracy, r.n_decisions, r.n_scored, r.n_correct, r.n_none,
          r.model_id, r.session_in_progress, r.started_at] for r in runs])
    files["days.csv"] = out / "days.csv"
    _write_csv(files["days.csv"], [
        "participant", "day_index", "session_ids", "in_progress", "n_robot_runs", "robot_mean", "robot_sd",
        "robot_min", "robot_max", "validation_accuracy", "validation_kappa", "validation_windows",
        "validation_model_id", "validation_model_kind", "validation_source", "rests_after_runs", "n_planned_runs"],
        [[d.participant, d.day_index, " ".join(map(str, d.session_ids)), d.in_progress, d.n_robot_runs, d.robot_mean,
          d.robot_sd, min((r.accuracy for r in d.included_runs), default=None),
          max((r.accuracy for r in d.included_runs), default=None), d.validation_accuracy, d.validation_kappa,
          d.validation_windows, d.validation_model_id, d.validation_model_kind, d.validation_source,
          " ".join(str(int(x - 0.5)) for x in d.rests), d.n_slots]
         for d in rep.days])
    files["summary.csv"] = out / "summary.csv"
    _write_csv(files["summary.csv"], ["participant", "metric", "scope", "mean", "sd", "n"],
               [[s.participant, s.metric, s.scope, s.mean, s.sd, s.n] for s in rep.summaries])
    files["calibration.csv"] = out / "calibration.csv"
    _write_csv(files["calibration.csv"], [
        "participant", "day_index", "n_calibration_datasets", "n_calibration_runs", "calibration_min",
        "n_validation_runs", "validation_min", "total_min", "reduction_vs_day0_pct", "calibration_reduction_vs_day0_pct"],
        [[c.participant, c.day_index, c.n_calibration_datasets, c.n_calibration_runs, c.calibration_min,
          c.n_validation_runs, c.validation_min, c.total_min, c.reduction_pct, c.calibration_reduction_pct]
         for c in rep.calibration])
    for d in rep.days:
        name = f"confusion_robot_{d.participant}_day{d.day_index}.csv"
        files[name] = out / name
        _write_csv(files[name], ["cued \\ decoded"] + list(CLASSES) + [NONE_LABEL],
                   [[c] + row for c, row in zip(CLASSES, d.robot_confusion)])
        if d.validation_confusion:
            name = f"confusion_validation_{d.participant}_day{d.day_index}.csv"
            files[name] = out / name
            cls = d.validation_classes or list(CLASSES)
            _write_csv(files[name], [f"true \\ decoded (model {d.validation_model_id})"] + list(cls),
                       [[c] + list(row) for c, row in zip(cls, d.validation_confusion)])
    images: dict[str, tuple[bytes, str]] = {}
    for code in rep.participants:
        mine = [d for d in rep.days if d.participant == code]
        if any(d.n_robot_runs for d in mine):
            images[f"accuracy_runs_{code}.png"] = (accuracy_figure(code, mine), (
                f"{code}: robot-control accuracy per run and day (Figs. 2/3); dashed: rests between robot sessions; "
                "dotted: chance 25 %"))
            picks = pick_runs([r for d in mine for r in d.runs])
            images[f"decoded_{code}.png"] = (decoded_figure(code, picks), (
                f"{code}: decoded (orange) vs cued (blue) class over the run for the "
                + ", ".join(f"{lbl} (day {r.day_index} run {r.run_number}, {r.accuracy * 100:.1f} %)" for lbl, r in picks)
                + " robot run (Fig. 4)"))
        for d in mine:
            if d.n_robot_runs or d.validation_confusion:
                images[f"confusion_{code}_day{d.day_index}.png"] = (confusion_figure(d), (
                    f"{code} day {d.day_index}: confusion of the robot-control decisions (scored windows) and of "
                    f"the validation of model {d.validation_model_id if d.validation_model_id is not None else '—'}"))
    for name, (data, _alt) in images.items():
        files[name] = out / name
        files[name].write_bytes(data)
    files["report.txt"] = out / "report.txt"
    files["report.html"] = out / "report.html"
    files["report.txt"].write_text(rep.text(), encoding="utf-8")
    files["report.html"].write_text(_html(rep, images), encoding="utf-8")


def build_report(data_dir: str | Path, out_dir: str | Path, participant: str | None = None) -> Report:
    """Read the study database in ``data_dir`` (read-only) and write the report into ``out_dir``.

    Raises :class:`~app.storage.db.SchemaTooNewError` for a database of a newer app,
    :class:`~app.storage.db.DatabaseError` for a missing, damaged or foreign one, and
    :class:`ReportError` when ``out_dir`` cannot be written."""
    data_dir = Path(data_dir).expanduser()
    db_path = db_path_of(data_dir)
    data_dir = db_path.parent
    conn = connect_readonly(db_path)
    sha_before = file_sha256(db_path)
    notes: list[str] = []
    messages: dict[str, str] = {}
    try:
        conn.execute("BEGIN")  # one snapshot, even while an app writes
        version = _schema_version(conn, db_path)
        codes, days, calibration, found = collect(conn, data_dir, participant, notes, messages)
        conn.execute("COMMIT")
    except sqlite3.Error as e:
        raise sqlite_failure(db_path, e, writing=False) from e
    finally:
        conn.close()
    sha_after = file_sha256(db_path)
    if sha_after != sha_before:
        notes.append("the database file changed while the report was read (an app has it open and checkpointed); "
                     "the report is one consistent snapshot")
    rep = Report(data_dir=data_dir, out_dir=Path(out_dir), db_path=db_path, db_sha256=sha_before,
                 db_sha256_after=sha_after, schema_version=version, participants=codes, days=days,
                 calibration=calibration, summaries=_summaries(codes, days), notes=notes, messages=messages,
                 found=found)
    try:
        rep.out_dir.mkdir(parents=True, exist_ok=True)
        _write_outputs(rep)
    except OSError as e:
        raise ReportError(f"cannot write the report into {rep.out_dir}: {e}") from e
    return rep


# ----------------------------------------------------------------------------- command line


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "report", help="the paper's tables and figures (HTML, PNG, CSV) from the study database",
        description="Reads the study database read-only and writes the paper's Tables II/III (validation and "
        "robot-control accuracy per participant and day, mean ± sd), robot-control accuracy per run (Figs. 2/3), "
        "decoded vs cued commands of the best, median and worst run (Fig. 4), confusion matrices and the "
        "calibration time per day: report.html (self-contained), PNGs and CSVs of every number.")
    p.add_argument("--data-dir", metavar="DIR", default=None,
                   help=f"folder with the study database (default: {default_data_dir()}; or set MI_TELEOP_DATA_DIR)")
    p.add_argument("--participant", default=None, metavar="CODE", help="only this participant (default: all)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write the report into")
    return p


def run(args) -> int:
    data_dir = read_data_dir(args.data_dir)
    try:
        rep = build_report(data_dir, args.out, participant=args.participant)
    except (DatabaseError, ReportError) as e:
        print(f"report: {e}", file=sys.stderr)
        return 1
    print(f"report: {rep.html_path} (and {len(rep.files) - 1} more files in {rep.out_dir})")
    print(rep.text(), end="")
    return 0 if rep.found else 1
