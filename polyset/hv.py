"""Conversions between H- and V-representation through cddlib, validated.

H-representation ``{x : A x <= b, Ae x = be}``; V-representation
``conv(V) + cone(R) + span(L)`` (vertices, rays, lines).

cddlib in floating point can return a wrong set without complaint (seen on the quadcopter
x-subsystem invariant-set iteration), so no conversion is trusted as it stands:

* rows are normalized before cdd sees them (:func:`polyset.tolerance.normalize_rows`);
* every vertex must satisfy every inequality, every ray the homogeneous ones, to tolerance;
* every inequality of a minimal H-representation must be *supported*: at least ``d``
  vertices/rays lie on it (``d`` = dimension of the set), otherwise it is not a facet of the
  returned vertex set and the two representations describe different sets.

When validation fails the conversion is retried with cdd's other row order, and for bounded
sets small enough the exact rational engine (:mod:`polyset.exact`) is used; if none of these
produce a validated answer, :class:`NumericalError` is raised. Nothing is invented.
"""

from __future__ import annotations

from math import comb

import cdd
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from .errors import NumericalError
from .exact import MAX_SUBSETS, exact_vertices
from .tolerance import Tolerance, normalize_rows, resolve


def _unique_rows(V: np.ndarray, tol: Tolerance) -> np.ndarray:
    if len(V) <= 1:
        return V
    keep = []
    for v in V:
        if not any(np.max(np.abs(v - w)) <= tol.bound(np.max(np.abs(w))) for w in keep):
            keep.append(v)
    return np.array(keep)


def _cdd_generators(A, b, Ae, be, row_order):
    mat = cdd.matrix_from_array(
        np.vstack([np.c_[b, -A], np.c_[be, -Ae]]) if len(be) else np.c_[b, -A],
        lin_set=set(range(len(b), len(b) + len(be))),
        rep_type=cdd.RepType.INEQUALITY,
    )
    poly = cdd.polyhedron_from_matrix(mat, row_order=row_order)
    gen = cdd.copy_generators(poly)
    G = np.array(gen.array, dtype=float).reshape(-1, A.shape[1] + 1)
    lines = sorted(gen.lin_set)
    is_line = np.zeros(len(G), bool)
    is_line[lines] = True
    vert = (G[:, 0] > 0.5) & ~is_line
    ray = (G[:, 0] <= 0.5) & ~is_line
    return G[vert, 1:], G[ray, 1:], G[is_line, 1:]


def validate_vertices(A, b, Ae, be, V, R, L, tol: Tolerance, full_check: bool = True) -> bool:
    """Whether ``(V, R, L)`` satisfy ``A x <= b, Ae x = be`` and support every row of ``A``.

    ``A`` is expected row-normalized and minimal when ``full_check`` is set.
    """
    if len(V) == 0:
        return False
    eps = tol.bound(np.max(np.abs(b), initial=1.0))
    if np.any(V @ A.T - b > eps):
        return False
    if len(be) and np.any(np.abs(V @ Ae.T - be) > eps):
        return False
    for D in (R, L):
        if len(D):
            Dn = D / np.linalg.norm(D, axis=1, keepdims=True)
            if np.any(Dn @ A.T > eps):
                return False
            if len(L) and D is L and np.any(Dn @ A.T < -eps):
                return False
    if full_check and len(A):
        tight = np.abs(V @ A.T - b) <= eps  # (k, m)
        support = tight.sum(axis=0)
        if len(R):
            Rn = R / np.linalg.norm(R, axis=1, keepdims=True)
            support = support + (np.abs(Rn @ A.T) <= eps).sum(axis=0)
        dim = A.shape[1] - (np.linalg.matrix_rank(Ae) if len(be) else 0) - len(L)
        if np.any(support < max(dim, 1)):
            return False
    return True


def h_to_v(A, b, Ae=None, be=None, tol: Tolerance | None = None):
    """Vertices, rays and lines of ``{A x <= b, Ae x = be}`` (``A`` minimal, rows normalized).

    Returns ``(V, R, L)``; ``V`` is empty for an empty set.
    """
    tol = resolve(tol)
    n = A.shape[1]
    Ae = np.zeros((0, n)) if Ae is None else Ae
    be = np.zeros(0) if be is None else be
    A, b, _ = normalize_rows(A, b, tol)
    if len(be):
        Ae, be, _ = normalize_rows(Ae, be, tol)
    errors = []
    for order in (cdd.RowOrderType.LEX_MIN, cdd.RowOrderType.MAX_INDEX):
        try:
            V, R, L = _cdd_generators(A, b, Ae, be, order)
        except (RuntimeError, ValueError) as exc:  # cdd: "Numerical inconsistency" etc.
            errors.append(str(exc))
            continue
        V = _unique_rows(V, tol)
        if validate_vertices(A, b, Ae, be, V, R, L, tol):
            return V, R, L
        errors.append(f"row order {order.name}: vertices failed validation")
    if not len(be) and len(b) and comb(len(b), n) <= MAX_SUBSETS:
        Vq = exact_vertices(A, b)
        V = np.array([[float(x) for x in v] for v in Vq]).reshape(-1, n)
        if len(V) and validate_vertices(A, b, Ae, be, V, np.zeros((0, n)), np.zeros((0, n)), tol):
            return V, np.zeros((0, n)), np.zeros((0, n))
        errors.append("exact enumeration: no validated vertex set")
    raise NumericalError("H->V conversion failed validation: " + "; ".join(errors))


def v_to_h(V, tol: Tolerance | None = None):
    """Minimal H-representation ``(A, b, Ae, be)`` of ``conv(V)`` (rows normalized)."""
    tol = resolve(tol)
    V = np.asarray(V, float)
    k, n = V.shape
    errors = []
    try:
        mat = cdd.matrix_from_array(np.c_[np.ones(k), V], rep_type=cdd.RepType.GENERATOR)
        poly = cdd.polyhedron_from_matrix(mat)
        ine = cdd.copy_inequalities(poly)
        H = np.array(ine.array, dtype=float).reshape(-1, n + 1)
        lin = np.zeros(len(H), bool)
        lin[sorted(ine.lin_set)] = True
        A, b = -H[~lin, 1:], H[~lin, 0]
        Ae, be = -H[lin, 1:], H[lin, 0]
        keep = np.linalg.norm(A, axis=1) > tol.absolute
        A, b = A[keep], b[keep]
        A, b, _ = normalize_rows(A, b, tol)
        if len(be):
            Ae, be, _ = normalize_rows(Ae, be, tol)
        if validate_vertices(A, b, Ae, be, V, np.zeros((0, n)), np.zeros((0, n)), tol,
                             full_check=True):
            return A, b, Ae, be
        errors.append("cdd inequalities failed validation")
    except (RuntimeError, ValueError) as exc:
        errors.append(str(exc))
    # Fallback for full-dimensional point sets: Qhull's facets, merged and validated.
    try:
        hull = ConvexHull(V)
        A, b = hull.equations[:, :-1], -hull.equations[:, -1]
        A, b, _ = normalize_rows(A, b, tol)
        A, b = _merge_parallel(A, b, tol)
        Z = np.zeros((0, n))
        if validate_vertices(A, b, Z, np.zeros(0), V, Z, Z, tol):
            return A, b, Z, np.zeros(0)
        errors.append("qhull facets failed validation")
    except QhullError as exc:
        errors.append(f"qhull: {str(exc).splitlines()[0]}")
    raise NumericalError("V->H conversion failed validation: " + "; ".join(errors))


def _merge_parallel(A, b, tol: Tolerance):
    keep_A, keep_b = [], []
    for a, beta in zip(A, b):
        for j, a2 in enumerate(keep_A):
            if a @ a2 >= 1 - tol.absolute:
                keep_b[j] = min(keep_b[j], beta)
                break
        else:
            keep_A.append(a)
            keep_b.append(beta)
    return np.array(keep_A), np.array(keep_b)
