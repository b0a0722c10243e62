"""`kust validate DIR`: check a low-thrust solution directory against every GTOC4 rule."""

from __future__ import annotations

import json
import sys


def register(parser):
    """Validate a low-thrust solution directory (trajectory.csv + summary.json): re-integrate every interval
    with the validator's own propagator and check every GTOC4 rule. Exit code 0 when all rules pass,
    1 when any fails, 2 on a malformed file."""
    parser.add_argument("directory", metavar="DIR", help="solution directory holding trajectory.csv and summary.json")
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object")
    parser.add_argument("--bodies", metavar="FILE", help="asteroid file in the GTOC4 format to use instead of the shipped one "
                                                         "(Earth stays the GTOC4 Earth)")
    parser.set_defaults(func=_validate)


def _validate(args) -> int:
    from .ephemeris import Gtoc4Ephemeris
    from .validate import validate_solution

    lookup = Gtoc4Ephemeris(args.bodies) if args.bodies else None
    report = validate_solution(args.directory, body_lookup=lookup)
    if args.json:
        json.dump(report.as_dict(), sys.stdout, indent=2)
        print()
    else:
        print(report.format())
    return 0 if report.ok else 1
