"""Linear algebra of the shooting core: equilibrated LU factorisations of dense and sparse Jacobians."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sps
import scipy.sparse.linalg as spla


def _equilibration(J):
    """Row scales rs (max |J_ij| over j) and column scales cs of diag(1/rs) J (max over i); zeros -> 1."""
    if sps.issparse(J):
        A = abs(J)
        rs = np.asarray(A.max(axis=1).todense()).ravel().astype(float)
        rs[rs == 0] = 1.0
        Ar = sps.diags(1.0 / rs) @ A
        cs = np.asarray(Ar.max(axis=0).todense()).ravel().astype(float)
    else:
        A = np.abs(J)
        rs = np.max(A, axis=1)
        rs[rs == 0] = 1.0
        cs = np.max(A / rs[:, None], axis=0)
    cs[cs == 0] = 1.0
    return rs, cs


def factorize(J) -> Callable[[np.ndarray], np.ndarray]:
    """A solver x = J^-1 b for the square Jacobian J, after row and column equilibration
    (J~ = diag(1/r) J diag(1/c) with the row maxima r, then the column maxima c of the result, as the
    unknowns and residuals of a shooting problem span many decades).

    Dense J: LU with partial pivoting (``scipy.linalg.lu_factor``); any ``scipy.sparse`` matrix: sparse LU
    (``scipy.sparse.linalg.splu`` of J~ in CSC form). The returned function takes b of shape (n,) or (n, k).
    Raises ``np.linalg.LinAlgError`` when J is singular (a zero pivot) or not finite, and ``ValueError``
    when it is not square."""
    if sps.issparse(J):
        J = sps.csr_matrix(J, dtype=float)
    else:
        J = np.asarray(J, dtype=float)
        if J.ndim != 2:
            raise ValueError(f"factorize: expected a 2-D matrix, got shape {J.shape}")
    n, m = J.shape
    if n != m:
        raise ValueError(f"factorize: expected a square matrix, got shape {J.shape}")
    data = J.data if sps.issparse(J) else J
    if not np.all(np.isfinite(data)):
        raise np.linalg.LinAlgError("factorize: the matrix has non-finite entries")
    rs, cs = _equilibration(J)
    if sps.issparse(J):
        Je = sps.csc_matrix(sps.diags(1.0 / rs) @ J @ sps.diags(1.0 / cs))
        try:
            lu = spla.splu(Je)
        except RuntimeError as exc:  # "Factor is exactly singular"
            raise np.linalg.LinAlgError(f"factorize: singular matrix ({exc})") from None
        if not np.all(lu.U.diagonal() != 0):
            raise np.linalg.LinAlgError("factorize: singular matrix (zero pivot)")

        def solve(b):
            b = np.asarray(b, dtype=float)
            x = lu.solve(b / (rs if b.ndim == 1 else rs[:, None]))
            return x / (cs if b.ndim == 1 else cs[:, None])
    else:
        Je = J / rs[:, None] / cs[None, :]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", sla.LinAlgWarning)  # an exact zero pivot: raised below instead
            lu, piv = sla.lu_factor(Je, check_finite=False)
        d = np.diagonal(lu)
        if not np.all(d != 0):
            raise np.linalg.LinAlgError(f"factorize: singular matrix (zero pivot {int(np.argmin(np.abs(d)))})")

        def solve(b):
            b = np.asarray(b, dtype=float)
            x = sla.lu_solve((lu, piv), b / (rs if b.ndim == 1 else rs[:, None]), check_finite=False)
            return x / (cs if b.ndim == 1 else cs[:, None])
    return solve
