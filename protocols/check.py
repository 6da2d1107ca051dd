"""``mi-teleop protocol check FILE [--json] [--seed N]``: validate a protocol and show its day plan.

Exit 0 with a summary (or ``--json``: the full plan, every run and cue) on stdout; exit 2 with
``FILE:LINE: FIELD: problem`` line(s) on stderr for an invalid or missing file. FILE is a path
or the name of a bundled protocol (``demo``, ``paper-day0``, ``paper-dayN``).

Run standalone as ``python -m protocols.check FILE``.
"""

from __future__ import annotations

import argparse
import json
import sys

from .argtypes import MAX_SEED, int_range
from .schedule import build_day, plan_to_dict, summary_text
from .schema import ProtocolError, bundled_protocols, load_protocol, resolve_protocol

__all__ = ["add_arguments", "run", "main", "resolve_protocol", "EXIT_OK", "EXIT_INVALID"]

EXIT_OK = 0
EXIT_INVALID = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "file", metavar="FILE", help="a protocol YAML file, or a bundled protocol: " + ", ".join(bundled_protocols())
    )
    parser.add_argument(
        "--json", action="store_true", help="print the whole day plan (phases, runs, cues, rests) as JSON"
    )
    parser.add_argument(
        "--seed",
        type=int_range(0, MAX_SEED),
        default=0,
        metavar="N",
        help="the day seed the cue orders are drawn from (default 0)",
    )


def run(args) -> int:
    try:
        path = resolve_protocol(args.file)
    except FileNotFoundError as e:
        print(f"protocol check: {e}", file=sys.stderr)
        return EXIT_INVALID
    try:
        protocol = load_protocol(path)
    except ProtocolError as e:
        for err in e.errors:
            print(str(err), file=sys.stderr)
        return EXIT_INVALID
    plan = build_day(protocol, args.seed)
    if args.json:
        json.dump(plan_to_dict(plan), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"{path}: valid")
        print(summary_text(plan))
    return EXIT_OK


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="mi-teleop protocol check", description="Validate a study-day protocol and show its plan."
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
