"""Minimal H-representations.

Given ``P = {x : A x <= b, Ae x = be}``, :func:`minimal_hrep` returns an equivalent description
in which

* every row is normalized (``||a_i|| = 1``),
* implicit equalities (rows with ``a_i x = b_i`` on all of ``P``) are moved to the equalities,
  and the equalities are reduced to an independent set,
* every remaining inequality defines a facet (removing it changes the set),
* rows come in a canonical order (lexicographic in ``(a_i, b_i)``), so the result does not
  depend on the order of the input rows.

Cheap decisions come first and LPs are spent only on rows nothing else decides:

1. zero rows, exact duplicates and parallel rows (keep the tightest) are dropped by
   normal-vector comparison; opposite parallel pairs reveal emptiness or implicit equalities;
2. a Chebyshev ball gives an interior point ``c``; *ray shooting* from ``c`` along the row
   normals and random directions certifies the rows it first hits as non-redundant;
3. every undecided row ``i`` gets one LP ``max a_i x`` over the other current rows (row ``i``
   relaxed by 1 to keep it bounded): it is redundant iff the maximum is ``<= b_i + tol``; the
   LP optimum also shoots one more certifying ray.
"""

from __future__ import annotations

import numpy as np

from . import lp
from .errors import EmptySetError
from .tolerance import Tolerance, group_equal_rows, normalize_rows, resolve


def _canonical_order(A: np.ndarray, b: np.ndarray):
    if len(b) <= 1:
        return A, b
    keys = np.round(np.c_[A, b], 9)
    order = np.lexsort(keys.T[::-1])
    return A[order], b[order]


def _dedupe_parallel(A, b, tol: Tolerance):
    """Drop parallel duplicates (keep the tightest); return also opposite pairs."""
    m = len(b)
    if m == 0:
        return A, b, []
    scale = float(np.max(np.abs(b), initial=1.0))
    labels = group_equal_rows(A, b, tol, normals_only=True)
    keep = []
    for lab in np.unique(labels):
        members = np.flatnonzero(labels == lab)
        keep.append(members[int(np.argmin(b[members]))])
    keep = np.sort(np.array(keep))
    A, b = A[keep], b[keep]
    # Opposite pairs: the same grouping on the rows and their negatives.
    both = np.vstack([A, -A])
    lab2 = group_equal_rows(both, np.r_[b, b], tol, normals_only=True)
    pairs = []
    m2 = len(b)
    for i in range(m2):
        partners = np.flatnonzero(lab2[m2:] == lab2[i])
        for j in partners:
            if j > i and tol.same_normal(A[i], -A[j], scale):
                pairs.append((i, int(j)))
    return A, b, pairs


def _reduce_equalities(Ae, be, tol: Tolerance):
    """Independent equality rows spanning the same affine constraints (or raise if none)."""
    if len(be) == 0:
        return Ae, be
    Ae, be, zero = normalize_rows(Ae, be, tol)
    if np.any(zero & (np.abs(be) > tol.bound(be))):
        raise EmptySetError("an equality row reads 0 = c with c != 0: the set is empty")
    Ae, be = Ae[~zero], be[~zero]
    if len(be) == 0:
        return Ae, be
    # Gram-Schmidt with pivoting on the augmented rows keeps the b part consistent.
    Q, R, perm = _qr_pivot(Ae)
    rank = int(np.sum(np.abs(np.diag(R)) > 1e-10 * max(1.0, abs(R[0, 0])))) if R.size else 0
    rows = np.sort(perm[:rank])
    return Ae[rows], be[rows]


def _qr_pivot(M):
    from scipy.linalg import qr

    Q, R, perm = qr(M.T, pivoting=True, mode="economic")
    return Q, R, perm


def _ray_shoot(A, b, center, directions):
    """Rows first hit by rays ``center + t d`` (unique minimizer only)."""
    slack = b - A @ center
    AD = A @ directions.T  # (m, k)
    with np.errstate(divide="ignore", invalid="ignore"):
        T = np.where(AD > 1e-12, slack[:, None] / AD, np.inf)
    hits = set()
    if T.size == 0:
        return hits
    cols = np.arange(T.shape[1])
    if len(b) > 1:
        part = np.argpartition(T, 1, axis=0)
        first, second = part[0], part[1]
        t1, t2 = T[first, cols], T[second, cols]
    else:
        first = np.zeros(T.shape[1], int)
        t1, t2 = T[0], np.full(T.shape[1], np.inf)
    ok = np.isfinite(t1) & (t2 > t1 * (1 + 1e-9) + 1e-12)
    hits.update(first[ok].tolist())
    return hits


def minimal_hrep(A, b, Ae=None, be=None, tol: Tolerance | None = None, rng_seed: int = 0):
    """Minimal, canonical ``(A, b, Ae, be)``; raises :class:`EmptySetError` if the set is empty."""
    tol = resolve(tol)
    A = np.asarray(A, float)
    b = np.asarray(b, float)
    n = A.shape[1]
    Ae = np.zeros((0, n)) if Ae is None else np.asarray(Ae, float).reshape(-1, n)
    be = np.zeros(0) if be is None else np.asarray(be, float).ravel()

    A, b, zero = normalize_rows(A, b, tol)
    if np.any(zero & (b < -tol.bound(b))):
        raise EmptySetError("a row reads 0 <= c with c < 0: the set is empty")
    A, b = A[~zero], b[~zero]
    Ae, be = _reduce_equalities(Ae, be, tol)
    A, b, opposite = _dedupe_parallel(A, b, tol)

    implicit = set()
    for i, j in opposite:
        width = b[i] + b[j]
        if width < -tol.bound(max(abs(b[i]), abs(b[j]))):
            raise EmptySetError("two opposite half-spaces do not meet: the set is empty")
        if width <= tol.bound(max(abs(b[i]), abs(b[j]))):
            implicit.update((i, j))

    center, radius = lp.chebyshev_ball(A, b, Ae, be, tol)
    if radius < -tol.bound(np.max(np.abs(b), initial=1.0)) or not np.all(np.isfinite(center)):
        raise EmptySetError("the inequalities have no common point: the set is empty")
    if radius <= tol.bound(np.max(np.abs(b), initial=1.0)) or implicit:
        # Lower-dimensional: find every implicit equality (min a_i x == b_i on P).
        for i in range(len(b)):
            if i in implicit:
                continue
            res = lp.maximize_trusted(-A[i], A, b, Ae, be, tol)
            if res.status == lp.INFEASIBLE:
                raise EmptySetError("the inequalities have no common point: the set is empty")
            if res.status == lp.OPTIMAL and -res.value >= b[i] - tol.bound(b[i]):
                implicit.add(i)
        if implicit:
            idx = sorted(implicit)
            Ae, be = _reduce_equalities(np.vstack([Ae, A[idx]]), np.r_[be, b[idx]], tol)
            keep = np.setdiff1d(np.arange(len(b)), idx)
            A, b = A[keep], b[keep]
        center, radius = lp.chebyshev_ball(A, b, Ae, be, tol)
        if not np.all(np.isfinite(center)):
            raise EmptySetError("the constraints have no common point: the set is empty")

    m = len(b)
    if m == 0:
        return A, b, Ae, be
    keep = _irredundant_rows(A, b, Ae, be, center, tol, rng_seed)
    A, b = _canonical_order(A[keep], b[keep])
    return A, b, Ae, be


def _irredundant_rows(A, b, Ae, be, center, tol: Tolerance, rng_seed: int) -> np.ndarray:
    m, n = A.shape
    if len(be):
        # Shoot inside the affine hull only.
        N = np.linalg.svd(Ae)[2][np.linalg.matrix_rank(Ae):].T
        proj = N @ N.T
    else:
        proj = np.eye(n)
    rng = np.random.default_rng(rng_seed)
    dirs = np.vstack([A @ proj, rng.normal(size=(2 * n + 8, n)) @ proj])
    certain = _ray_shoot(A, b, center, dirs)
    alive = np.ones(m, bool)
    for i in range(m):
        if i in certain:
            continue
        others = alive.copy()
        others[i] = False
        Ai = np.vstack([A[others], A[i]])
        bi = np.r_[b[others], b[i] + 1.0]
        res = lp.maximize_trusted(A[i], Ai, bi, Ae, be, tol)
        if res.status != lp.OPTIMAL:
            continue  # unbounded/odd: keep the row (never drop what is not proven redundant)
        if res.value <= b[i] + tol.bound(b[i]):
            alive[i] = False
        else:
            hit = _ray_shoot(A, b, center, (res.x - center)[None, :])
            certain |= {j for j in hit if alive[j]}
    return np.flatnonzero(alive)
