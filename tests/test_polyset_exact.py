"""Float results against the exact rational engine (``polyset.exact``) on small cases.

pycddlib-standalone 3.0 has no ``cdd.gmp`` module, so the oracle is polyset's own exact
enumeration in ``Fraction`` arithmetic (every float input converted exactly).
"""

import numpy as np
from hypothesis import given
from strategies import h_polytopes, seeds

from polyset.exact import exact_contains, exact_facet_rows, exact_vertices


@given(h_polytopes(2, 3))
def test_vertices_agree_with_exact_enumeration(P):
    A, b = P._raw_h()[:2]
    exact = np.array([[float(x) for x in v] for v in exact_vertices(A, b)])
    V = P.vertices
    assert len(V) == len(exact)
    for v in V:
        assert np.min(np.max(np.abs(exact - v), axis=1)) < 1e-9


@given(h_polytopes(2, 3))
def test_minimal_facets_agree_with_exact_facets(P):
    A, b = P._raw_h()[:2]
    facets = exact_facet_rows(A, b)
    assert len(facets) == P.n_constraints
    for i in facets:
        a = A[i] / np.linalg.norm(A[i])
        assert np.min(np.linalg.norm(P.A - a, axis=1)) < 1e-9


@given(h_polytopes(2, 3), seeds())
def test_containment_verdicts_agree_with_exact_arithmetic(P, seed):
    A, b = P._raw_h()[:2]
    lo, hi = P.bounding_box()
    X = np.random.default_rng(seed).uniform(lo - 0.3, hi + 0.3, size=(40, P.dim))
    slack = np.min(b - X @ A.T, axis=1)
    clear = np.abs(slack) > 1e-6       # away from the tolerance band, verdicts must agree
    float_verdict = P.contains(X)
    for x, f, c in zip(X, float_verdict, clear):
        if c:
            assert f == exact_contains(A, b, x)
