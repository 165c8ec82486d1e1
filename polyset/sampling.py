"""Uniform sampling of a bounded polytope by hit-and-run.

Each chain starts at the Chebyshev center (in the affine hull for lower-dimensional sets)
and repeats: draw a direction ``d`` uniformly on the unit sphere of the hull, compute the
chord ``{x + t d} ∩ P = [t_lo, t_hi]`` from the inequalities, move to ``x + t d`` with ``t``
uniform on the chord. Hit-and-run's stationary distribution is uniform on ``P``.

Mixing, as implemented: ``burn_in`` steps per chain before the first kept point (default
``100 n``) and ``thin`` steps between kept points (default ``10 n``), ``n`` the dimension of
the hull; ``chains`` independent chains (default ``min(count, 64)``) advance together,
vectorized. The output depends only on the arguments and the seed.
"""

from __future__ import annotations

import numpy as np

from .errors import EmptySetError, InvalidInputError, UnboundedSetError


def sample(P, count: int, rng=None, *, burn_in: int | None = None, thin: int | None = None,
           chains: int | None = None) -> np.ndarray:
    """``count`` points of ``P`` (``count x n``), approximately uniform (see module doc)."""
    if int(count) != count or count < 0:
        raise InvalidInputError(f"sample count must be a non-negative integer, got {count}")
    count = int(count)
    if P.is_empty:
        raise EmptySetError("cannot sample from an empty set")
    if not P.is_bounded:
        raise UnboundedSetError("uniform sampling needs a bounded set")
    rng = np.random.default_rng(rng)
    A, b, Ae, be = P._minimal()
    center, _ = P.chebyshev_ball()
    n = P.dim
    if len(be):
        N = np.linalg.svd(Ae)[2][np.linalg.matrix_rank(Ae):].T
    else:
        N = np.eye(n)
    k = N.shape[1]
    if count == 0:
        return np.zeros((0, n))
    if k == 0:
        return np.tile(center, (count, 1))
    burn_in = 100 * k if burn_in is None else int(burn_in)
    thin = 10 * k if thin is None else max(1, int(thin))
    chains = min(count, 64) if chains is None else max(1, int(chains))
    AN = A @ N  # rows in hull coordinates
    X = np.tile(center, (chains, 1))
    per_chain = -(-count // chains)
    out = np.empty((chains, per_chain, n))

    def step(X):
        D = rng.normal(size=(chains, k))
        D /= np.linalg.norm(D, axis=1, keepdims=True)
        AD = D @ AN.T                      # (chains, m)
        slack = b - X @ A.T                # (chains, m)
        slack = np.maximum(slack, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = slack / AD
        hi = np.min(np.where(AD > 0, t, np.inf), axis=1)
        lo = np.max(np.where(AD < 0, t, -np.inf), axis=1)
        u = rng.uniform(size=chains)
        tt = lo + u * (hi - lo)
        return X + (tt[:, None] * D) @ N.T

    for _ in range(burn_in):
        X = step(X)
    for j in range(per_chain):
        for _ in range(thin):
            X = step(X)
        out[:, j] = X
    return out.transpose(1, 0, 2).reshape(-1, n)[:count]
