"""The report's numbers: the study database read into plain dataclasses (no SQL here, no drawing).

:func:`collect_study` reads one read-only snapshot through :mod:`app.storage.report_queries` and
returns a :class:`StudyResults` that holds every value the report shows; :mod:`.figures` and
:mod:`.render` only format it. The choices (which runs count, which model's validation a day shows,
how run numbers and rests are placed) are described in :mod:`app.results.report`.
"""

from __future__ import annotations

import math
import statistics
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.paths import locate_database, stored_path
from app.storage import report_queries as Q
from app.storage.readonly import json_field as _json
from decoder.live_scores import live_accuracy
from drivers.eeg.recording import file_sha256
from protocols.markers import CLASSES

STEP_S = 1.0  #: one decision a second (decision k's window ends (k + 1) s after the first cue)
NONE_LABEL = "none"  #: the robot confusion's last column: windows without a decision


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
    #: that model's decoder (ATCNet, Riemann TS+LR, ensemble) and, when chosen, its fold scores
    validation_model_decoder: str | None = None
    #: what the day's model started from: a group model, the participant's pre-trained model, or
    #: "none (pre-trained from scratch)"; "—" when the day trained no model
    base_model: str = "—"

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


#: a cue later than this (ms) is drawn a frame late on a 60 Hz monitor
FRAME_MS = 1000.0 / 60.0


@dataclass
class CueTiming:
    """One run's stimulus timing: each cue's onset error (its marker's LSL time - its scheduled
    onset, ms), as the study app measured and stored them when the run ended."""

    participant: str
    day_index: int
    session_id: int
    run_id: int
    phase_kind: str
    phase_index: int
    block: int
    run: int
    attempt: int
    status: str
    errors_ms: list = field(repr=False)

    @property
    def n_cues(self) -> int:
        return len(self.errors_ms)

    def _pct(self, q: float) -> float | None:
        return float(np.percentile(self.errors_ms, q)) if self.errors_ms else None

    @property
    def median_ms(self) -> float | None:
        return self._pct(50)

    @property
    def p95_ms(self) -> float | None:
        return self._pct(95)

    @property
    def max_ms(self) -> float | None:
        return float(max(self.errors_ms)) if self.errors_ms else None

    @property
    def n_late(self) -> int:
        """Cues later than one 60 Hz frame (:data:`FRAME_MS`)."""
        return sum(1 for e in self.errors_ms if e > FRAME_MS)


@dataclass
class Summary:
    participant: str  #: a code, or "all" for the mean over participants
    metric: str  #: "validation" | "robot"
    scope: str  #: "day 0" | "days>=1" | "day N"
    mean: float | None
    sd: float | None
    n: int


@dataclass
class StudyResults:
    """Everything the report shows, read from one snapshot of the study database."""

    data_dir: Path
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
    found: bool  #: False when the asked-for participant is not in the database
    timing: list  #: CueTiming, every run with stored cue onset errors

    @property
    def runs(self) -> list:
        return [r for d in self.days for r in d.runs]


# ----------------------------------------------------------------------------- reading


def db_path_of(data_dir: str | Path) -> Path:
    return locate_database(data_dir)


def collect_study(data_dir: str | Path, participant: str | None = None) -> StudyResults:
    """Read the study database in ``data_dir`` (read-only, one snapshot) into a :class:`StudyResults`.

    Raises :class:`~app.storage.db.SchemaTooNewError` for a database of a newer app and
    :class:`~app.storage.db.DatabaseError` for a missing, damaged or foreign one."""
    data_dir = Path(data_dir).expanduser()
    db_path = db_path_of(data_dir)
    data_dir = db_path.parent
    notes: list[str] = []
    messages: dict[str, str] = {}
    with Q.snapshot(db_path) as (conn, version):
        sha_before = file_sha256(db_path)
        codes, days, calibration, found = collect(conn, data_dir, participant, notes, messages)
        timing = _cue_timing(conn, codes, version, notes)
    sha_after = file_sha256(db_path)
    if sha_after != sha_before:
        notes.append(
            "the database file changed while the report was read (an app has it open and checkpointed); "
            "the report is one consistent snapshot"
        )
    return StudyResults(
        data_dir=data_dir,
        db_path=db_path,
        db_sha256=sha_before,
        db_sha256_after=sha_after,
        schema_version=version,
        participants=codes,
        days=days,
        calibration=calibration,
        summaries=_summaries(codes, days),
        notes=notes,
        messages=messages,
        found=found,
        timing=timing,
    )


def _cue_timing(conn, codes, version: int, notes: list) -> list[CueTiming]:
    """Every run's stored cue onset errors, participant by participant, in study order."""
    if version < Q.CUE_TIMING_SCHEMA:
        notes.append(
            f"stimulus timing: not recorded in this database (schema {version}; the app stores each run's "
            f"cue onset errors since schema {Q.CUE_TIMING_SCHEMA})"
        )
        return []
    out: list[CueTiming] = []
    for code in codes:
        sessions = {int(s["id"]): s for s in Q.sessions_of(conn, code)}
        for r in Q.cue_timing_runs(conn, list(sessions), version):
            errors = [float(x) for x in _json(r["cue_onset_errors_ms"], []) if isinstance(x, (int, float))]
            out.append(
                CueTiming(
                    participant=code,
                    day_index=int(sessions[int(r["session_id"])]["day_index"]),
                    session_id=int(r["session_id"]),
                    run_id=int(r["id"]),
                    phase_kind=r["phase_kind"] or "",
                    phase_index=int(r["phase_index"]),
                    block=int(r["block"]),
                    run=int(r["run"]),
                    attempt=int(r["attempt"] or 0),
                    status=r["status"] or "",
                    errors_ms=errors,
                )
            )
    return out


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


_DECODER_LABELS = {"ATCNet": "ATCNet", "EEGNet": "EEGNet", "RiemannTS": "Riemann TS+LR", "ProbEnsemble": "ensemble"}


def decoder_label(model: dict | None) -> str | None:
    """The decoder of a registry row, e.g. ``Riemann TS+LR (auto: atcnet 41%, riemann 55%, ...)``."""
    if not model:
        return None
    arch = model.get("arch") or ""
    aligned = arch == "Aligned"
    if aligned:  # the network behind the participant's alignment matrix
        hp = model.get("hyperparameters")
        hp = hp if isinstance(hp, dict) else _json(hp, {})  # a registry row's dict or its JSON column
        inner = ((hp or {}).get("model") or {}).get("inner") or {}
        arch = inner.get("arch") or ""
    label = _DECODER_LABELS.get(arch, arch or "?") + (" (Euclidean-aligned)" if aligned else "")
    choice = (_json(model.get("metrics"), {}) or {}).get("decoder_choice")
    if isinstance(choice, dict) and isinstance(choice.get("mean_scores"), dict):
        scores = ", ".join(
            f"{k} {v:.0%}" for k, v in choice["mean_scores"].items() if isinstance(v, (int, float)) and math.isfinite(v)
        )
        label += f" (chosen on calibration folds: {scores})"
    return label


def _base_model(model: dict | None, sids, models: dict) -> str:
    """What the day's model (its robot runs' model, else the day's own) was fine-tuned from."""
    own = [m for m in models.values() if m.get("session_id") in sids]
    model = own[-1] if own else model
    if model is None:
        return "—"
    if model.get("session_id") not in sids:
        return f"— (the day trained no model; its robot runs used model {model['id']})"
    if model.get("kind") == "pretrained" or not model.get("parent_id"):
        return "none (pre-trained from scratch)"
    parent = models.get(model["parent_id"])
    if parent is None:
        return f"model {model['parent_id']}"
    group = (_json(parent.get("metrics"), {}) or {}).get("group")
    who = _json(parent.get("participants"), []) or []
    if group:
        return f"model {parent['id']} (group {group.get('name')}, {len(who)} participants)"
    return f"model {parent['id']} ({parent.get('kind')}, {'+'.join(who)})"


def _validation(model: dict | None) -> dict | None:
    if not model:
        return None
    val = (_json(model.get("metrics"), {}) or {}).get("validation")
    return val if isinstance(val, dict) else None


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
    """(participants, days, calibration, found) from the database connection of :func:`Q.snapshot`."""
    all_codes = Q.participant_codes(conn)
    if participant is not None:
        if participant not in all_codes:
            messages[participant] = f"no participant {participant!r} in this database" + (
                f" (participants: {', '.join(all_codes)})" if all_codes else " (it has none)"
            )
            return [], [], [], False
        codes = [participant]
    else:
        codes = all_codes
    models = Q.models(conn)
    recordings = Q.recordings(conn)
    days: list[DayResult] = []
    calibration: list[CalibrationDay] = []
    for code in codes:
        sessions = Q.sessions_of(conn, code)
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
            messages[code] = _no_robot_runs_message(code, [r for d in mine for r in d.runs])
        _reductions(code, calibration)
    return codes, days, calibration, True


def _no_robot_runs_message(code: str, robot: list[RunResult]) -> str:
    counts = Counter(r.status for r in robot)
    detail = ", ".join(f"{n} {s}" for s, n in sorted(counts.items())) if robot else "none recorded"
    unscored = sum(1 for r in robot if r.status == "complete" and not r.included)
    return (
        f"{code}: no complete robot runs with scored decisions, so there is no robot-control "
        f"accuracy and nothing to plot (robot runs: {detail}"
        + (f"; {unscored} complete without scored decisions" if unscored else "")
        + ")"
    )


def _reductions(code: str, calibration: list[CalibrationDay]) -> None:
    """Fill in the participant's later days' reduction of recorded minutes against day 0."""
    day0 = next((c for c in calibration if c.participant == code and c.day_index == 0), None)
    for c in calibration:
        if c.participant != code or c.day_index == 0 or day0 is None:
            continue
        if day0.total_min > 0:
            c.reduction_pct = (1.0 - c.total_min / day0.total_min) * 100.0
        if day0.calibration_min > 0:
            c.calibration_reduction_pct = (1.0 - c.calibration_min / day0.calibration_min) * 100.0


def _day_runs(conn, code, day, day_sessions, recordings) -> tuple[list[RunResult], list[float], int]:
    """(robot runs of the day numbered across its sessions, rest positions, planned runs)."""
    runs: list[RunResult] = []
    rests: list[float] = []
    offset = 0
    for s in day_sessions:
        robot = Q.robot_runs(conn, s["id"])
        if not robot:
            continue
        if offset:
            rests.append(offset + 0.5)  # a new session on the same day
        layout = _robot_layout(s, robot)
        anchors = Q.first_cue_samples(conn, [r["recording_id"] for r in robot])
        for phase_index in sorted(layout):
            blocks, per = layout[phase_index]
            rests.extend(offset + k * per + 0.5 for k in range(1, blocks))
            for r in (x for x in robot if x["phase_index"] == phase_index):
                runs.append(
                    _run(
                        conn,
                        code,
                        day,
                        s,
                        r,
                        offset + r["block"] * per + r["run"] + 1,
                        anchors.get(r["recording_id"]),
                        recordings,
                    )
                )
            offset += blocks * per
    return runs, rests, offset


def _validation_model(code, day, sids, included: list[RunResult], models, notes) -> tuple[dict | None, str]:
    """(model, source) whose validation the day shows: the model the day's robot runs used, else
    the day's own trained model."""
    used = Counter(r.model_id for r in included if r.model_id is not None)
    source, model = "none", None
    if used:
        mid = used.most_common(1)[0][0]
        model, source = models.get(mid), "robot runs' model"
        if len(used) > 1:
            notes.append(
                f"{code} day {day}: the robot runs used models {', '.join(map(str, sorted(used)))}; the "
                f"validation column shows model {mid} (used by most runs)"
            )
        if model is not None and model.get("session_id") is not None and model["session_id"] not in sids:
            notes.append(
                f"{code} day {day}: the robot runs used model {mid}, trained in session {model['session_id']} "
                "(another day); its validation accuracy is from that day's validation dataset"
            )
    if model is None:
        own = [m for m in models.values() if m.get("session_id") in sids and (m.get("status") or "ok") == "ok"]
        if own:
            model, source = own[-1], "day's trained model"
    return model, source


def _day(conn, data_dir, code, day, day_sessions, models, recordings, notes) -> DayResult:
    sids = [int(s["id"]) for s in day_sessions]
    in_progress = any((s.get("status") or "open") == "open" for s in day_sessions)
    if in_progress:
        open_ids = [str(s["id"]) for s in day_sessions if (s.get("status") or "open") == "open"]
        notes.append(
            f"{code} day {day}: session {', '.join(open_ids)} "
            "is still in progress (not ended); its complete runs so far are included"
        )
    runs, rests, n_slots = _day_runs(conn, code, day, day_sessions, recordings)
    for r in runs:
        if r.status == "complete" and not r.included:
            notes.append(
                f"{code} day {day} run {r.run_number} (run id {r.run_id}) is complete but has no scored "
                "decisions: left out of the means"
            )
        if r.included and r.stored_accuracy is not None and abs(r.stored_accuracy - r.accuracy) > 1e-9:
            notes.append(
                f"{code} day {day} run {r.run_number}: the accuracy stored at the end of the run "
                f"({r.stored_accuracy:.1%}) differs from the one recomputed from its decisions "
                f"({r.accuracy:.1%}); the report uses the recomputed one"
            )
    included = [r for r in runs if r.included]
    mean, sd = _mean_sd(r.accuracy for r in included)
    model, source = _validation_model(code, day, sids, included, models, notes)
    val = _validation(model)
    if model is not None and val is None:
        notes.append(f"{code} day {day}: model {model['id']} has no stored validation (no validation dataset)")
    return DayResult(
        participant=code,
        day_index=day,
        session_ids=sids,
        in_progress=in_progress,
        runs=runs,
        robot_mean=mean,
        robot_sd=sd,
        n_robot_runs=len(included),
        validation_accuracy=_float(val.get("balanced_accuracy")) if val else None,
        validation_kappa=_float(val.get("kappa")) if val else None,
        validation_windows=val.get("n_windows") if val else None,
        validation_model_id=model["id"] if model else None,
        validation_model_kind=model["kind"] if model else None,
        validation_source=source if val else "none",
        validation_confusion=val.get("confusion") if val else None,
        validation_classes=list(val.get("classes") or CLASSES) if val else None,
        robot_confusion=_robot_confusion(included),
        rests=rests,
        n_slots=n_slots,
        validation_model_decoder=decoder_label(model),
        base_model=_base_model(model, sids, models),
    )


def _float(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(f) else f


def _run(conn, code, day, session, r, number, anchor, recordings) -> RunResult:
    rows = Q.decisions(conn, r["id"])
    rec = recordings.get(r["recording_id"]) or {}
    sfreq = float(rec.get("sfreq") or 250.0)
    times = _decision_times(rows, anchor, sfreq)
    acc, n_scored, n_correct, n_none = live_accuracy(
        (d["cued"], d["cls"], bool(d["scored"])) for d in rows if d["cued"] is not None
    )
    schedule = [
        (float(c["onset"]), float(c["duration"]), c["cls"])
        for c in _json(r.get("schedule"), [])
        if isinstance(c, dict) and {"onset", "duration", "cls"} <= set(c)
    ]
    return RunResult(
        participant=code,
        day_index=day,
        session_id=int(session["id"]),
        run_id=int(r["id"]),
        phase_index=int(r["phase_index"]),
        block=int(r["block"]),
        run=int(r["run"]),
        attempt=int(r["attempt"] or 0),
        status=r["status"] or "",
        run_number=number,
        included=r["status"] == "complete" and acc is not None,
        accuracy=acc,
        stored_accuracy=_float(r.get("robot_accuracy")),
        n_decisions=len(rows),
        n_scored=n_scored,
        n_correct=n_correct,
        n_none=n_none,
        model_id=r.get("model_id"),
        session_in_progress=(session.get("status") or "open") == "open",
        started_at=r.get("started_at"),
        decisions=[(t, d["cued"], d["cls"], bool(d["scored"])) for t, d in zip(times, rows)],
        schedule=schedule,
    )


def _calibration(conn, data_dir, code, day, day_sessions, recordings, notes) -> CalibrationDay:
    sids = [int(s["id"]) for s in day_sessions]
    rows = Q.calibration_runs(conn, sids)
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
        notes.append(
            f"{code} day {day}: {len(missing)} of the {len(rows)} calibration/validation recording files are "
            f"missing (e.g. {missing[0]}); the minutes come from the database rows (n_samples / sfreq) and "
            "the accuracies from the stored decisions and metrics, so the report is unaffected"
        )
    return CalibrationDay(
        code,
        day,
        minutes["calibration"],
        minutes["validation"],
        counts["calibration"],
        counts["validation"],
        len(datasets),
        None,
        None,
    )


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
        for scope in sorted((k for k in per_scope if k.startswith("day ")), key=lambda k: int(k.split()[1])) + [
            "days>=1"
        ]:
            vals = per_scope.get(scope, [])
            m, s = _mean_sd(vals)
            out.append(Summary("all", metric, scope, m, s, len(vals)))
    return out
