"""``mi-teleop report``: the paper's tables and figures from the study database (no Qt).

Three steps, one module each: :mod:`.collect` reads the database (read-only, one snapshot, through
the queries of :mod:`app.storage.report_queries`) into plain dataclasses that hold every value the
report shows; :mod:`.figures` draws the PNGs from them (matplotlib, no SQL); :mod:`.render` writes
the HTML, text and CSV files (no SQL, no matplotlib). :func:`build_report` runs the three; the
command line (``add_parser``/``run``) is in :mod:`app.cli.results_cmds`.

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

from pathlib import Path

from app.results.report.collect import (
    NONE_LABEL,
    STEP_S,
    CalibrationDay,
    DayResult,
    RunResult,
    StudyResults,
    Summary,
    collect_study,
    db_path_of,
)
from app.results.report.figures import (
    CHANCE,
    DEFAULT_IMAGERY,
    DPI,
    PNG_SIZES,
    accuracy_figure,
    confusion_figure,
    decoded_figure,
    decoded_png_size,
    pick_runs,
    report_figures,
)
from app.results.report.render import TABLE_CAPTION, Report, ReportError, write_report

__all__ = [
    "CHANCE",
    "DEFAULT_IMAGERY",
    "DPI",
    "NONE_LABEL",
    "PNG_SIZES",
    "STEP_S",
    "TABLE_CAPTION",
    "CalibrationDay",
    "DayResult",
    "Report",
    "ReportError",
    "RunResult",
    "StudyResults",
    "Summary",
    "accuracy_figure",
    "build_report",
    "collect_study",
    "confusion_figure",
    "db_path_of",
    "decoded_figure",
    "decoded_png_size",
    "pick_runs",
    "report_figures",
    "write_report",
]


def build_report(data_dir: str | Path, out_dir: str | Path, participant: str | None = None) -> Report:
    """Read the study database in ``data_dir`` (read-only) and write the report into ``out_dir``.

    Raises :class:`~app.storage.db.SchemaTooNewError` for a database of a newer app,
    :class:`~app.storage.db.DatabaseError` for a missing, damaged or foreign one, and
    :class:`ReportError` when ``out_dir`` cannot be written."""
    rep = Report.of(collect_study(data_dir, participant), out_dir)
    write_report(rep, report_figures(rep))
    return rep
