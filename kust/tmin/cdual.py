"""Complex dual numbers (CDNAD, Petukhov & Sung 2021): z = a + eps b with complex a, b and eps^2 = 0.

The dual part carries an exact first derivative through any chain of elementary operations; the
complex parts allow a second, independent derivative by complex step (evaluate at x + i h, take
Im(.)/h). Used together they give the mixed second derivatives the costate equations and the
shooting Jacobian need (docs/tmin_models.md):

    f(CDual(x + 1j*h, 1.0))  ->  .a = f(x + ih)       Im(.a)/h = f'(x)
                                 .b = f'(x + ih)      Im(.b)/h = f''(x)

Two forms live here:
- ``CDual``: a small Python number type (works on numpy complex scalars or arrays), for tests, for
  checking derivatives and for code that is not hot;
- ``d_*`` numba functions on (value, derivative) pairs of complex numbers, the same arithmetic in a
  form the compiled right-hand sides inline (``dynamics.accel_dual`` is written with them).
"""

from __future__ import annotations

import cmath

import numpy as np
from numba import njit


class CDual:
    """a + eps b, a and b complex (scalars or numpy arrays of the same shape)."""

    __slots__ = ("a", "b")
    __array_priority__ = 1000

    def __init__(self, a, b=0.0):
        self.a = np.asarray(a, dtype=complex) if isinstance(a, np.ndarray) else complex(a)
        self.b = np.asarray(b, dtype=complex) if isinstance(b, np.ndarray) else complex(b)

    @staticmethod
    def _lift(x):
        return x if isinstance(x, CDual) else CDual(x, 0.0)

    def __repr__(self):
        return f"CDual({self.a!r}, {self.b!r})"

    def __add__(self, o):
        o = self._lift(o)
        return CDual(self.a + o.a, self.b + o.b)

    __radd__ = __add__

    def __sub__(self, o):
        o = self._lift(o)
        return CDual(self.a - o.a, self.b - o.b)

    def __rsub__(self, o):
        return self._lift(o) - self

    def __neg__(self):
        return CDual(-self.a, -self.b)

    def __mul__(self, o):
        o = self._lift(o)
        return CDual(self.a * o.a, self.a * o.b + self.b * o.a)

    __rmul__ = __mul__

    def __truediv__(self, o):
        o = self._lift(o)
        return CDual(self.a / o.a, (self.b * o.a - self.a * o.b) / (o.a * o.a))

    def __rtruediv__(self, o):
        return self._lift(o) / self

    def __pow__(self, n):
        if isinstance(n, CDual):
            return exp(n * log(self))
        return CDual(self.a**n, n * self.a ** (n - 1) * self.b)


def _fn(f, df):
    def g(x):
        if not isinstance(x, CDual):
            return f(x)
        return CDual(f(x.a), df(x.a) * x.b)
    return g


def _np(name):
    return getattr(np, name)


sqrt = _fn(np.sqrt, lambda a: 0.5 / np.sqrt(a))
sin = _fn(np.sin, np.cos)
cos = _fn(np.cos, lambda a: -np.sin(a))
exp = _fn(np.exp, np.exp)
log = _fn(np.log, lambda a: 1.0 / a)
tan = _fn(np.tan, lambda a: 1.0 / np.cos(a) ** 2)


def derivative(f, x):
    """f'(x) by one dual evaluation (x real or complex)."""
    return f(CDual(x, 1.0)).b


def second_derivative(f, x, h=1e-30):
    """f''(x) for real x: dual part for the first derivative, complex step for the second."""
    return (f(CDual(complex(x, h), 1.0)).b).imag / h


# --- the same arithmetic on (value, derivative) pairs, for numba -----------------------------------


@njit(cache=True, inline="always")
def d_mul(a, da, b, db):
    return a * b, a * db + da * b


@njit(cache=True, inline="always")
def d_div(a, da, b, db):
    return a / b, (da * b - a * db) / (b * b)


@njit(cache=True, inline="always")
def d_sqrt(a, da):
    s = cmath.sqrt(a)
    return s, 0.5 * da / s


@njit(cache=True, inline="always")
def d_pow(a, da, n):
    """(a + eps da)^n for a real exponent n."""
    v = a**n
    return v, n * v / a * da


@njit(cache=True, inline="always")
def d_sin(a, da):
    return cmath.sin(a), cmath.cos(a) * da


@njit(cache=True, inline="always")
def d_cos(a, da):
    return cmath.cos(a), -cmath.sin(a) * da
