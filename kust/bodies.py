"""GTOC4 bodies: the shipped asteroid file, Earth, and their ephemerides.

Elements are J2000 heliocentric ecliptic; states come out in km and km/s; epochs are MJD.
Each asteroid row carries its own osculating epoch (one row differs from the rest) and it is honoured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np
from numba import njit, prange

from . import constants as C
from .elements import PARALLEL_THRESHOLD, perifocal_basis, state_from_basis
from .errors import InputError, UnknownBodyError

EARTH = "EARTH"
_FIELDS = ("name", "epoch_mjd", "a_au", "e", "i_deg", "lan_deg", "argp_deg", "m_deg")


class BodyFileError(InputError):
    """A malformed body file: the message names the file, line and field."""


@dataclass(frozen=True)
class BodySet:
    """A set of bodies on Keplerian orbits about the Sun.

    names: tuple of n names; epoch_mjd: (n,) osculating epochs; elements: (n, 5) of
    (a km, e, i rad, lan rad, argp rad); m0: (n,) mean anomaly at epoch (rad); n_rad_s: (n,) mean motion.
    """

    names: tuple
    epoch_mjd: np.ndarray
    elements: np.ndarray
    m0: np.ndarray
    mu: float = C.MU_SUN
    source: str = ""
    _index: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        if not self._index:
            self._index.update({nm: k for k, nm in enumerate(self.names)})
        object.__setattr__(self, "_n_rad_day", np.sqrt(self.mu / self.elements[:, 0] ** 3) * C.DAY)
        p, q = perifocal_basis(self.elements[:, 2], self.elements[:, 3], self.elements[:, 4])
        object.__setattr__(self, "_p", np.ascontiguousarray(p))
        object.__setattr__(self, "_q", np.ascontiguousarray(q))

    def __len__(self):
        return len(self.names)

    def index(self, names) -> np.ndarray:
        """Row indices of ``names`` (a str or a sequence); raises KeyError naming the unknown body."""
        if isinstance(names, str):
            names = [names]
        lookup = self._index
        try:
            return np.fromiter(map(lookup.__getitem__, names), dtype=np.int64, count=len(names))
        except (KeyError, TypeError):
            bad = next(nm for nm in names if not isinstance(nm, str) or nm not in lookup)
            raise UnknownBodyError(f"unknown body {bad!r} (expected {self.describe()})") from None

    def describe(self) -> str:
        """What names this set holds, for error messages."""
        earth = EARTH in self._index
        n = len(self) - (1 if earth else 0)
        where = f" of {self.source}" if self.source else ""
        return f"EARTH or one of the {n} asteroids{where}" if earth else f"one of the {n} names{where}"

    def __contains__(self, name) -> bool:
        return name in self._index

    def state_at(self, idx, mjd):
        """States ``(r, v)`` (n, 3) of rows ``idx`` at epochs ``mjd`` (broadcast together)."""
        idx = np.asarray(idx, dtype=np.int64)
        mjd = np.asarray(mjd, dtype=np.float64)
        n = np.broadcast_shapes(idx.shape, mjd.shape)
        n = int(np.prod(n)) if n else 1
        if idx.size not in (1, n) or mjd.size not in (1, n):
            raise ValueError(f"expected idx and mjd that broadcast together, got shapes {idx.shape} and {mjd.shape}")
        if ((idx < 0) | (idx >= len(self))).any():
            raise IndexError(f"expected row indices in [0, {len(self)}), got {idx.min()}..{idx.max()}")
        r = np.empty((n, 3))
        v = np.empty((n, 3))
        kernel = _states_parallel if n >= PARALLEL_THRESHOLD else _states_serial
        kernel(self.elements, self._p, self._q, self.m0, self._n_rad_day, self.epoch_mjd, idx.ravel(), mjd.ravel(), self.mu, r, v)
        return r, v


@njit(cache=True)
def _state_row(el, p, q, m0, nday, epoch, idx, mjd, k, mu, r, v):
    j = idx[0] if idx.shape[0] == 1 else idx[k]
    t = mjd[0] if mjd.shape[0] == 1 else mjd[k]
    ma = m0[j] + nday[j] * (t - epoch[j])
    state_from_basis(el[j, 0], el[j, 1], p[j], q[j], ma, mu, r[k], v[k])


@njit(cache=True)
def _states_serial(el, p, q, m0, nday, epoch, idx, mjd, mu, r, v):
    for k in range(r.shape[0]):
        _state_row(el, p, q, m0, nday, epoch, idx, mjd, k, mu, r, v)


@njit(cache=True, parallel=True)
def _states_parallel(el, p, q, m0, nday, epoch, idx, mjd, mu, r, v):
    for k in prange(r.shape[0]):
        _state_row(el, p, q, m0, nday, epoch, idx, mjd, k, mu, r, v)


def _parse_float(text, path, lineno, fieldname):
    try:
        x = float(text)
    except ValueError:
        raise BodyFileError(f"{path}:{lineno}: field {fieldname!r}: expected a number, got {text!r}") from None
    if not math.isfinite(x):
        raise BodyFileError(f"{path}:{lineno}: field {fieldname!r}: expected a finite number, got {text!r}")
    return x


def parse_asteroid_file(path) -> BodySet:
    """Read a GTOC4-format asteroid file.

    Lines starting with '#' and blank lines are skipped; each other line holds
    ``'NAME' epoch_mjd a_au e i_deg lan_deg argp_deg m_deg``.
    Raises BodyFileError naming the file, line and field on any malformed content.
    """
    path = Path(path)
    names, rows = [], []
    seen = {}
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise BodyFileError(f"{path}:{line}: expected UTF-8 text, got byte {exc.object[exc.start]:#04x}") from None
    for lineno, line in enumerate(text.split("\n"), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != len(_FIELDS):
            what = f"{len(_FIELDS) - len(parts)} missing" if len(parts) < len(_FIELDS) else f"{len(parts) - len(_FIELDS)} extra"
            raise BodyFileError(f"{path}:{lineno}: expected {len(_FIELDS)} fields {_FIELDS}, got {len(parts)} ({what})")
        name = parts[0].strip("'\"")
        if not name:
            raise BodyFileError(f"{path}:{lineno}: field 'name': expected a non-empty name, got {parts[0]!r}")
        if name in seen or name.upper() == EARTH:
            why = f"duplicate of line {seen[name]}" if name in seen else "reserved for Earth"
            raise BodyFileError(f"{path}:{lineno}: field 'name': {name!r} is {why}")
        seen[name] = lineno
        vals = [_parse_float(t, path, lineno, f) for t, f in zip(parts[1:], _FIELDS[1:])]
        epoch, a, e, inc, lan, argp, m = vals
        if not a > 0:
            raise BodyFileError(f"{path}:{lineno}: field 'a_au': expected a > 0, got {a!r}")
        if not 0 <= e < 1:
            raise BodyFileError(f"{path}:{lineno}: field 'e': expected 0 <= e < 1, got {e!r}")
        if not 0 <= inc <= 180:
            raise BodyFileError(f"{path}:{lineno}: field 'i_deg': expected 0 <= i <= 180, got {inc!r}")
        names.append(name)
        rows.append(vals)
    if not rows:
        raise BodyFileError(f"{path}: no bodies found (expected lines of {_FIELDS})")
    arr = np.array(rows, dtype=np.float64)
    deg = math.pi / 180.0
    elements = np.column_stack([arr[:, 1] * C.AU, arr[:, 2], arr[:, 3] * deg, arr[:, 4] * deg, arr[:, 5] * deg])
    return BodySet(tuple(names), arr[:, 0].copy(), elements, arr[:, 6] * deg, C.MU_SUN, str(path))


def asteroid_file() -> Path:
    """Path of the shipped GTOC4 asteroid file."""
    return Path(str(resources.files("kust") / "data" / "gtoc4_asteroids.txt"))


@lru_cache(maxsize=1)
def load_gtoc4() -> BodySet:
    """The 1436 GTOC4 asteroids shipped with kust."""
    return parse_asteroid_file(asteroid_file())


@lru_cache(maxsize=1)
def earth() -> BodySet:
    """Earth from the official GTOC4 elements (epoch 54000 MJD)."""
    E = C.EARTH_ELEMENTS
    deg = math.pi / 180.0
    el = np.array([[E["a_au"] * C.AU, E["e"], E["i_deg"] * deg, E["lan_deg"] * deg, E["argp_deg"] * deg]])
    return BodySet((EARTH,), np.array([E["epoch_mjd"]]), el, np.array([E["m_deg"] * deg]), C.MU_SUN, "GTOC4 Earth")


@lru_cache(maxsize=1)
def gtoc4_with_earth() -> BodySet:
    """Earth (row 0) followed by the 1436 asteroids: one table for mixed lookups."""
    a, e = load_gtoc4(), earth()
    return BodySet(
        e.names + a.names,
        np.concatenate([e.epoch_mjd, a.epoch_mjd]),
        np.concatenate([e.elements, a.elements]),
        np.concatenate([e.m0, a.m0]),
        C.MU_SUN,
        a.source,
    )


def state(names, mjd):
    """Heliocentric ecliptic J2000 states of GTOC4 bodies.

    names: a name or a sequence of names ("EARTH" is Earth); mjd: scalar or array. Names and epochs are
    broadcast together. Returns ``(r, v)``, arrays (n, 3) in km and km/s.
    """
    table = gtoc4_with_earth()
    return table.state_at(table.index(names), mjd)
