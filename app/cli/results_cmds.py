"""``mi-teleop report | export-bids | browse``: the result commands' options, messages and exit codes.

The work is done in the results room with plain arguments: :func:`app.results.report.build_report`,
:func:`app.results.bids_export.export_bids` and :func:`app.windows.browser_window.show_browser` (the
study browser). All three only read the data folder (no writer lock, nothing written there). Their
modules are imported when a command runs, so building the parser loads neither matplotlib, MNE nor Qt.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from app.paths import add_data_dir_argument, default_data_dir, read_data_dir

#: export-bids: 0 exported with nothing amiss, 1 problems, 2 usage
EXIT_OK, EXIT_PROBLEMS, EXIT_USAGE = 0, 1, 2
COMMANDS = ("report", "export-bids", "browse")


def add_parsers(sub) -> None:
    """The three result commands on the ``mi-teleop`` subparsers."""
    add_report_parser(sub)
    add_export_bids_parser(sub)
    add_browse_parser(sub)


def run(args) -> int:
    """Run the result command ``args.command`` (one of :data:`COMMANDS`)."""
    return {"report": run_report, "export-bids": run_export_bids, "browse": run_browse}[args.command](args)


# ---- report -----------------------------------------------------------------------------------
def add_report_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "report",
        help="the paper's tables and figures (HTML, PNG, CSV) from the study database",
        description="Reads the study database read-only and writes the paper's Tables II/III (validation and "
        "robot-control accuracy per participant and day, mean ± sd), robot-control accuracy per run (Figs. 2/3), "
        "decoded vs cued commands of the best, median and worst run (Fig. 4), confusion matrices and the "
        "calibration time per day: report.html (self-contained), PNGs and CSVs of every number.",
    )
    p.add_argument(
        "--data-dir",
        metavar="DIR",
        default=None,
        help=f"folder with the study database (default: {default_data_dir()}; or set MI_TELEOP_DATA_DIR)",
    )
    p.add_argument("--participant", default=None, metavar="CODE", help="only this participant (default: all)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write the report into")
    return p


def run_report(args) -> int:
    """Exit 0: written; 1: the database cannot be read, the report cannot be written, or the asked-for
    participant is not in the database (the report then says so)."""
    from app.results.report import ReportError, build_report
    from app.storage.db import DatabaseError

    data_dir = read_data_dir(args.data_dir)
    try:
        rep = build_report(data_dir, args.out, participant=args.participant)
    except (DatabaseError, ReportError) as e:
        print(f"report: {e}", file=sys.stderr)
        return 1
    print(f"report: {rep.html_path} (and {len(rep.files) - 1} more files in {rep.out_dir})")
    print(rep.text(), end="")
    return 0 if rep.found else 1


# ---- export-bids ------------------------------------------------------------------------------
def add_export_bids_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "export-bids",
        help="export the study as a BIDS-EEG dataset (MNE-BIDS)",
        description="Writes the study in the data folder as a BIDS-EEG dataset: one subject per participant, "
        "one session per day, one task per phase, the complete runs' recordings (copied byte for byte) "
        "with their cue events and the channel status from the signal check at each run's start. "
        "Nothing in the data folder is changed.",
    )
    add_data_dir_argument(p)
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="folder of the BIDS dataset to write")
    p.add_argument("--participant", default=None, metavar="CODE", help="export only this participant")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier export in --out")
    return p


def run_export_bids(args) -> int:
    """Exit 0: exported, nothing amiss; 1: problems (a run left out for a missing or changed file,
    a session still running, an unreadable database, nothing to export); 2: usage."""
    from app.results.bids_export import ExportError, UsageError, export_bids
    from app.storage.db import DatabaseError

    data_dir = read_data_dir(args.data_dir)
    try:
        report = export_bids(
            data_dir, args.out, participant=args.participant, overwrite=getattr(args, "overwrite", False)
        )
    except UsageError as e:
        print(f"export-bids: {e}", file=sys.stderr)
        return EXIT_USAGE
    except (ExportError, DatabaseError) as e:
        print(f"export-bids: {e}", file=sys.stderr)
        return EXIT_PROBLEMS
    print(report.summary())
    return EXIT_OK if report.ok else EXIT_PROBLEMS


# ---- browse -----------------------------------------------------------------------------------
def add_browse_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "browse",
        help="browse a study read-only: participants, days, sessions, runs, models, notes",
        description="Opens the study browser on a data folder. It only reads: the database, its "
        "recordings and models are left exactly as they are, even for a finished study.",
    )
    add_data_dir_argument(p)
    p.add_argument("--session", type=int, default=None, metavar="ID", help="select this session first")
    p.add_argument("--quit-after", type=float, default=None, metavar="S", help=argparse.SUPPRESS)
    p.add_argument("--screenshot", type=Path, default=None, metavar="PNG", help=argparse.SUPPRESS)
    return p


def run_browse(args) -> int:
    """Exit 1 when the study cannot be browsed (the message says why), else the window's exit code."""
    from app.results.browser_model import StudyBrowserError, StudyCatalog

    data_dir = read_data_dir(args.data_dir)
    try:
        catalog = StudyCatalog(data_dir)
    except StudyBrowserError as e:
        print(f"browse: {e}", file=sys.stderr)
        return 1
    from app.windows.browser_window import show_browser

    return show_browser(
        catalog,
        session=getattr(args, "session", None),
        quit_after=getattr(args, "quit_after", None),
        screenshot=getattr(args, "screenshot", None),
        warn=lambda message: print(f"browse: {message}", file=sys.stderr),
    )
