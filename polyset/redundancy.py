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
2. a Chebyshev ball gives an interior point ``c``;
3. a bounded set without equalities in 2-5 dimensions, with more than 4 rows per dimension,
   is decided at once from the convex hull
   of its polar ``{a_i / (b_i - a_i c)}`` (Qhull): every drop comes with an LP-style
   certificate (a feasible vertex and non-negative multipliers on the rows active there),
   every keep with a re-checked witness point (:func:`_dual_hull_decisions`);
4. otherwise *ray shooting* from ``c`` along the row normals and random directions certifies
   the rows it first hits as non-redundant, when the point where the ray meets the next row
   violates the first beyond tolerance;
5. every row still undecided gets one LP ``max a_i x`` over the other current rows (row ``i``
   relaxed by 1 to keep it bounded): it is redundant iff the maximum is ``<= b_i + tol``.

Steps 3-5 take the same decision on every row (a drop needs the LP's value ``<= b_i + tol``,
a keep a point that violates row ``i`` by more than that); they differ only in cost.
"""

from __future__ import annotations

import numpy as np

from . import lp
from .errors import EmptySetError, UncertifiedLPError
from .tolerance import Tolerance, group_equal_rows, normalize_rows, resolve

_NO_BOUND = 1e30  # DAQP's infinity


def _canonical_order(A: np.ndarray, b: np.ndarray):
    if len(b) <= 1:
        return A, b
    keys = np.round(np.column_stack([A, b]), 9)
    order = np.lexsort(keys.T[::-1])
    return A[order], b[order]


_PROBES: dict[int, np.ndarray] = {}


def _sign_probe(n: int) -> np.ndarray:
    """A fixed unit vector whose entries (square roots of primes) are linearly independent
    over the rationals: no integer normal is orthogonal to it."""
    g = _PROBES.get(n)
    if g is None:
        primes = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53]
        raw = np.sqrt(np.array([primes[k % len(primes)] + 60 * (k // len(primes))
                                for k in range(n)], float))
        g = _PROBES[n] = raw / np.linalg.norm(raw)
    return g


def _dedupe_parallel(A, b, tol: Tolerance):
    """Drop parallel duplicates (keep the tightest); return also opposite pairs.

    Normals are flipped to one side of a fixed probe direction, so parallel and opposite rows
    become equal normals, grouped by :func:`polyset.tolerance.group_equal_rows`. Each group
    keeps its tightest row of each sign, and a row of each sign form an opposite pair (a
    slab). A pair that rounding separates stays apart, which callers tolerate.

    Returns ``(A, b, pairs, inexact)``: ``inexact`` are the indices (into the input) of the
    dropped rows that are not exact copies of the row kept for them. Their normals agree only
    to the tolerance on the scale of ``max |b|``, which bounds the drift of the hyperplane
    only where the set lies within that radius; a long, acute set reaches farther (a wedge
    1e4 long with facets at distance 1 turned 1e-8 apart: the drop moved its apex by 0.5), so
    :func:`minimal_hrep` confirms those drops by LP.
    """
    m = len(b)
    if m < 2:
        return A, b, [], np.zeros(0, int)
    scale = float(np.max(np.abs(b), initial=1.0))
    sign = np.where(A.dot(_sign_probe(A.shape[1])) >= 0.0, 1.0, -1.0)
    labels = group_equal_rows(A * sign[:, None], b, tol, normals_only=True)
    grouped = np.flatnonzero(labels != np.arange(m))  # rows that joined an earlier row's group
    if not len(grouped):
        return A, b, [], np.zeros(0, int)
    # The groups are few and small: plain Python on lists beats numpy calls on tiny arrays.
    groups: dict[int, list[int]] = {}
    for i, g in zip(grouped.tolist(), labels[grouped].tolist()):
        groups.setdefault(g, [g]).append(i)
    sign_l, b_l = sign.tolist(), b.tolist()
    drop = np.zeros(m, bool)
    dropped: list[int] = []
    kept_for: dict[int, int] = {}  # dropped row -> the row of its group that stays
    pairs = []
    for members in groups.values():
        tightest = []
        for side in (1.0, -1.0):
            rows = [i for i in members if sign_l[i] == side]
            if rows:
                best = min(rows, key=lambda i: (b_l[i], i))
                dropped += [i for i in rows if i != best]
                kept_for.update((i, best) for i in rows if i != best)
                tightest.append(best)
        if len(tightest) == 2:
            pairs.append(sorted(tightest))
    drop[dropped] = True
    keep = np.flatnonzero(~drop)
    if pairs:
        P = np.array(pairs)
        P = P[tol.same_normal_mask(A[P[:, 0]], -A[P[:, 1]], scale)]
        pairs = (np.cumsum(~drop)[P] - 1).tolist()
    inexact = [i for i in dropped if not (np.array_equal(A[i], A[kept_for[i]])
                                          and b_l[i] >= b_l[kept_for[i]])]
    return A[keep], b[keep], [tuple(p) for p in pairs], np.array(inexact, int)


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


# An implicit row whose slab is wider than this fraction of the absolute tolerance makes the
# set "thin" (flat to tolerance, not exactly): its facet hyperplanes are then not its hull.
_THIN = 1e-3


def _thin_set(A, b, Ae, be, tol: Tolerance):
    """Minimal ``(A, b, Ae, be)`` of a bounded set that is flat only to tolerance, or ``None``
    when the set is unbounded (2n LPs decide).

    Such a set (a sliver such as ``A^k W`` for a contracting ``A``: 1e-4 long, 1e-9 wide) lies
    within tolerance of each of its implicit rows' hyperplanes, but a facet hyperplane is
    tilted against the set: cutting the set with it keeps one edge, and stacking several
    nearly parallel ones keeps a point. Its vertices are exact, so the representation comes
    from them: the affine hull of the vertices (SVD, tolerance-aware), then the hull's facets
    (:func:`polyset.hv.v_to_h`; each conversion validated completely).
    """
    from .errors import NumericalError
    from .hv import h_to_v, v_to_h

    axes = np.vstack([np.eye(A.shape[1]), -np.eye(A.shape[1])])
    if any(lp.maximize(d, A, b, Ae, be, tol).status != lp.OPTIMAL for d in axes):
        return None  # unbounded (or undecided): no vertex set describes it
    try:
        V, R, L = h_to_v(A, b, Ae, be, tol)
    except NumericalError as exc:
        raise NumericalError(f"a set that is flat only to tolerance could not be resolved: {exc}") from exc
    if len(R) or len(L):
        raise NumericalError("a bounded set that is flat only to tolerance came back with rays")
    A2, b2, Ae2, be2 = v_to_h(V, tol)
    A2, b2 = _canonical_order(A2, b2)
    return A2, b2, Ae2, be2


def _implicit_equalities(A, b, Ae, be, widths: dict[int, float], tol: Tolerance):
    """Equalities for the implicit rows of an unbounded set that is flat only to tolerance
    (``widths``: row -> extent of ``P`` along its normal, all above zero).

    Rows are taken thinnest first, each as its slab's mid-plane ``a_i x = b_i - w_i / 2``,
    unless the equalities taken so far already hold it to tolerance on ``P``
    (``min a_i x >= b_i - tol``; an LP); such a row stays an inequality for the redundancy
    step: a nearly parallel row still bounds the set along its length. Returns
    ``(Ae, be, taken)``.
    """
    order = sorted(widths, key=lambda i: (widths[i], i))
    taken: list[int] = []
    mids: list[float] = []
    for i in order:
        E, e = np.vstack([Ae, A[taken]]), np.r_[be, mids]
        if len(e):
            res = lp.maximize_trusted(-A[i], A, b, E, e, tol)
            if res.status == lp.OPTIMAL and -res.value >= b[i] - tol.bound(b[i]):
                continue  # held by the equalities taken so far: stays an inequality
        taken.append(i)
        mids.append(b[i] - widths[i] / 2)
    E, e = _reduce_equalities(np.vstack([Ae, A[taken]]), np.r_[be, mids], tol)
    return E, e, taken


def _qr_pivot(M):
    from scipy.linalg import qr

    Q, R, perm = qr(M.T, pivoting=True, mode="economic")
    return Q, R, perm


def _ray_shoot(A, b, center, directions, tol: Tolerance) -> set[int]:
    """Rows first hit by the rays ``center + t d`` (``t > 0``), each with room to spare.

    A row hit first by a ray from an interior point, at ``t1``, is not redundant: the point
    where the ray meets the next row, at ``t2``, satisfies every other row and violates the
    first by ``(t2 - t1) a_i d``. It is certified only when that exceeds twice the row's
    tolerance (the LP's rule: a row redundant to tolerance is dropped); unit rows assumed.
    """
    slack = b - A @ center
    AD = directions @ A.T  # (k, m)
    T = np.full(AD.shape, np.inf)
    np.divide(slack, AD, out=T, where=AD > 1e-12)
    k = len(directions)
    if T.size == 0:
        return set()
    rows = np.arange(k)
    first = T.argmin(axis=1)
    t1 = T[rows, first]
    T[rows, first] = np.inf
    t2 = T.min(axis=1) if T.shape[1] > 1 else np.full(k, np.inf)
    with np.errstate(invalid="ignore"):  # inf - inf where a ray hits nothing (not accepted)
        violation = (t2 - t1) * AD[rows, first]
    ok = np.isfinite(t1) & (violation > 2 * tol.bound(b[first]))
    return set(np.unique(first[ok]).tolist())


_GAUSSIAN: dict[tuple[int, int], np.ndarray] = {}


def _gaussian(count: int, n: int, seed: int) -> np.ndarray:
    """A fixed ``count x n`` standard normal sample per seed (reproducible rays, drawn once)."""
    key = (n, seed)
    G = _GAUSSIAN.get(key)
    if G is None or len(G) < count:
        G = _GAUSSIAN[key] = np.random.default_rng(seed).normal(size=(max(count, 512), n))
    return G[:count]


def _dikin_directions(A, b, center, proj, count: int, seed: int) -> np.ndarray:
    """Random directions shaped like the set around ``center``.

    The Dikin ellipsoid ``{d : sum_i (a_i d / s_i)^2 <= 1}``, ``s = b - A center``, lies in the
    set and follows its shape; directions ``d = H^{-1/2} g`` (``H = A' diag(s^-2) A``,
    ``g`` Gaussian) reach the facets of long, thin sets that isotropic rays miss.
    """
    n = A.shape[1]
    s = np.maximum(b - A @ center, 1e-12)
    Hd = proj @ (A.T @ (A / (s * s)[:, None])) @ proj
    lam, V = np.linalg.eigh(Hd)
    top = float(lam.max(initial=0.0))
    G = _gaussian(count, n, seed + 1)
    if top <= 0.0:
        return G @ proj
    inv_sqrt = np.where(lam > 1e-12 * top, 1.0 / np.sqrt(np.maximum(lam, 1e-300)), 0.0)
    return (G * inv_sqrt) @ V.T


def minimal_hrep(A, b, Ae=None, be=None, tol: Tolerance | None = None, rng_seed: int = 0,
                 ray_targets=None, dedupe: bool = True):
    """Minimal, canonical ``(A, b, Ae, be)``; raises :class:`EmptySetError` if the set is empty.

    ``ray_targets`` (optional, k x n) are points a caller already has around the set, such as
    the optimizers of earlier LPs: step 2 also shoots a ray toward each of them. They only
    steer where rays go; any point is a valid target. ``dedupe=False`` skips step 1 for callers
    whose rows are already distinct: parallel and opposite rows are then found by the LPs
    (a duplicate is redundant given its twin; a thin slab shows as a zero Chebyshev radius,
    which triggers the implicit-equality search), only more slowly.
    """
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
    A_in, b_in = A, b
    A, b, opposite, near_copies = (_dedupe_parallel(A, b, tol) if dedupe
                                   else (A, b, [], np.zeros(0, int)))

    widths: dict[int, float] = {}  # implicit row -> extent of P along its normal (<= tol)
    if opposite:  # a slab a'x <= b_i, -a'x <= b_j has width b_i + b_j
        pairs = np.array(opposite)
        width = b[pairs[:, 0]] + b[pairs[:, 1]]
        bound = tol.bound(np.maximum(np.abs(b[pairs[:, 0]]), np.abs(b[pairs[:, 1]])))
        if np.any(width < -bound):
            raise EmptySetError("two opposite half-spaces do not meet: the set is empty")
        for (i, j), w in zip(pairs[width <= bound].tolist(), width[width <= bound].tolist()):
            widths[i] = widths[j] = max(w, 0.0)

    center, radius = lp.chebyshev_ball_trusted(A, b, Ae, be, tol, unit_rows=True)
    if radius < -tol.bound(np.max(np.abs(b), initial=1.0)) or not np.all(np.isfinite(center)):
        raise EmptySetError("the inequalities have no common point: the set is empty")
    if radius <= tol.bound(np.max(np.abs(b), initial=1.0)) or widths:
        # Lower-dimensional: find every implicit equality (min a_i x == b_i on P).
        for i in range(len(b)):
            if i in widths:
                continue
            res = lp.maximize_trusted(-A[i], A, b, Ae, be, tol)
            if res.status == lp.INFEASIBLE:
                raise EmptySetError("the inequalities have no common point: the set is empty")
            if res.status == lp.OPTIMAL and -res.value >= b[i] - tol.bound(b[i]):
                widths[i] = max(b[i] + res.value, 0.0)
        thin = {i: w for i, w in widths.items() if w > _THIN * tol.absolute}
        if thin:  # flat only to tolerance: a bounded set is resolved through its vertices
            resolved = _thin_set(A, b, Ae, be, tol)
            if resolved is not None:
                return resolved
        # Rows of zero width are equalities exactly: all of them, reduced to an independent
        # set (a segment in R^3 keeps both of its equalities).
        exact = sorted(set(widths) - set(thin))
        if exact:
            Ae, be = _reduce_equalities(np.vstack([Ae, A[exact]]), np.r_[be, b[exact]], tol)
        taken: list[int] = []
        if thin:  # unbounded and flat only to tolerance: mid-planes
            Ae, be, taken = _implicit_equalities(A, b, Ae, be, thin, tol)
        if exact or taken:
            keep = np.setdiff1d(np.arange(len(b)), exact + taken)
            A, b = A[keep], b[keep]
        center, radius = lp.chebyshev_ball_trusted(A, b, Ae, be, tol, unit_rows=True)
        if not np.all(np.isfinite(center)):
            raise EmptySetError("the constraints have no common point: the set is empty")

    m = len(b)
    if m == 0:
        return A, b, Ae, be
    keep = _irredundant_rows(A, b, Ae, be, center, tol, rng_seed, ray_targets)
    A, b = A[keep], b[keep]
    if len(near_copies):
        # A near-parallel copy is merged into the row kept for it only when that loses
        # nothing beyond the tolerance: the copy must hold on the final set to tolerance
        # (then the merged set contains the input set and exceeds it by at most the
        # tolerance, row by row: it errs outward). Else the copy is a facet and comes back.
        back = [j for j in near_copies.tolist()
                if _lp_redundancy(0, np.vstack([A_in[j], A]), np.r_[b_in[j], b],
                                  np.r_[b_in[j], b], Ae, be, tol) is None]
        if back:
            A, b = np.vstack([A, A_in[back]]), np.r_[b, b_in[back]]
            center, _ = lp.chebyshev_ball_trusted(A, b, Ae, be, tol, unit_rows=True)
            keep = _irredundant_rows(A, b, Ae, be, center, tol, rng_seed, ray_targets)
            A, b = A[keep], b[keep]
    A, b = _canonical_order(A, b)
    return A, b, Ae, be


# The dual-hull pass is tried for sets with more than 4 rows per dimension (with fewer, rays
# and a few LPs at about 40 us each are cheaper than the whole pass, 0.4-0.8 ms for 10-20
# rows in 2-5 D; measured: 40-60 % slower in 4-5 D), up to this dimension (in 6-D the vertex
# count, which the hull enumerates, already makes it slower than LPs).
_HULL_MAX_DIM = 5


def _dual_hull_decisions(A, b, center, tol: Tolerance):
    """Rows of a bounded, full-dimensional ``{A x <= b}`` (unit rows, no equalities) that its
    polar's convex hull decides, each decision certified; ``(keep, drop)`` index arrays, or
    ``None`` when the pass does not apply.

    With slacks ``s = b - A c > 0`` at the interior point ``c``, ``P - c = {y : d_i y <= 1}``
    for ``d_i = a_i / s_i``, and for bounded ``P`` the non-redundant rows are the vertices of
    ``conv{d_i}`` (Qhull). Each hull facet ``e' d <= -f`` is a vertex ``v = c + e / (-f)`` of
    ``P`` (its ``n`` dual points are the rows active there). Nothing Qhull says is taken as
    it stands:

    * ``drop`` (a dual point inside the hull): the LP ``max a_i x`` over the other rows is
      certified at the best hull vertex ``v``, exactly as :mod:`polyset.lp` certifies an
      LP: ``v`` feasible, ``a_i = A_F' lam`` with ``lam >= 0`` on the facet's rows ``F`` (all
      of them kept), gap ``lam' b_F - a_i v`` within tolerance, and ``a_i v <= b_i + tol``;
    * ``keep`` (a hull vertex): a witness ``x`` that violates row ``i`` by more than twice the
      tolerance and satisfies every other row not dropped: the centroid of the hull vertices
      on facet ``i``, pushed out along ``a_i`` by half the room the other rows leave.

    A drop stands only if every row of its certificate is a keep. Rows neither certificate
    settles are left to the LPs.
    """
    from scipy.spatial import ConvexHull, QhullError

    m, n = A.shape
    s = b - A.dot(center)
    if not (s > 0).all():
        return None
    # The polar's coordinates are scaled to a unit box (y = S z, polar points S d_i): an
    # elongated set (0.035 by 8 in the x-subsystem's X_N) has a polar that is nearly flat and
    # makes Qhull fail with a wide merge; the combinatorics do not change.
    polar = A / s[:, None]
    spread = np.abs(polar).max(axis=0)
    scale = np.where(spread > 0, 1.0 / np.where(spread > 0, spread, 1.0), 1.0)
    try:
        hull = ConvexHull(polar * scale)
    except (QhullError, ValueError):
        return None
    normals, offset = hull.equations[:, :-1], -hull.equations[:, -1]
    if not (offset > 1e-12 * max(1.0, abs(normals).max())).all():
        return None  # the origin is not inside the polar: P is unbounded (or nearly so)
    V = center + (normals * scale) / offset[:, None]  # candidate vertices of P, (K, n)
    bound = tol.bound(b)
    good = np.ones(len(V), bool)  # the vertices that are feasible (checked in blocks: m x K
    for lo, hi in _blocks(len(V), m):  # floats at once cost seconds of page faults at 10^7)
        good[lo:hi] = (A.dot(V[lo:hi].T) <= (b + bound)[:, None]).all(axis=0)
    simplices = hull.simplices
    on_hull = np.zeros(m, bool)
    on_hull[hull.vertices] = True
    drop = np.zeros(m, bool)

    inside = np.flatnonzero(~on_hull)
    facet_rows = np.zeros((0, n), int)  # the rows each drop's certificate rests on
    if len(inside) and good.any():
        goodV = np.flatnonzero(good)
        k = np.empty(len(inside), int)  # the LP optimum over them
        for lo, hi in _blocks(len(inside), len(goodV)):
            k[lo:hi] = goodV[np.argmax(A[inside[lo:hi]].dot(V[goodV].T), axis=1)]
        F = simplices[k]  # (r, n) rows active at that vertex
        AF, Ai, bF = A[F], A[inside], b[F]  # (r, n, n), (r, n), (r, n)
        try:
            lam = np.linalg.solve(AF.transpose(0, 2, 1), Ai[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            lam = None
        if lam is not None:  # the vertices V[k] are feasible (good): the LPs' certificate
            ok, value = lp.dual_certified_many(Ai, AF, bF, lam, V[k], tol)
            ok &= value <= b[inside] + bound[inside]
            drop[inside[ok]] = True
            facet_rows = F[ok]

    keep = _witnessed_rows(A, b, V, good, simplices, on_hull, drop, bound)
    # A drop may rest only on rows certified to stay (a row that may go later would leave
    # the dropped one implied only up to its multiplier times the tolerance); undoing a drop
    # puts its row back among those a witness must satisfy, so repeat until nothing changes.
    dropped = np.flatnonzero(drop)
    while len(dropped):
        rests = keep[facet_rows].all(axis=1)
        if rests.all():
            break
        drop[dropped[~rests]] = False
        dropped, facet_rows = dropped[rests], facet_rows[rests]
        keep &= _witnessed_rows(A, b, V, good, simplices, on_hull, drop, bound)
    return np.flatnonzero(keep), dropped


def _witnessed_rows(A, b, V, good, simplices, on_hull, drop, bound) -> np.ndarray:
    """Mask of the hull-vertex rows with a witness: a point that violates the row by more
    than twice its tolerance and satisfies every row not in ``drop`` (the centroid of the
    feasible vertices on the facet, pushed out along ``a_i`` by half the room left)."""
    m, n = A.shape
    keep = np.zeros(m, bool)
    rows = np.flatnonzero(on_hull)
    if len(rows):
        # row i is active at the feasible vertices whose simplex holds it (sparse incidence)
        act = simplices[good].ravel()
        count_all = np.bincount(act, minlength=m).astype(float)
        vsum = np.stack([np.bincount(act, weights=np.repeat(V[good, j], n), minlength=m)
                         for j in range(n)], axis=1)
        count = count_all[rows]
        rows, count = rows[count > 0], count[count > 0]
        if len(rows):
            # The witness must satisfy every row that is not dropped (the rows that stay).
            stay = np.flatnonzero(~drop)
            As, bs = A[stay], b[stay]
            P = vsum[rows] / count[:, None]  # a point on facet i, (r, n)
            for lo, hi in _blocks(len(rows), len(stay)):
                sub = rows[lo:hi]
                own_col = np.searchsorted(stay, sub)  # where row i sits among them
                cols = np.arange(len(sub))
                p = P[lo:hi]
                G = As.dot(A[sub].T)  # (s, r): how fast each row's slack falls along a_i
                S = bs[:, None] - As.dot(p.T)
                room = np.full(G.shape, np.inf)
                np.divide(S, G, out=room, where=G > 1e-12)
                room[own_col, cols] = np.inf
                step = 0.5 * room.min(axis=0)
                x = p + np.minimum(step, 1.0)[:, None] * A[sub]  # (r, n)
                r = As.dot(x.T) - bs[:, None]  # (s, r)
                own = r[own_col, cols]
                r[own_col, cols] = -np.inf
                ok = (own > 2 * bound[sub]) & (r <= 0.0).all(axis=0)
                keep[sub[ok]] = True
    return keep


def _blocks(count: int, width: int, budget: int = 1 << 20):
    """``(lo, hi)`` slices of ``range(count)`` so that ``(hi - lo) * width <= budget`` floats."""
    step = max(1, budget // max(width, 1))
    return [(lo, min(lo + step, count)) for lo in range(0, count, step)]


def _irredundant_rows(A, b, Ae, be, center, tol: Tolerance, rng_seed: int,
                      ray_targets=None) -> np.ndarray:
    """Indices of the rows of a full-dimensional (in its affine hull) set that are facets.

    Sets in 2-5 D without equalities and with more than 4 rows per dimension go through the
    dual hull first (every row at once, each decision certified; unbounded sets are left
    alone); otherwise rays decide facets cheaply. An LP per row decides whatever is left.
    """
    m, n = A.shape
    alive = np.ones(m, bool)
    certain: set[int] = set()
    # Dropped rows stay in the LP with offset 1e30, which DAQP treats as no bound: a row found
    # redundant must not help certify another (two rows may each imply the other).
    A_lp = np.ascontiguousarray(A)
    b_lp = np.array(b, dtype=float)
    decided = None
    if not len(be) and 2 <= n <= _HULL_MAX_DIM and m > 4 * n:
        decided = _dual_hull_decisions(A, b, center, tol)
    if decided is None:
        certain = _rays_decide(A, b, Ae, be, center, tol, rng_seed, ray_targets,
                               first_only=m <= 4 * n)
    else:
        keep, drop = decided
        certain = set(keep.tolist())
        alive[drop] = False
        b_lp[drop] = _NO_BOUND
    undecided = alive.copy()
    undecided[list(certain)] = False
    dropped = []  # (row, LP value, certificate multipliers) of each LP drop, in order
    for i in np.flatnonzero(undecided).tolist():
        res = _lp_redundancy(i, A_lp, b_lp, b, Ae, be, tol)
        if res is not None:
            alive[i] = False
            dropped.append((i, res.value, res.y))
    _confirm_on_final_rows(dropped, alive, A_lp, b_lp, b, Ae, be, tol)
    return np.flatnonzero(alive)


def _confirm_on_final_rows(dropped, alive, A_lp, b_lp, b, Ae, be, tol: Tolerance) -> None:
    """Make every LP drop hold on the rows that finally stay, to tolerance.

    A drop's certificate ``a_i = sum_j y_j a_j`` may use rows ``j`` that an LP dropped after
    it; on the final set those only hold to their own bound ``e_j``, so row ``i`` holds to
    ``e_i = max(0, v_i - b_i) + sum_j y_j e_j`` (``v_i`` its LP value). Taken from the last
    drop back (whose rows all stay, ``e = 0`` for a row that stays), a drop with
    ``e_i > tol.bound(b_i)`` (or without multipliers) is re-proven over the rows alive now,
    or put back.
    """
    excess = np.zeros(len(b))  # e_j: how far a dropped row may fail on the final set
    for i, value, y in reversed(dropped):
        if y is not None:
            used = np.flatnonzero(y > 0)
            e = max(0.0, value - b[i]) + float(y[used].dot(excess[used]))
            if e <= tol.bound(b[i]):
                excess[i] = e
                continue
        res = _lp_redundancy(i, A_lp, b_lp, b, Ae, be, tol)
        if res is None:
            alive[i] = True
        else:
            excess[i] = max(0.0, res.value - b[i])


def _lp_redundancy(i, A_lp, b_lp, b, Ae, be, tol: Tolerance):
    """The certified LP ``max a_i x`` over the rows of ``b_lp`` below DAQP's infinity (row
    ``i`` relaxed by 1 so that the LP stays bounded; the verdict is below the relaxation) if
    it proves row ``i`` redundant (``value <= b_i + tol``), else ``None``. A redundant row is
    set to infinity in ``b_lp``; any other outcome keeps it (never drop what is not proven
    redundant), an LP no solver could certify too (counted in ``lp.stats.undecided``)."""
    b_lp[i] = b[i] + 1.0
    m, n = A_lp.shape
    if not len(be) and m > _WORKING_MIN_ROWS and m > _WORKING_ROWS_PER_DIM * n:
        verdict = _lp_redundancy_working(i, A_lp, b_lp, b, tol)
        if verdict is not _UNDECIDED:
            return verdict
    try:
        res = lp.maximize_trusted(A_lp[i], A_lp, b_lp, Ae, be, tol, unit_rows=True)
    except UncertifiedLPError:  # undecided: the row is kept (the set is unchanged by it)
        lp.stats.undecided += 1
        b_lp[i] = b[i]
        return None
    if res.status == lp.OPTIMAL and res.value <= b[i] + tol.bound(b[i]):
        b_lp[i] = _NO_BOUND
        return res
    b_lp[i] = b[i]
    return None


# Sets with more rows than these (and no equalities) decide a row's redundancy by constraint
# generation over a working set of rows first (:func:`_lp_redundancy_working`). Measured on
# O∞ of spring-mass chains: 7500 rows in 40-D gain (the LP over all rows costs 25 ms), 1300
# rows in 40-D lose (working sets of 300-500 rows cost as much, and more often need HiGHS).
_WORKING_MIN_ROWS = 2000
_WORKING_ROWS_PER_DIM = 50
_UNDECIDED = object()


def _lp_redundancy_working(i, A_lp, b_lp, b, tol: Tolerance):
    """:func:`_lp_redundancy` by constraint generation (:func:`polyset.lp.maximize_on_working_set`)
    over the live rows and row ``i`` relaxed by 1: a working set's value ``<= b_i + tol``
    proves row ``i`` redundant (it bounds the LP over all rows from above); a maximizer
    inside every live row that violates row ``i`` proves it a facet. Returns what
    :func:`_lp_redundancy` returns, or ``_UNDECIDED`` (then the LP over all rows decides)."""
    live = np.flatnonzero(b_lp < _NO_BOUND)
    res = lp.maximize_on_working_set(A_lp[i], A_lp, b_lp, live, [i], tol,
                                     enough=b[i] + tol.bound(b[i]))
    if res is None or res.status != lp.OPTIMAL:
        return _UNDECIDED
    if res.value <= b[i] + tol.bound(b[i]):
        b_lp[i] = _NO_BOUND
        return res
    b_lp[i] = b[i]  # optimal over every live row and above b_i: a facet
    return None


def _rays_decide(A, b, Ae, be, center, tol: Tolerance, rng_seed: int, ray_targets,
                 first_only: bool) -> set[int]:
    """Rows certified as facets by ray shooting from ``center``.

    Rays along the row normals and isotropic directions first; rays shaped by the Dikin
    ellipsoid (and toward the caller's targets) while rows remain undecided. Sets with few
    rows per dimension (boxes, simplices; ``first_only``) are usually decided by the first.
    """
    m, n = A.shape
    if len(be):
        # Shoot inside the affine hull only.
        N = np.linalg.svd(Ae)[2][np.linalg.matrix_rank(Ae):].T
        proj = N @ N.T
    else:
        proj = np.eye(n)
    dirs = [A @ proj, _gaussian(2 * n + 8, n, rng_seed) @ proj]
    certain: set[int] = set()
    if first_only:
        certain = _ray_shoot(A, b, center, np.vstack(dirs), tol)
        dirs = []
    if len(certain) < m:
        dirs.append(_dikin_directions(A, b, center, proj, int(min(256, max(64, 2 * m))), rng_seed))
        if ray_targets is not None and len(ray_targets):
            dirs.append((np.asarray(ray_targets, float) - center) @ proj)
        certain |= _ray_shoot(A, b, center, np.vstack(dirs), tol)
    return certain
