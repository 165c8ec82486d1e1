"""Volume of polytopes (polyset.measure): exact volumes of the cube, the simplex and the
cross-polytope; properties under affine maps; agreement of the three methods; the error
estimate covering a planted error; a Monte-Carlo (Clopper–Pearson) cross-check.

Lasserre, JOTA 39(3), 1983 (the facet decomposition); Büeler, Enge & Fukuda 2000 (the
exact volumes of these families are their test set too).
"""

from itertools import product
from math import factorial

import numpy as np
import pytest
from hypothesis import given, settings
from strategies import h_polytopes, seeds

import polyset.measure as measure
from polyset import InvalidInputError, Polytope, UnboundedSetError, monte_carlo_volume, volume


def cube(n, half=1.0):
    return Polytope.from_box(-half * np.ones(n), half * np.ones(n))


def simplex(n):
    """{x >= 0, Σ x <= 1}: volume 1/n!."""
    return Polytope(np.vstack([-np.eye(n), np.ones((1, n))]), np.r_[np.zeros(n), 1.0])


def cross_polytope(n):
    """{Σ |x_i| <= 1} by its 2^n rows: volume 2^n / n!."""
    S = np.array(list(product([-1.0, 1.0], repeat=n)))
    return Polytope(S, np.ones(len(S)))


EXACT = [(f"cube{n}", lambda n=n: cube(n), 2.0**n) for n in range(1, 7)] + \
    [(f"simplex{n}", lambda n=n: simplex(n), 1 / factorial(n)) for n in range(1, 6)] + \
    [(f"cross{n}", lambda n=n: cross_polytope(n), 2.0**n / factorial(n)) for n in range(2, 6)]


@pytest.mark.parametrize("name,make,exact", EXACT, ids=[e[0] for e in EXACT])
def test_exact_volumes_of_the_cube_simplex_and_cross_polytope(name, make, exact):
    n = make().dim
    res = volume(make())
    assert res.method == ("exact" if n == 1 else "halfspaces" if n <= 3 else
                          "facets" if n == 4 else "vertices")
    forced = [res] + ([volume(make(), method="facets")] if n >= 2 else [])
    for r in forced:
        assert r.value == pytest.approx(exact, rel=1e-10)
        assert abs(r.value - exact) <= r.error + 1e-14 * exact
        # from 5-D on, rows touching a facet in a lower-dimensional face are bounded by the
        # tolerance times a surface bound, a pessimistic but rigorous part of the estimate
        assert r.relative_error < (1e-8 if n <= 4 or r.method == "vertices" else 1e-4)


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_every_method_agrees_on_the_cross_polytope(n):
    P = cross_polytope(n)
    values = {m: volume(P, method=m).value for m in measure.METHODS}
    for v in values.values():
        assert v == pytest.approx(2.0**n / factorial(n), rel=1e-10)


def test_the_facet_decomposition_is_used_for_h_sets_in_4d_and_reports_its_work():
    res = volume(cube(4, 2.0))
    assert res.method == "facets" and res.details["facets"] == 8
    assert res.details["failed_facets"] == 0 and res.details["closure_residual"] < 1e-12
    assert "Lasserre" in res.describe()


def _h_method(P):
    """The H-representation method of the dimension (the facet decomposition from 4-D)."""
    return "halfspaces" if P.dim <= 3 else "facets"


@settings(max_examples=40)
@given(h_polytopes(2, 5), seeds())
def test_volume_scales_with_the_determinant_of_a_linear_map(P, seed):
    rng = np.random.default_rng(seed)
    T = rng.normal(size=(P.dim, P.dim)) + 2 * np.eye(P.dim)
    image = P.affine_map(T)
    image = Polytope(image.A, image.b)  # H-form only: no vertices known
    assert volume(image, method=_h_method(P)).value == pytest.approx(
        abs(np.linalg.det(T)) * volume(P, method=_h_method(P)).value, rel=1e-8)


@settings(max_examples=40)
@given(h_polytopes(2, 5), seeds())
def test_volume_is_invariant_under_translation(P, seed):
    t = np.random.default_rng(seed).normal(size=P.dim) * 10
    Q = P.translate(t)
    assert volume(Polytope(Q.A, Q.b), method=_h_method(P)).value == pytest.approx(
        volume(P, method=_h_method(P)).value, rel=1e-9)


@settings(max_examples=60)
@given(h_polytopes(2, 5))
def test_the_h_methods_agree_with_qhulls_triangulation_of_the_vertices(P):
    by_vertices = volume(Polytope.from_vertices(P.vertices), method="vertices")
    by_h = volume(Polytope(P.A, P.b), method=_h_method(P))
    assert by_h.value == pytest.approx(by_vertices.value, rel=1e-9)
    assert abs(by_h.value - by_vertices.value) <= by_h.error + 1e-12 * by_vertices.value


def test_a_planted_error_in_one_facet_is_covered_by_the_error_estimate(monkeypatch):
    """One 3-D facet volume 10 % too large: the result is wrong, and the closure residual
    Σ vol(F_i) a_i (0 for exact facets) makes the error estimate cover it (h_i <= R)."""
    real = measure._triangulated
    calls = {"n": 0}

    def planted(A, b, center, work):
        out = real(A, b, center, work)
        calls["n"] += 1
        return (out[0] * 1.1, *out[1:]) if calls["n"] == 3 else out

    monkeypatch.setattr(measure, "_triangulated", planted)
    P = cross_polytope(4)
    res = volume(P)
    exact = 16 / 24
    assert abs(res.value - exact) > 1e-3 * exact  # the planted error is in the value
    assert abs(res.value - exact) <= res.error
    assert res.details["closure_residual"] > 1e-3


def test_monte_carlo_interval_contains_the_volume_of_a_random_4d_polytope():
    rng = np.random.default_rng(7)
    N = rng.normal(size=(30, 4))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    P = Polytope(N, rng.uniform(0.5, 1.5, size=30))
    est, lo, hi = monte_carlo_volume(P, 200_000, rng=1, confidence=0.999)
    v = volume(P)
    assert v.method == "facets" and lo <= v.value <= hi
    assert hi - lo < 0.05 * est  # a test that can fail: the interval is narrow


def test_empty_lower_dimensional_and_unbounded_sets():
    assert volume(Polytope.empty(4)).value == 0.0
    flat = Polytope(np.eye(4), np.ones(4), np.array([[1.0, 0, 0, 0]]), [0.0]) & cube(4)
    assert volume(flat).value == 0.0 and volume(flat).method == "exact"
    with pytest.raises(UnboundedSetError):
        volume(Polytope(np.array([[1.0, 0, 0, 0]]), [1.0]))
    with pytest.raises(InvalidInputError):
        volume(cube(2), method="lasserre")


def test_polytope_volume_is_the_measure_value():
    P = cross_polytope(4)
    assert P.volume() == volume(P).value
