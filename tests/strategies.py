"""Hypothesis strategies for random polytopes (dimensions 1-5)."""

import numpy as np
from hypothesis import strategies as st

from polyset import Polytope


@st.composite
def seeds(draw):
    return draw(st.integers(0, 2**31 - 1))


@st.composite
def h_polytopes(draw, min_dim=1, max_dim=5):
    """Bounded, full-dimensional H-polytopes: random half-spaces at distance 0.3..2 from a
    random center, plus a bounding box so that every draw is bounded."""
    n = draw(st.integers(min_dim, max_dim))
    rng = np.random.default_rng(draw(seeds()))
    m = draw(st.integers(0, 2 * n + 4))
    N = rng.normal(size=(m, n))
    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-9)
    c = rng.uniform(-1, 1, size=n)
    b = N @ c + rng.uniform(0.3, 2.0, size=m)
    box = rng.uniform(1.0, 3.0, size=n)
    A = np.vstack([N, np.eye(n), -np.eye(n)])
    bb = np.r_[b, box + c, box - c]
    return Polytope(A, bb)


@st.composite
def v_polytopes(draw, min_dim=1, max_dim=5):
    """Full-dimensional V-polytopes: hull of n+1..3n+3 random points around a center."""
    n = draw(st.integers(min_dim, max_dim))
    rng = np.random.default_rng(draw(seeds()))
    k = draw(st.integers(n + 1, 3 * n + 3))
    V = rng.uniform(-1, 1, size=(k, n)) * rng.uniform(0.5, 2.0)
    V = np.vstack([V, np.eye(n) * 1.5, -np.eye(n) * 1.5]) + rng.uniform(-1, 1, size=n)
    return Polytope.from_vertices(V)


def polytopes(min_dim=1, max_dim=5):
    return st.one_of(h_polytopes(min_dim, max_dim), v_polytopes(min_dim, max_dim))


@st.composite
def polytope_pairs(draw, max_dim=4):
    P = draw(polytopes(1, max_dim))
    Q = draw(polytopes(P.dim, P.dim))
    return P, Q


@st.composite
def small_boxes(draw, n):
    rng = np.random.default_rng(draw(seeds()))
    w = rng.uniform(0.15, 0.4, size=n)   # > |c|: the box contains the origin
    c = rng.uniform(-0.1, 0.1, size=n)
    return Polytope.from_box(c - w, c + w)
