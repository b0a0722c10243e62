"""Small sub-commands of `kust` that need no package of their own."""

from __future__ import annotations

import json

import numpy as np

from . import bodies
from .errors import InputError


def register_ephem(parser):
    """Print the heliocentric J2000 ecliptic state (km, km/s) of a GTOC4 body at an epoch (MJD)."""
    parser.add_argument("name", help="body name as in the asteroid file, or EARTH")
    parser.add_argument("mjd", type=float, help="epoch, MJD")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=_ephem)


def _ephem(args) -> int:
    if not np.isfinite(args.mjd):
        raise InputError(f"mjd: expected a finite epoch, got {args.mjd}")
    r, v = bodies.state(args.name, args.mjd)
    r, v = r[0], v[0]
    if args.json:
        print(json.dumps({"body": args.name, "mjd": args.mjd, "r_km": r.tolist(), "v_kms": v.tolist()}))
    else:
        print(f"{args.name} at MJD {args.mjd:.6f} (heliocentric J2000 ecliptic)")
        print("r_km  " + " ".join(f"{x:+.6f}" for x in r))
        print("v_kms " + " ".join(f"{x:+.9f}" for x in v))
    return 0
