"""The report's files: HTML, text and CSV written from the collected data (no SQL, no matplotlib here).

:class:`Report` is the collected :class:`~.collect.StudyResults` plus where it was written;
:func:`write_report` writes the CSVs of every number, the figures' PNGs (drawn by :mod:`.figures`,
handed in as bytes), ``report.txt`` (:meth:`Report.text`) and the self-contained ``report.html``
(the PNGs as base64 data URIs).
"""

from __future__ import annotations

import base64
import csv
import html
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from app.results.report.collect import FRAME_MS, NONE_LABEL, StudyResults
from protocols.markers import CLASSES

TABLE_CAPTION = (
    "Accuracy (%) as the paper's Tables II/III: mean per-class recall. Validation: the accuracy stored "
    "with the model the day's robot runs used (models.metrics.validation, on the balanced windows of the "
    "validation dataset that model was validated on when trained; on a day without robot runs the day's "
    "own trained model). Robot control: mean over the day's complete robot runs of each run's accuracy, "
    "recomputed from its decision rows with scored = 1 (the first window of each cue excluded; a window "
    "without a decision counts as wrong). 'Days ≥ 1': mean ± sd over the participant's later days "
    "(Table III); 'All participants': mean ± sd over participants. sd: population (ddof = 0), as the paper."
)


TIMING_CAPTION = (
    "Stimulus timing per run: each cue's onset error is its marker's LSL time (the moment the cue was drawn "
    "into the participant window) minus its scheduled onset on the LSL clock, as the study app measured it and "
    "stored it with the run (runs.cue_onset_errors_ms). The monitor shows it at its next refresh (a "
    f"photodiode measures that last step). Late: cues later than one 60 Hz frame ({FRAME_MS:.1f} ms)."
)
TIMING_HEADER = ["participant", "day", "phase", "run", "attempt", "status", "cues", "median (ms)", "p95 (ms)"]
TIMING_HEADER += ["max (ms)", f"late > {FRAME_MS:.1f} ms"]


class ReportError(RuntimeError):
    """The report cannot be made (the output folder cannot be written, ...)."""


@dataclass
class Report(StudyResults):
    """The collected study (every field of :class:`~.collect.StudyResults`) and the report's files."""

    out_dir: Path
    files: dict = field(default_factory=dict)  #: name -> path of every file written

    @classmethod
    def of(cls, results: StudyResults, out_dir: str | Path) -> Report:
        return cls(**vars(results), out_dir=Path(out_dir))

    @property
    def html_path(self) -> Path:
        return self.out_dir / "report.html"

    def text(self) -> str:
        return _text_report(self)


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
    for metric, label, attr in (
        ("validation", "Validation", "validation_accuracy"),
        ("robot", "Robot control", "robot_mean"),
    ):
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
    out = [
        "Robot-control and validation accuracy (%) from " + str(rep.db_path),
        "robot-control cells: mean ± sd over the day's runs (number of runs); * = session in progress",
        "",
        _text_table(rep),
        "",
    ]
    if rep.calibration:
        out.append("Calibration + validation recording per day (minutes; reduction against day 0):")
        for c in rep.calibration:
            red = "" if c.reduction_pct is None else f", {c.reduction_pct:.0f} % less than day 0"
            out.append(
                f"  {c.participant} day {c.day_index}: {c.total_min:.2f} min ({c.calibration_min:.2f} calibration in "
                f"{c.n_calibration_datasets} dataset(s), {c.validation_min:.2f} validation){red}"
            )
        out.append("")
    if rep.timing:
        errors = [x for t in rep.timing for x in t.errors_ms]
        late = sum(t.n_late for t in rep.timing)
        worst = max(errors) if errors else None
        out.append(
            f"Stimulus timing: {len(errors)} cues in {len(rep.timing)} runs, worst onset error {_ms(worst)} ms, "
            f"{late} later than {FRAME_MS:.1f} ms (per run: stimulus_timing.csv)"
        )
        out.append("")
    for msg in rep.messages.values():
        out.append(f"NOTE {msg}")
    for n in rep.notes:
        out.append(f"note: {n}")
    return "\n".join(out).rstrip() + "\n"


def _img(data: bytes, alt: str, name: str) -> str:
    b64 = base64.b64encode(data).decode("ascii")
    return (
        f'<figure><img src="data:image/png;base64,{b64}" alt="{html.escape(alt)}" '
        f'data-file="{html.escape(name)}"><figcaption>{html.escape(alt)}</figcaption></figure>'
    )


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


def _html_head(rep: Report) -> list[str]:
    e = html.escape
    return [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<title>mi-teleop report</title>",
        f"<style>{CSS}</style></head><body>",
        "<h1>mi-teleop study report</h1>",
        f"<p>Database <code>{e(str(rep.db_path))}</code> (schema {rep.schema_version}, sha256 "
        f"<code>{rep.db_sha256[:16]}…</code>, opened read-only; "
        + (
            "unchanged"
            if rep.db_sha256 == rep.db_sha256_after
            else "changed by the app that has it open while it was read"
        )
        + "), made "
        f"{e(datetime.now(UTC).isoformat(timespec='seconds'))}. Participants: "
        f"{e(', '.join(rep.participants)) or '—'}.</p>",
    ]


def _html_tables(rep: Report) -> list[str]:
    """The accuracy table (Tables II/III), which model each day's validation is of, and the calibration time."""
    e = html.escape
    parts = []
    day_cols, body = _table_model(rep)
    if body:
        header = ["", "participant"] + [f"Day {d} (%)" for d in day_cols] + ["Days ≥ 1: mean ± sd (%)"]
        rows = [[lbl, code] + [cells.get(d, "") for d in day_cols] + [later] for lbl, code, cells, later in body]
        table = _html_table(header, rows, "main")
        cap = (
            TABLE_CAPTION + " Robot-control cells per day: mean ± sd over the day's runs (number of runs). "
            "* = the day's session is still in progress (its complete runs so far are included)."
        )
        parts.append("<h2 id='table'>Accuracy per participant and day (Tables II/III)</h2>")
        parts.append(table.replace("<thead>", f"<caption>{e(cap)}</caption><thead>", 1))
        vrows = [
            [
                d.participant,
                d.day_index,
                d.validation_model_id if d.validation_model_id is not None else "—",
                d.validation_model_kind or "—",
                d.validation_model_decoder or "—",
                d.validation_source,
                d.validation_windows or "—",
                _pct(d.validation_accuracy),
                "—" if d.validation_kappa is None else f"{d.validation_kappa:.2f}",
                d.base_model,
            ]
            for d in rep.days
        ]
        parts.append("<h3>Validation: which model</h3>")
        parts.append(
            _html_table(
                [
                    "participant",
                    "day",
                    "model",
                    "kind",
                    "decoder",
                    "source",
                    "windows",
                    "accuracy (%)",
                    "kappa",
                    "base model",
                ],
                vrows,
            )
        )
    if rep.calibration:
        parts.append("<h2 id='calibration'>Calibration time per day</h2>")
        crow = [
            [
                c.participant,
                c.day_index,
                c.n_calibration_datasets,
                c.n_calibration_runs,
                f"{c.calibration_min:.2f}",
                c.n_validation_runs,
                f"{c.validation_min:.2f}",
                f"{c.total_min:.2f}",
                "—" if c.reduction_pct is None else f"{c.reduction_pct:.1f}",
                "—" if c.calibration_reduction_pct is None else f"{c.calibration_reduction_pct:.1f}",
            ]
            for c in rep.calibration
        ]
        t = _html_table(
            [
                "participant",
                "day",
                "calibration datasets",
                "calibration runs",
                "calibration (min)",
                "validation runs",
                "validation (min)",
                "total (min)",
                "total: less than day 0 (%)",
                "calibration: less than day 0 (%)",
            ],
            crow,
        )
        cap = (
            "Recorded minutes of the complete calibration and validation runs (recordings.n_samples / sfreq from "
            "the database rows, so a missing recording file changes nothing). The paper: 70 % less calibration "
            "data on later days (3 datasets instead of 10)."
        )
        parts.append(t.replace("<thead>", f"<caption>{e(cap)}</caption><thead>", 1))
    return parts


def _ms(v) -> str:
    return "—" if v is None else f"{v:.2f}"


def _timing_rows(rep: Report) -> list[list]:
    return [
        [
            t.participant,
            t.day_index,
            t.phase_kind,
            f"{t.block + 1}.{t.run + 1}",
            t.attempt,
            t.status,
            t.n_cues,
            _ms(t.median_ms),
            _ms(t.p95_ms),
            _ms(t.max_ms),
            t.n_late,
        ]
        for t in rep.timing
    ]


def _html_timing(rep: Report) -> list[str]:
    """The stimulus-timing table: one row per run with stored cue onset errors."""
    if not rep.timing:
        return []
    t = _html_table(TIMING_HEADER, _timing_rows(rep), cls="timing")
    return [
        "<h2 id='timing'>Stimulus timing</h2>",
        t.replace("<thead>", f"<caption>{html.escape(TIMING_CAPTION)}</caption><thead>", 1),
    ]


def _html_participant(rep: Report, code: str, images: dict[str, tuple[bytes, str]]) -> list[str]:
    """The participant's section: its figures and its robot runs."""
    e = html.escape
    mine = [d for d in rep.days if d.participant == code]
    if not mine:
        return []
    parts = [f"<h2 id='p-{e(code)}'>Participant {e(code)}</h2>"]
    if code in rep.messages:
        parts.append(f"<p class='message'>{e(rep.messages[code])}</p>")
    for name in (f"accuracy_runs_{code}.png", f"decoded_{code}.png", f"calibration_{code}.png"):
        if name in images:
            parts.append(_img(images[name][0], images[name][1], name))
    for d in mine:
        name = f"confusion_{code}_day{d.day_index}.png"
        if name in images:
            parts.append(_img(images[name][0], images[name][1], name))
    rrow = [
        [
            r.day_index,
            r.run_number,
            r.block + 1,
            r.run + 1,
            r.attempt,
            r.status,
            r.run_id,
            r.model_id if r.model_id is not None else "—",
            r.n_scored,
            r.n_correct,
            r.n_none,
            _pct(r.accuracy),
            "yes" if r.included else "no",
        ]
        for d in mine
        for r in d.runs
    ]
    if rrow:
        parts.append("<details><summary>Robot runs</summary>")
        parts.append(
            _html_table(
                [
                    "day",
                    "run",
                    "session",
                    "run in session",
                    "attempt",
                    "status",
                    "run id",
                    "model",
                    "scored",
                    "correct",
                    "no decision",
                    "accuracy (%)",
                    "in the means",
                ],
                rrow,
            )
        )
        parts.append("</details>")
    return parts


def _html(rep: Report, images: dict[str, tuple[bytes, str]]) -> str:
    e = html.escape
    parts = _html_head(rep)
    for code, msg in rep.messages.items():
        parts.append(f"<p class='message' data-participant='{e(code)}'>{e(msg)}</p>")
    parts.extend(_html_tables(rep))
    for code in rep.participants:
        parts.extend(_html_participant(rep, code, images))
    parts.extend(_html_timing(rep))
    if rep.notes:
        parts.append("<h2 id='notes'>Notes</h2>")
        parts.extend(f"<p class='note'>{e(n)}</p>" for n in rep.notes)
    csvs = sorted(p.name for p in rep.files.values() if p.suffix == ".csv")
    parts.append(
        "<p>Every number is also in the CSV files beside this page: "
        + ", ".join(f"<code>{e(n)}</code>" for n in csvs)
        + ".</p>"
    )
    parts.append("</body></html>")
    return "\n".join(parts)


def _write_tables(rep: Report) -> None:
    """The CSVs: runs, days, summary, calibration and the confusion matrices per day."""
    out = rep.out_dir
    files = rep.files
    runs = rep.runs
    files["runs.csv"] = out / "runs.csv"
    _write_csv(
        files["runs.csv"],
        [
            "participant",
            "day_index",
            "session_id",
            "run_id",
            "run_number",
            "session_block",
            "run_in_block",
            "attempt",
            "status",
            "included",
            "accuracy",
            "stored_accuracy",
            "n_decisions",
            "n_scored",
            "n_correct",
            "n_no_decision",
            "model_id",
            "session_in_progress",
            "started_at",
        ],
        [
            [
                r.participant,
                r.day_index,
                r.session_id,
                r.run_id,
                r.run_number,
                r.block + 1,
                r.run + 1,
                r.attempt,
                r.status,
                r.included,
                r.accuracy,
                r.stored_accuracy,
                r.n_decisions,
                r.n_scored,
                r.n_correct,
                r.n_none,
                r.model_id,
                r.session_in_progress,
                r.started_at,
            ]
            for r in runs
        ],
    )
    files["days.csv"] = out / "days.csv"
    _write_csv(
        files["days.csv"],
        [
            "participant",
            "day_index",
            "session_ids",
            "in_progress",
            "n_robot_runs",
            "robot_mean",
            "robot_sd",
            "robot_min",
            "robot_max",
            "validation_accuracy",
            "validation_kappa",
            "validation_windows",
            "validation_model_id",
            "validation_model_kind",
            "validation_source",
            "rests_after_runs",
            "n_planned_runs",
            "validation_model_decoder",
        ],
        [
            [
                d.participant,
                d.day_index,
                " ".join(map(str, d.session_ids)),
                d.in_progress,
                d.n_robot_runs,
                d.robot_mean,
                d.robot_sd,
                min((r.accuracy for r in d.included_runs), default=None),
                max((r.accuracy for r in d.included_runs), default=None),
                d.validation_accuracy,
                d.validation_kappa,
                d.validation_windows,
                d.validation_model_id,
                d.validation_model_kind,
                d.validation_source,
                " ".join(str(int(x - 0.5)) for x in d.rests),
                d.n_slots,
                d.validation_model_decoder,
            ]
            for d in rep.days
        ],
    )
    files["summary.csv"] = out / "summary.csv"
    _write_csv(
        files["summary.csv"],
        ["participant", "metric", "scope", "mean", "sd", "n"],
        [[s.participant, s.metric, s.scope, s.mean, s.sd, s.n] for s in rep.summaries],
    )
    files["calibration.csv"] = out / "calibration.csv"
    _write_csv(
        files["calibration.csv"],
        [
            "participant",
            "day_index",
            "n_calibration_datasets",
            "n_calibration_runs",
            "calibration_min",
            "n_validation_runs",
            "validation_min",
            "total_min",
            "reduction_vs_day0_pct",
            "calibration_reduction_vs_day0_pct",
        ],
        [
            [
                c.participant,
                c.day_index,
                c.n_calibration_datasets,
                c.n_calibration_runs,
                c.calibration_min,
                c.n_validation_runs,
                c.validation_min,
                c.total_min,
                c.reduction_pct,
                c.calibration_reduction_pct,
            ]
            for c in rep.calibration
        ],
    )
    files["stimulus_timing.csv"] = out / "stimulus_timing.csv"
    _write_csv(
        files["stimulus_timing.csv"],
        ["participant", "day_index", "session_id", "run_id", "phase_kind", "phase_index", "block", "run"]
        + ["attempt", "status", "n_cues", "median_ms", "p95_ms", "max_ms", "n_later_than_frame", "onset_errors_ms"],
        [
            [
                t.participant,
                t.day_index,
                t.session_id,
                t.run_id,
                t.phase_kind,
                t.phase_index,
                t.block,
                t.run,
                t.attempt,
                t.status,
                t.n_cues,
                t.median_ms,
                t.p95_ms,
                t.max_ms,
                t.n_late,
                " ".join(f"{x:.3f}" for x in t.errors_ms),
            ]
            for t in rep.timing
        ],
    )
    for d in rep.days:
        name = f"confusion_robot_{d.participant}_day{d.day_index}.csv"
        files[name] = out / name
        _write_csv(
            files[name],
            ["cued \\ decoded"] + list(CLASSES) + [NONE_LABEL],
            [[c] + row for c, row in zip(CLASSES, d.robot_confusion)],
        )
        if d.validation_confusion:
            name = f"confusion_validation_{d.participant}_day{d.day_index}.csv"
            files[name] = out / name
            cls = d.validation_classes or list(CLASSES)
            _write_csv(
                files[name],
                [f"true \\ decoded (model {d.validation_model_id})"] + list(cls),
                [[c] + list(row) for c, row in zip(cls, d.validation_confusion)],
            )


def write_report(rep: Report, images: dict[str, tuple[bytes, str]]) -> None:
    """Write the report into ``rep.out_dir`` (made when missing) and list every file in ``rep.files``:
    the CSVs, the PNGs (``images``: name -> (PNG bytes, caption)), ``report.txt`` and ``report.html``.
    :class:`ReportError` when the folder cannot be written."""
    try:
        rep.out_dir.mkdir(parents=True, exist_ok=True)
        _write_tables(rep)
        for name, (data, _alt) in images.items():
            rep.files[name] = rep.out_dir / name
            rep.files[name].write_bytes(data)
        rep.files["report.txt"] = rep.out_dir / "report.txt"
        rep.files["report.html"] = rep.out_dir / "report.html"
        rep.files["report.txt"].write_text(rep.text(), encoding="utf-8")
        rep.files["report.html"].write_text(_html(rep, images), encoding="utf-8")
    except OSError as e:
        raise ReportError(f"cannot write the report into {rep.out_dir}: {e}") from e
