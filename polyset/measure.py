"""Volume of a polytope, with how it was computed and an estimate of its error.

``vol(P)`` for a bounded ``P ⊂ R^n``. Three methods, chosen by what is at hand:

* ``"vertices"`` — the V-representation is known (or, for ``n >= 5``, enumerated and
  validated, :mod:`polyset.hv`): Qhull's triangulation of ``conv(V)`` (Barber, Dobkin &
  Huhdanpaa 1996), exact up to rounding.
* ``"halfspaces"`` — ``n <= 3`` and only the H-representation: Qhull's halfspace
  intersection around the Chebyshev centre, then the triangulation of those vertices. In
  two and three dimensions this is robust for thousands of rows.
* ``"facets"`` — ``n = 4`` (or ``n >= 5`` when the vertices cannot be enumerated) and only
  the H-representation: the facet decomposition of
  Lasserre, "An analytical expression and an algorithm for the volume of a convex
  polyhedron in R^n", JOTA 39(3), 1983. For an interior point ``c`` and unit rows
  ``a_i' x <= b_i``,

      vol_n(P) = (1/n) Σ_i h_i vol_{n-1}(F_i),      h_i = b_i - a_i' c > 0,

  the cones from ``c`` over the facets ``F_i = P ∩ {a_i' x = b_i}``. Every term is
  positive, so errors do not cancel. ``F_i`` is written in its own coordinates
  ``x = p_i + N_i y`` (``p_i`` the foot of ``c`` on the facet's hyperplane, ``N_i`` an
  orthonormal basis of ``a_i^⊥``) as ``{y : (a_j' N_i) y <= b_j - a_j' p_i, j ≠ i}`` and
  measured by the same function one dimension lower, down to three dimensions
  (``"halfspaces"``). A 3-D facet is found by constraint generation: Qhull on the rows most
  aligned with ``a_i`` (and the bounding box), every vertex then checked against every row,
  violated rows added until none is violated (then the working set's facet, a superset of
  ``F_i`` whose vertices lie in ``F_i``, is ``F_i``). Higher-dimensional facets drop exactly
  the rows that cannot meet ``F_i``: a row
  is redundant on ``F_i`` when its maximum over ``box(P) ∩ {a_i' x = b_i}`` (the Lagrangian
  dual of that LP, evaluated at its breakpoints) is at most ``b_j``, and the box's rows join
  the facet's (``F_i ⊆ box(P)``, so they change nothing). No vertex set of ``P``
  is formed, and no facet's failure spoils the others. Büeler, Enge & Fukuda, "Exact volume
  computation for polytopes: a practical study" (2000) compare this family with
  triangulations; Lasserre's is the one that needs only the H-representation.

Accuracy (``VolumeResult.error``, an estimate, not an enclosure):

* a triangulated base case ``Q``: its vertices ``V`` satisfy every row to ``ε`` and every
  facet of ``conv(V)`` lies on a row of ``Q`` to ``ε`` (so ``conv(V) = Q`` up to ``ε``; this
  is checked, else the facet counts as failed), and the error is its surface times ``ε``;
* a facet whose computation failed or is thinner than the tolerance (Chebyshev radius
  ``r_i``): counted as 0, with its largest possible contribution ``h_i vol(F_i) / n`` where
  ``vol(F_i) <= r_i S(F_i)`` (a convex body's volume is at most its inradius times its surface
  area) and ``S(F_i) <= (n-1) ω_{n-1} R^{n-2}`` (``F_i`` lies in a ball of radius ``R``
  around ``c``; ``ω_k`` the volume of the unit k-ball) — a rigorous bound;
* the closure residual ``g = Σ_i vol_{n-1}(F_i) a_i``, which is 0 for exact facet volumes
  (Minkowski): the computed ``vol(c)`` then depends on the apex as ``-(g'c)/n``, so
  ``||g|| R / n`` is added. A missing piece of a facet shows here.

:func:`monte_carlo_volume` is an independent check (hit-or-miss in the bounding box with a
Clopper–Pearson interval).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from . import lp
from .errors import InvalidInputError, NumericalError, SolverError, UnboundedSetError
from .tolerance import Tolerance, group_equal_rows, resolve

METHODS = ("vertices", "halfspaces", "facets")

#: The facet decomposition stops (NumericalError) beyond this many base-case volumes: its
#: work grows like m^(n-3) for m rows in n dimensions.
MAX_BASE_CASES = 200_000


@dataclass(frozen=True)
class VolumeResult:
    """A computed volume.

    Attributes
    ----------
    value : float
        The volume (``n``-dimensional Lebesgue measure, in the state's units to the ``n``).
    error : float
        Estimated absolute error (see :mod:`polyset.measure`); 0 for the empty set and for
        lower-dimensional sets (whose volume is 0 exactly).
    method : str
        ``"vertices"``, ``"halfspaces"``, ``"facets"``, or ``"exact"`` (empty, lower-
        dimensional or 1-D).
    details : dict
        ``facets`` (rows measured), ``base_cases``, ``thin_facets`` (counted as 0 with a bound),
        ``failed_facets``, ``closure_residual`` (``||g|| / Σ vol(F_i)``), ``seconds``.
    """

    value: float
    error: float
    method: str
    details: dict = field(default_factory=dict)

    @property
    def relative_error(self) -> float:
        """``error / value`` (``0`` for a zero volume computed exactly, ``inf`` otherwise)."""
        if self.value > 0:
            return self.error / self.value
        return 0.0 if self.error == 0 else math.inf

    def describe(self) -> str:
        """One line for a report: the value, its estimated relative error and the method."""
        names = {"vertices": "triangulation of the vertices (Qhull)",
                 "halfspaces": "halfspace intersection and triangulation (Qhull)",
                 "facets": "facet decomposition (Lasserre 1983) down to 3-D facets (Qhull)",
                 "exact": "exact"}
        return (f"{self.value:.6g} (estimated relative error {self.relative_error:.1e}; "
                f"{names.get(self.method, self.method)})")

    def __float__(self) -> float:
        return float(self.value)


def _ball_volume(k: int) -> float:
    """Volume ``ω_k`` of the unit ball in ``R^k``."""
    return math.pi ** (k / 2) / math.gamma(k / 2 + 1)


class _Work:
    """Counters shared by one volume computation."""

    def __init__(self, tol: Tolerance):
        self.tol = tol
        self.base_cases = 0
        self.thin = 0
        self.failed = 0
        self.closure = 0.0


def _unit_rows(A, b, tol: Tolerance):
    """Rows of a facet's description made unit. A row whose normal (projected on the facet's
    plane) is below 1e-12 is parallel to that plane: ``0 <= b_j`` holds or, when ``b_j`` is
    below ``-tol``, the facet is empty (the flag returned is then False)."""
    norms = np.linalg.norm(A, axis=1)
    keep = norms > 1e-12
    return (A[keep] / norms[keep, None], b[keep] / norms[keep],
            bool(np.all(b[~keep] >= -tol.bound(b[~keep]))))


def _triangulated(A, b, center, work: _Work):
    """``(volume, error, vertices, surface)`` of the full-dimensional bounded ``Q = {A y <= b}``
    (unit rows; ``d`` = 2 or 3, or any ``d`` Qhull takes) from Qhull's halfspace intersection
    around ``center`` and the triangulation of its vertices ``V``; ``None`` when Qhull fails or
    the check below does.

    The check: every point of ``V`` satisfies every row to ``ε`` (so ``conv(V) ⊆ Q`` up to
    ``ε``), and every facet of ``conv(V)`` has all its points on one row of ``Q`` to ``ε`` (so
    ``conv(V)`` is an intersection of rows of ``Q`` and contains ``Q`` up to ``ε``). Then
    ``|vol(conv V) - vol(Q)|`` is about ``surface · ε``, the error returned, ``ε`` the largest
    residual met (at least 1e-16 of the scale). A point of ``V`` where more than ``d`` rows
    meet needs no special care: the facets are matched to rows, not the points. When Qhull's
    precision checks stop it, it is run again on joggled input (``QJ``: the input moved by
    about 1e-11 of its size), whose answer must pass the same check.
    """
    for options in ("Qt", "QJ"):  # Qhull's precision checks, then its joggled input
        try:
            hs = HalfspaceIntersection(np.column_stack([A, -b]), center, qhull_options=options)
            V = hs.intersections
            if not np.all(np.isfinite(V)):
                continue
            hull = ConvexHull(V, qhull_options=None if options == "Qt" else "QJ")
            break
        except (QhullError, ValueError):
            continue
    else:
        return None
    work.base_cases += 1
    scale = max(1.0, float(np.max(np.abs(b))))
    eps = work.tol.bound(scale)
    R = V @ A.T - b                                   # (points, rows)
    violation = float(max(np.max(R), 0.0))
    if violation > eps:
        return None  # a point outside Q: Qhull's answer is not this polytope's
    on = np.abs(R)
    worst = on[hull.simplices[:, 0]]
    for k in range(1, hull.simplices.shape[1]):
        worst = np.maximum(worst, on[hull.simplices[:, k]])  # (hull facets, rows)
    match = worst.min(axis=1)  # the row closest to carrying each hull facet
    if np.any(match > eps):
        return None  # a facet of conv(V) on no row of Q: a part of Q is missing
    residual = max(violation, float(match.max(initial=0.0)), 1e-16 * scale)
    area = float(hull.area)
    return float(hull.volume), area * residual, V, area


def _facet_prune(A, b, i, lo, hi):
    """Mask of the rows ``j`` that can meet the facet ``F_i ⊆ box ∩ {a_i' x = b_i}``.

    Row ``j`` is redundant on ``F_i`` when ``max {a_j' x : x ∈ [lo, hi], a_i' x = b_i} <= b_j``.
    By weak duality that maximum is at most ``λ b_i + Σ_k max((a_jk - λ a_ik) lo_k,
    (a_jk - λ a_ik) hi_k)`` for every ``λ``; the minimum over the breakpoints
    ``λ = a_jk / a_ik`` is the LP's value. Sound for any ``λ``: a dropped row cannot cut ``F_i``.
    """
    ai, bi = A[i], b[i]
    nz = np.abs(ai) > 1e-14
    lam = np.zeros((len(b), 1 + int(nz.sum())))
    lam[:, 1:] = A[:, nz] / ai[nz]
    best = np.full(len(b), np.inf)
    for k in range(lam.shape[1]):
        C = A - lam[:, k:k + 1] * ai  # (m, n)
        val = lam[:, k] * bi + np.maximum(C * lo, C * hi).sum(axis=1)
        best = np.minimum(best, val)
    keep = best > b - 1e-12 * np.maximum(1.0, np.abs(b))
    keep[i] = False
    return keep


def _facet_frame(a):
    """Orthonormal basis ``N`` (``n x (n-1)``) of ``a^⊥`` for a unit ``a`` (Householder)."""
    n = len(a)
    k = int(np.argmax(np.abs(a)))
    v = a.copy()
    v[k] += math.copysign(1.0, a[k])
    H = np.eye(n) - 2.0 * np.outer(v, v) / (v @ v)
    return np.delete(H, k, axis=1)


def _facet_3d(A, b, i, N, p, box_A, box_b, work: _Work):
    """``(volume, error, radius)`` of the 3-D facet ``F_i`` of a 4-D ``{A x <= b}`` by
    constraint generation: Qhull on a working set of rows (the ``_WORKING`` most aligned
    with ``a_i`` and the box), then every vertex checked against **every** row; violated
    rows join and the facet is recomputed. When no vertex violates a row by more than the
    tolerance, the working set's facet ``F_i' ⊇ F_i`` lies in ``F_i`` (its vertices do),
    so ``F_i' = F_i``; the accepted violation times its surface joins the error."""
    tol = work.tol
    cos = A @ A[i]
    cos[i] = -np.inf
    k = min(len(b) - 1, _WORKING)
    working = np.zeros(len(b), bool)
    working[np.argpartition(-cos, k - 1)[:k] if k > 0 else []] = True
    bound = tol.bound(b)
    for _ in range(len(b)):
        rows = np.vstack([A[working], box_A])
        Af, bf, ok = _unit_rows(rows @ N, np.r_[b[working], box_b] - rows @ p, tol)
        if not ok:
            return None, 0.0, 0.0  # a row parallel to a_i with a negative offset: empty
        try:
            center, radius = lp.chebyshev_ball_trusted(Af, bf, tol=tol, unit_rows=True)
        except SolverError:
            work.failed += 1
            return None, 0.0, None
        if radius == -np.inf:
            return None, 0.0, 0.0
        scale = max(1.0, float(np.max(np.abs(bf))))
        if not radius > tol.bound(scale):  # F_i ⊆ F_i' is as thin: bounded by F_i's radius
            work.thin += 1
            return None, 0.0, max(float(radius), tol.bound(scale))
        out = _triangulated(Af, bf, center, work)
        if out is None:
            work.failed += 1
            return None, 0.0, radius
        vol, err, V, area = out
        X = p + V @ N.T
        excess = X @ A.T - b
        bad = np.any(excess > bound, axis=0) & ~working
        if not bad.any():
            accepted = float(max(np.max(excess, initial=0.0), 0.0))
            return vol, err + area * accepted, radius
        working |= bad
    raise NumericalError(f"volume: constraint generation for facet {i} did not close")


# Rows in the first working set of a 3-D facet (the most aligned with its normal).
_WORKING = 48


def _volume_h(A, b, work: _Work, depth: int = 0):
    """``(volume, error, radius)`` of the bounded ``{A x <= b}`` (unit rows), recursing on
    facets. ``volume`` is ``None`` when the set was not measured: thinner than the tolerance
    (or empty), or Qhull failed; the caller then bounds it by its Chebyshev ``radius`` (see
    the module docstring)."""
    n = A.shape[1]
    tol = work.tol
    try:
        center, radius = lp.chebyshev_ball_trusted(A, b, tol=tol, unit_rows=True)
    except SolverError:  # not measured, and no radius known: the caller bounds it by its own
        work.failed += 1
        return None, 0.0, None
    scale = max(1.0, float(np.max(np.abs(b), initial=1.0)))
    if radius == -np.inf:
        return None, 0.0, 0.0  # empty: contributes nothing
    if not radius > tol.bound(scale):
        work.thin += 1  # within the tolerance of a lower-dimensional set
        return None, 0.0, max(float(radius), tol.bound(scale))
    if n == 1:
        work.base_cases += 1
        up, down = A[:, 0] > 0, A[:, 0] < 0
        return float(np.min(b[up] / A[up, 0]) - np.max(b[down] / A[down, 0])), 1e-16 * scale, radius
    if n <= 3:
        out = _triangulated(A, b, center, work)
        if out is None:
            work.failed += 1
            return None, 0.0, radius
        return out[0], out[1], radius
    # facet decomposition
    I = np.eye(n)
    hi = np.array([lp.maximize_trusted(d, A, b, tol=tol, unit_rows=True).value for d in I])
    lo = -np.array([lp.maximize_trusted(-d, A, b, tol=tol, unit_rows=True).value for d in I])
    pad = tol.bound(scale)  # the box's rows must hold on all of P, not only at the LP optima
    lo, hi = lo - pad, hi + pad
    box_A = np.vstack([I, -I])
    box_b = np.r_[hi, -lo]
    corner = np.where(np.abs(hi - center) > np.abs(lo - center), hi, lo)
    R = float(np.linalg.norm(corner - center))  # the set lies in the ball of radius R around c
    surface = (n - 1) * _ball_volume(n - 1) * R ** (n - 2)  # of an (n-1)-ball of radius R
    h = b - A @ center
    total, err, g, facet_sum = 0.0, 0.0, np.zeros(n), 0.0
    for i in range(len(b)):
        if work.base_cases > MAX_BASE_CASES:
            raise NumericalError(
                f"volume: the facet decomposition needs more than {MAX_BASE_CASES} base cases "
                f"({len(b)} facets in {n} dimensions)")
        N = _facet_frame(A[i])
        p = center + h[i] * A[i]
        if n == 4:
            vol_i, err_i, r_i = _facet_3d(A, b, i, N, p, box_A, box_b, work)
        else:
            keep = _facet_prune(A, b, i, lo, hi)
            # F_i = P ∩ H_i = H_i ∩ box ∩ {kept rows}: the dropped rows hold on H_i ∩ box
            rows = np.vstack([A[keep], box_A])
            Af, bf, ok = _unit_rows(rows @ N, np.r_[b[keep], box_b] - rows @ p, tol)
            if not ok:
                continue  # a row parallel to a_i with a negative offset: F_i is empty
            # one row per hyperplane (a box row can repeat a row of P): the decomposition of
            # F_i sums over its rows, so a repeated facet would count twice
            first = np.unique(group_equal_rows(Af, bf, tol))
            vol_i, err_i, r_i = _volume_h(Af[first], bf[first], work, depth + 1)
        if vol_i is None:  # counted as 0: vol(F_i) <= r_i S(F_i) <= r_i * surface
            r_i = R if r_i is None else min(r_i, R)
            err += h[i] * r_i * surface / n
            continue
        total += h[i] * vol_i / n
        err += h[i] * err_i / n
        g += vol_i * A[i]
        facet_sum += vol_i
    closure = float(np.linalg.norm(g))
    err += closure * R / n
    if depth == 0:
        work.closure = closure / facet_sum if facet_sum > 0 else 0.0
    return total, err, radius


def volume(P, method: str | None = None, tol: Tolerance | None = None) -> VolumeResult:
    """Volume of the polytope ``P`` with the method used and an error estimate.

    Parameters
    ----------
    P : Polytope
    method : {None, "vertices", "halfspaces", "facets"}
        ``None`` chooses: the vertices when they are known; else halfspaces for ``n <= 3``,
        the facet decomposition for ``n = 4`` (its work grows with the facets, not the
        vertices), and for ``n >= 5`` the validated vertex enumeration, falling back to the
        facet decomposition when it fails (whose work grows like ``m^(n-3)``; Büeler et al.
        found triangulations best for polytopes with few vertices). A method may
        be forced to compare them (``"vertices"`` then enumerates the vertices;
        ``"halfspaces"`` runs Qhull's halfspace intersection in any dimension).
    tol : Tolerance, optional
        ``P.tol`` by default.

    Returns
    -------
    VolumeResult

    Raises
    ------
    UnboundedSetError
        ``P`` is unbounded.
    NumericalError
        The chosen method failed (Qhull, or a decomposition beyond :data:`MAX_BASE_CASES`);
        the message says why. No number is returned that was not computed.
    InvalidInputError
        An unknown ``method``.
    """
    if method is not None and method not in METHODS:
        raise InvalidInputError(f"unknown volume method {method!r}; one of {METHODS}")
    tol = resolve(tol if tol is not None else P.tol)
    t0 = time.perf_counter()
    if P.is_empty:
        return VolumeResult(0.0, 0.0, "exact", {"reason": "empty set"})
    if not P.is_bounded:
        raise UnboundedSetError("the volume of an unbounded set is infinite")
    if not P.is_full_dimensional:
        return VolumeResult(0.0, 0.0, "exact", {"reason": "lower-dimensional set"})
    n = P.dim
    fallback = None
    if method is None:
        method = ("vertices" if P.vertices_known or n == 1 or n >= 5 else
                  "halfspaces" if n <= 3 else "facets")
        if method == "vertices" and n >= 5 and not P.vertices_known:
            try:
                _ = P.vertices  # validated enumeration; the facet decomposition if it fails
            except NumericalError as exc:
                method, fallback = "facets", f"vertex enumeration failed: {exc}"
    work = _Work(tol)
    details: dict = {} if fallback is None else {"fallback": fallback}
    if method == "vertices" or n == 1:
        V = P.vertices
        if n == 1:
            value = float(V.max() - V.min())
            return VolumeResult(value, 1e-16 * max(1.0, float(np.max(np.abs(V)))), "exact",
                                {"seconds": time.perf_counter() - t0})
        try:
            hull = ConvexHull(V)
        except QhullError as exc:
            raise NumericalError(f"volume: Qhull's hull of the vertices failed: {exc}") from None
        scale = max(1.0, float(np.max(np.abs(V))))
        value, error = float(hull.volume), float(hull.area) * 1e-15 * scale
        details |= {"vertices": len(V)}
    else:
        A, b = P.A, P.b
        if method == "halfspaces":
            out = _triangulated(A, b, P.interior_point(), work)
            if out is None:
                raise NumericalError("volume: Qhull's halfspace intersection failed or returned "
                                     "a vertex outside the set")
            value, error = out[0], out[1]
        else:
            value, error, _ = _volume_h(A, b, work)
            if value is None:
                raise NumericalError("volume: the facet decomposition failed (Qhull, or a set "
                                     "thinner than the tolerance)")
            details["closure_residual"] = work.closure
        details |= {"facets": len(b), "base_cases": work.base_cases,
                    "thin_facets": work.thin, "failed_facets": work.failed}
    details["seconds"] = time.perf_counter() - t0
    return VolumeResult(value, error, method, details)


def monte_carlo_volume(P, samples: int, rng=None, confidence: float = 0.999,
                       block: int = 100_000) -> tuple[float, float, float]:
    """Hit-or-miss estimate of ``vol(P)`` with a Clopper–Pearson interval.

    ``samples`` points uniform in ``P``'s bounding box ``B``; with ``k`` of them in ``P``,
    ``vol(P) = vol(B) p`` and ``p`` lies in the exact binomial (Clopper & Pearson 1934)
    interval ``[Beta(α/2; k, N-k+1), Beta(1-α/2; k+1, N-k)]`` with probability at least
    ``confidence = 1 - α``. Returns ``(estimate, lower, upper)``. Membership is
    :meth:`Polytope.contains` (to the tolerance); the box comes from certified LPs.

    Raises :class:`UnboundedSetError` for an unbounded ``P``.
    """
    from scipy.stats import beta

    if not samples >= 1:
        raise InvalidInputError(f"samples must be >= 1, got {samples}")
    if not 0 < confidence < 1:
        raise InvalidInputError(f"confidence must be in (0, 1), got {confidence}")
    if P.is_empty:
        return 0.0, 0.0, 0.0
    if not P.is_bounded:
        raise UnboundedSetError("the volume of an unbounded set is infinite")
    lo, hi = P.bounding_box()
    box = float(np.prod(hi - lo))
    rng = np.random.default_rng(rng)
    hits, done = 0, 0
    while done < samples:
        k = min(block, samples - done)
        X = lo + (hi - lo) * rng.random((k, P.dim))
        hits += int(np.count_nonzero(P.contains(X)))
        done += k
    alpha = 1.0 - confidence
    low = 0.0 if hits == 0 else float(beta.ppf(alpha / 2, hits, samples - hits + 1))
    up = 1.0 if hits == samples else float(beta.ppf(1 - alpha / 2, hits + 1, samples - hits))
    return box * hits / samples, box * low, box * up


__all__ = ["MAX_BASE_CASES", "METHODS", "VolumeResult", "monte_carlo_volume", "volume"]
