"""UTC -> TT -> TDB, with the assumptions stated.

Assumptions (all of them):
- UTC is given as an ISO-8601 calendar date and time (``2021-09-18T12:00:00``, optional ``Z``), on or
  after 1972-01-01, when UTC took its present form with integer leap seconds. Earlier dates raise.
- TAI - UTC comes from the leap-second table below (IERS Bulletin C). It ends with the leap second of
  2017-01-01 (TAI - UTC = 37 s); no leap second has been announced since, and dates after the table's
  end are assumed to keep the last value. A future leap second would make later epochs 1 s off.
- TT = TAI + 32.184 s exactly.
- TDB - TT is the usual two-term periodic approximation 0.001657 s sin g + 0.000014 s sin 2g with
  g = 357.53 deg + 0.98560028 deg/day (JD_TT - 2451545.0): accurate to a few tens of microseconds,
  ample for lunar ephemeris look-ups (the Moon moves ~1 m in 1 ms).
- The leap second itself (23:59:60) is not representable; seconds must be in [0, 60).

The paper's Table 1 fits better with TT computed without leap seconds (UTC + 32.184 s) than with TDB
(docs/tmin_models.md; a hypothesis). ``epoch_jd(..., scale="paper")`` gives that epoch so the
comparison can be made explicitly; ``scale="tdb"`` is the physically correct one and the default.
"""

from __future__ import annotations

import math
import re
from datetime import datetime, timezone

from ..errors import InputError

# (year, month, day) from which TAI - UTC takes the value, seconds.
LEAP_SECONDS = (
    ((1972, 1, 1), 10), ((1972, 7, 1), 11), ((1973, 1, 1), 12), ((1974, 1, 1), 13), ((1975, 1, 1), 14),
    ((1976, 1, 1), 15), ((1977, 1, 1), 16), ((1978, 1, 1), 17), ((1979, 1, 1), 18), ((1980, 1, 1), 19),
    ((1981, 7, 1), 20), ((1982, 7, 1), 21), ((1983, 7, 1), 22), ((1985, 7, 1), 23), ((1988, 1, 1), 24),
    ((1990, 1, 1), 25), ((1991, 1, 1), 26), ((1992, 7, 1), 27), ((1993, 7, 1), 28), ((1994, 7, 1), 29),
    ((1996, 1, 1), 30), ((1997, 7, 1), 31), ((1999, 1, 1), 32), ((2006, 1, 1), 33), ((2009, 1, 1), 34),
    ((2012, 7, 1), 35), ((2015, 7, 1), 36), ((2017, 1, 1), 37),
)
TT_MINUS_TAI = 32.184
"""TT - TAI, s (exact by definition)."""
JD_UNIX_EPOCH = 2440587.5
SCALES = ("tdb", "tt", "paper")

_ISO = re.compile(r"^(\d{4})-(\d{2})-(\d{2})[T ](\d{2}):(\d{2})(?::(\d{2}(?:\.\d*)?))?Z?$")


def parse_utc(text: str) -> datetime:
    """A timezone-aware UTC datetime from ISO text; raises InputError naming what was expected."""
    m = _ISO.match(text.strip()) if isinstance(text, str) else None
    if m is None:
        raise InputError(f"utc: expected an ISO date-time like 2021-09-18T12:00:00, got {text!r}")
    y, mo, d, hh, mi = (int(m.group(k)) for k in range(1, 6))
    sec = float(m.group(6) or 0.0)
    if not 0.0 <= sec < 60.0:
        raise InputError(f"utc: expected seconds in [0, 60), got {sec}")
    try:
        base = datetime(y, mo, d, hh, mi, tzinfo=timezone.utc)
    except ValueError as exc:
        raise InputError(f"utc: {exc}: got {text!r}") from None
    if base.year < 1972:
        raise InputError(f"utc: expected a date on or after 1972-01-01 (integer leap seconds), got {text!r}")
    return base.replace(microsecond=0), sec


def tai_minus_utc(dt: datetime) -> float:
    """TAI - UTC in seconds at a UTC datetime (table above; the last value is kept after 2017)."""
    key = (dt.year, dt.month, dt.day)
    val = None
    for start, secs in LEAP_SECONDS:
        if key >= start:
            val = secs
    if val is None:
        raise InputError(f"utc: no leap-second value before 1972-01-01, got {dt.isoformat()}")
    return float(val)


def _jd_utc(dt: datetime, sec: float) -> float:
    return JD_UNIX_EPOCH + (dt.timestamp() + sec) / 86400.0


def tdb_minus_tt(jd_tt: float) -> float:
    """TDB - TT, seconds (two-term approximation, |error| < 3e-5 s)."""
    g = math.radians(357.53 + 0.98560028 * (jd_tt - 2451545.0))
    return 0.001657 * math.sin(g) + 0.000014 * math.sin(2.0 * g)


def epoch_jd(utc: str, scale: str = "tdb") -> float:
    """Julian date of a UTC epoch in the requested scale.

    scale: "tdb" (TT + periodic term), "tt" (UTC + TAI-UTC + 32.184 s), or "paper" (UTC + 32.184 s:
    TT without leap seconds, the paper's apparent time argument; a hypothesis, see module doc).
    """
    if scale not in SCALES:
        raise InputError(f"time scale: expected one of {', '.join(SCALES)}, got {scale!r}")
    dt, sec = parse_utc(utc)
    jd_utc = _jd_utc(dt, sec)
    if scale == "paper":
        return jd_utc + TT_MINUS_TAI / 86400.0
    jd_tt = jd_utc + (tai_minus_utc(dt) + TT_MINUS_TAI) / 86400.0
    if scale == "tt":
        return jd_tt
    return jd_tt + tdb_minus_tt(jd_tt) / 86400.0
