"""Redundancy removal through the dual hull: every decision it takes is one an LP takes.

The dual-hull pass (:func:`polyset.redundancy._dual_hull_decisions`) decides the rows of a
bounded set at once from Qhull's hull of the polar; it is only a fast path, so its verdicts
are checked here against independent LPs, and the minimal form it gives against the LP-only
path, on random sets crowded with redundant, weakly redundant (through a vertex) and nearly
redundant rows.
"""

from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from strategies import seeds

from polyset import Polytope, lp, redundancy
from polyset.tolerance import DEFAULT, normalize_rows


def crowded(n, seed):
    """A bounded set with many redundant rows: random tangent-or-beyond rows, rows through
    its vertices (weakly redundant), rows just inside or just outside tolerance."""
    rng = np.random.default_rng(seed)
    m = int(rng.integers(4 * n + 1, 12 * n))
    N = rng.normal(size=(m, n))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    b = rng.uniform(0.5, 1.5, size=m)
    A = np.vstack([N, np.eye(n), -np.eye(n)])
    b = np.r_[b, 2 * np.ones(2 * n)]
    V = Polytope(A, b).vertices
    extra_A, extra_b = [], []
    for v in V[rng.choice(len(V), size=min(len(V), 3 * n), replace=False)]:
        d = v - V.mean(axis=0) + 0.3 * rng.normal(size=n)
        d /= np.linalg.norm(d)
        # Through a vertex, or 1e-10 beyond (redundant to tolerance), or 1e-6 inside (a cut).
        extra_A.append(d)
        extra_b.append(np.max(V @ d) + rng.choice([0.0, 1e-10, -1e-6]))
    return np.vstack([A, extra_A]), np.r_[b, extra_b]


@contextmanager
def hull_up_to_dimension(dim):
    """Set the largest dimension the dual-hull pass is tried in (0: never)."""
    saved = redundancy._HULL_MAX_DIM
    redundancy._HULL_MAX_DIM = dim
    try:
        yield
    finally:
        redundancy._HULL_MAX_DIM = saved


def lp_value_over_others(A, b, i, alive):
    others = np.flatnonzero(alive)
    others = others[others != i]
    res = lp.maximize(A[i], np.vstack([A[others], A[i]]), np.r_[b[others], b[i] + 1.0])
    assert res.status == lp.OPTIMAL
    return res.value


@given(st.integers(2, 5), seeds())
def test_every_dual_hull_decision_is_the_lps_decision(n, seed):
    A, b = crowded(n, seed)
    A, b, _ = normalize_rows(A, b)
    A, b, opposite, _ = redundancy._dedupe_parallel(A, b, DEFAULT)
    center, radius = lp.chebyshev_ball(A, b)
    decided = redundancy._dual_hull_decisions(A, b, center, DEFAULT)
    assert decided is not None
    keep, drop = decided
    assert not set(keep) & set(drop)
    alive = np.ones(len(b), bool)
    alive[drop] = False
    kept = np.zeros(len(b), bool)
    kept[keep] = True
    for i in drop:  # redundant given the rows certified to stay alone: re-proven by an LP
        assert lp_value_over_others(A, b, i, kept) <= b[i] + DEFAULT.bound(b[i])
    for i in keep:  # a facet: without it the set grows beyond tolerance
        assert lp_value_over_others(A, b, i, alive) > b[i] + DEFAULT.bound(b[i])


@given(st.integers(2, 5), seeds())
def test_minimal_form_through_the_dual_hull_equals_the_lp_only_form(n, seed):
    A, b = crowded(n, seed)
    fast = redundancy.minimal_hrep(A, b)
    with hull_up_to_dimension(0):
        slow = redundancy.minimal_hrep(A, b)
    assert fast[0].shape == slow[0].shape
    assert np.allclose(fast[0], slow[0], atol=1e-9) and np.allclose(fast[1], slow[1], atol=1e-9)


def test_rows_through_a_corner_are_dropped_and_a_corner_cut_is_kept():
    """The square [-1, 1]^2 with rows through its corners (weakly redundant: they touch the
    set in one point), rows 1e-10 beyond them (redundant to tolerance) and one row cutting
    a corner by 1e-6 (a facet, 1e-6 long)."""
    corners = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], float)
    A = [np.eye(2), -np.eye(2)]
    b = [np.ones(2), np.ones(2)]
    for v in corners:
        for angle in (0.2, 0.7, 1.1):
            d = np.array([np.cos(angle) * np.sign(v[0]), np.sin(angle) * np.sign(v[1])])
            A.append(d[None, :])
            b.append([d @ v])
            A.append(d[None, :])
            b.append([d @ v + 1e-10])
    cut = np.array([1.0, 1.0]) / np.sqrt(2)
    A.append(cut[None, :])
    b.append([cut @ corners[0] - 1e-6])
    A, b = np.vstack(A), np.concatenate(b)
    An, bn, _ = normalize_rows(A, b)
    Ad, bd, _, _ = redundancy._dedupe_parallel(An, bn, DEFAULT)
    center, _ = lp.chebyshev_ball(Ad, bd)
    keep, drop = redundancy._dual_hull_decisions(Ad, bd, center, DEFAULT)
    assert len(keep) + len(drop) <= len(bd)
    P = Polytope(A, b)
    assert P.n_constraints == 5
    assert np.min(np.linalg.norm(P.A - cut, axis=1)) < 1e-12
    assert Polytope(A, b) == Polytope(np.vstack([np.eye(2), -np.eye(2), cut]),
                                      np.r_[np.ones(4), cut @ corners[0] - 1e-6])


def test_an_unbounded_set_is_left_to_the_lps():
    A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, 1.0], [1.0, 3.0], [1.0, 2.0],
                  [3.0, 1.0], [1.0, 5.0], [5.0, 1.0]])
    A, b, _ = normalize_rows(A, np.ones(len(A)))
    center = np.array([-1.0, -1.0])
    assert redundancy._dual_hull_decisions(A, b, center, DEFAULT) is None
    P = Polytope(A, b)
    assert not P.is_bounded
    alive = np.ones(len(b), bool)
    for i in range(len(b)):  # the plain sequential LP loop, as the reference
        if lp_value_over_others(A, b, i, alive) <= b[i] + DEFAULT.bound(b[i]):
            alive[i] = False
    assert P.n_constraints == alive.sum()
    assert Polytope(A[alive], b[alive]) == P


@pytest.mark.parametrize("cut, facets", [(5e-9, 4), (1e-6, 5)])
def test_a_ray_certifies_a_facet_only_beyond_tolerance(cut, facets):
    """The square [-1, 1]^2 with its corner (1, 1) cut by ``cut``: a cut of 5e-9 is within
    the tolerance (1.1e-8), so the row is redundant by the LP's rule and must go, although
    the ray along its normal hits it first (an earlier rule certified every first hit with a
    relative margin of 1e-9 and kept it); a cut of 1e-6 is a facet."""
    a = np.array([1.0, 1.0]) / np.sqrt(2)
    A = np.vstack([np.eye(2), -np.eye(2), a])
    b = np.r_[np.ones(4), np.sqrt(2) - cut]
    P = Polytope(A, b)
    assert P.n_constraints == facets
    kept = np.min(np.linalg.norm(P.A - a, axis=1)) < 1e-12
    assert kept == (facets == 5)


@pytest.mark.parametrize("first", ["flatter", "steeper"])
def test_a_near_parallel_copy_is_merged_only_when_nothing_beyond_the_tolerance_is_lost(first):
    """A wedge 1e4 long whose facets lie at distance 1 from the origin: two rows turned 1e-8
    apart agree to the tolerance on the scale max |b| = 1, yet at the apex they differ by
    1e-4, and the steeper one shortens the set by 0.5. Whichever order they come in, the
    minimal form keeps the set (its apex where an LP over the input rows puts it) and drops
    only the copy that holds on it to tolerance (the merged set errs outward, within it)."""
    th, dl = 1e-4, 1e-8
    flatter, steeper = [np.sin(th), np.cos(th)], [np.sin(th + dl), np.cos(th + dl)]
    pair = [flatter, steeper] if first == "flatter" else [steeper, flatter]
    A = np.array(pair + [[np.sin(th), -np.cos(th)], [-1.0, 0.0]])
    b = np.array([1.0, 1.0, 1.0, 0.0])
    P = Polytope(A, b)
    apex = lp.maximize(np.array([1.0, 0.0]), A, b).value
    Q = Polytope(P.A, P.b)  # the minimal rows alone
    assert Q.support(np.array([1.0, 0.0])) == pytest.approx(apex, abs=1e-6)
    assert P.n_constraints == 3
    assert np.min(np.linalg.norm(P.A - np.array(steeper), axis=1)) < 1e-12


def test_constraint_generation_decides_redundancy_like_the_lp_over_all_rows(monkeypatch):
    """A 6-D set with 520 rows (many redundant), the working-set LPs switched on from 400
    rows: they keep exactly the rows the LP over all rows keeps."""
    import polyset.redundancy as red

    monkeypatch.setattr(red, "_WORKING_MIN_ROWS", 400)
    monkeypatch.setattr(red, "_WORKING_ROWS_PER_DIM", 20)

    rng = np.random.default_rng(3)
    N = rng.normal(size=(520, 6))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    b = rng.uniform(0.8, 1.6, size=520)
    calls = []
    real = red._lp_redundancy_working
    monkeypatch.setattr(red, "_lp_redundancy_working", lambda *a: calls.append(1) or real(*a))
    A1, b1, _, _ = red.minimal_hrep(N, b)
    assert len(calls) > 100
    assert 50 < len(b1) < 500  # both kinds of rows are there
    monkeypatch.setattr(red, "_WORKING_MIN_ROWS", 10**9)
    A2, b2, _, _ = red.minimal_hrep(N, b)
    assert len(b1) == len(b2) and np.allclose(A1, A2) and np.allclose(b1, b2)
