"""Projection ``proj_S(P) = {y in R^|S| : exists z, (y, z) in P}`` onto coordinates ``S``.

Two methods, chosen by the case:

* **vertex projection** (bounded sets whose vertices are known, or with many rows or more
  than two coordinates to eliminate): project the vertices, take the hull;
* **Fourier–Motzkin elimination** (unbounded sets, or one or two coordinates to eliminate
  from at most 60 rows, as in the pre-set of a small system): equalities are used first to
  substitute variables away exactly; then each remaining variable ``z_j`` is eliminated by
  pairing every row with positive coefficient with every row with negative coefficient,
  followed by a minimal-representation pass so that the row count stays small.

The result is a minimal representation in canonical row order, so it does not depend on the
order of the input rows.
"""

from __future__ import annotations

import numpy as np

from .errors import EmptySetError, InvalidInputError
from .polytope import Polytope
from .redundancy import minimal_hrep


def _parse_dims(P: Polytope, dims) -> list[int]:
    dims = [int(d) for d in np.atleast_1d(dims)]
    if not dims:
        raise InvalidInputError("project needs at least one coordinate")
    if len(set(dims)) != len(dims):
        raise InvalidInputError(f"project: repeated coordinates in {dims}")
    if min(dims) < 0 or max(dims) >= P.dim:
        raise InvalidInputError(f"project: coordinates {dims} out of range for dimension {P.dim}")
    return dims


def project(P: Polytope, dims, method: str | None = None) -> Polytope:
    """Projection of ``P`` onto the coordinates ``dims`` (see module docstring).

    ``method`` is ``"vertex"``, ``"fourier-motzkin"`` or ``None`` (choose by the case).
    """
    dims = _parse_dims(P, dims)
    if P.is_empty:
        return Polytope.empty(len(dims))
    if method is None:
        eliminated = P.dim - len(dims)
        rows = len(P._raw_h()[1])
        if P._V is not None and P._bounded:
            method = "vertex"
        elif not P.is_bounded or (eliminated <= 2 and rows <= 60):
            method = "fourier-motzkin"   # FM pairs grow with rows^2: only for few rows
        else:
            method = "vertex"
    if method == "vertex":
        return Polytope.from_vertices(P.vertices[:, dims], tol=P.tol)
    if method != "fourier-motzkin":
        raise InvalidInputError(f"unknown projection method {method!r}")
    return _fourier_motzkin(P, dims)


def _fourier_motzkin(P: Polytope, dims: list[int]) -> Polytope:
    tol = P.tol
    A, b, Ae, be = P._minimal()
    n = P.dim
    order = dims + [j for j in range(n) if j not in dims]
    A, Ae = A[:, order], Ae[:, order]
    k = len(dims)
    # 1. Substitute eliminated variables through the equalities (Gauss-Jordan on z columns).
    Ae, be = Ae.copy(), be.copy()
    A, b = A.copy(), b.copy()
    ncols = n
    for row in range(len(be)):
        z = Ae[row, k:ncols]
        if z.size == 0:
            continue
        j = int(np.argmax(np.abs(z)))
        if abs(z[j]) <= tol.absolute:
            continue
        col = k + j
        piv = Ae[row] / Ae[row, col]
        pb = be[row] / Ae[row, col]
        A, b = A - np.outer(A[:, col], piv), b - A[:, col] * pb
        others = np.arange(len(be)) != row
        coef = Ae[others, col]
        Ae[others], be[others] = Ae[others] - np.outer(coef, piv), be[others] - coef * pb
        Ae[row], be[row] = 0.0, 0.0
        A[:, col] = 0.0
        Ae[:, col] = 0.0
    keep_eq = np.linalg.norm(Ae, axis=1) > tol.absolute
    Ae, be = Ae[keep_eq][:, :k], be[keep_eq]
    # 2. Fourier-Motzkin on the remaining eliminated columns.
    cols = [c for c in range(k, n) if np.any(np.abs(A[:, c]) > tol.absolute)]
    Z = A
    for c in cols:
        pos = Z[:, c] > tol.absolute
        neg = Z[:, c] < -tol.absolute
        zero = ~pos & ~neg
        rows_A = [Z[zero]]
        rows_b = [b[zero]]
        if pos.any() and neg.any():
            Pp, bp = Z[pos] / Z[pos, c][:, None], b[pos] / Z[pos, c]
            Nn, bn = Z[neg] / -Z[neg, c][:, None], b[neg] / -Z[neg, c]
            rows_A.append((Pp[:, None, :] + Nn[None, :, :]).reshape(-1, Z.shape[1]))
            rows_b.append((bp[:, None] + bn[None, :]).ravel())
        Z = np.vstack(rows_A)
        b = np.concatenate(rows_b)
        Z[:, c] = 0.0
        if len(b):
            try:
                Am, bm, Aem, bem = minimal_hrep(Z, b, None, None, tol)
            except EmptySetError:
                return Polytope.empty(k)
            Z, b = Am, bm
            if len(bem):
                # implicit equalities found: keep them as inequality pairs for the next steps
                Z = np.vstack([Z, Aem, -Aem])
                b = np.r_[b, bem, -bem]
    A_out = Z[:, :k] if len(b) else np.zeros((0, k))
    res = Polytope(A_out, b, Ae if len(be) else None, be if len(be) else None, tol=tol)
    res._minimal()
    return res
