"""Discrete-time LQR, ``u = -K x`` (python-control's sign convention).

``K = (R + B'PB)^{-1} B'PA`` with ``P`` the stabilizing solution of the DARE
``P = A'PA - A'PB (R + B'PB)^{-1} B'PA + Q``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from polyset.polytope import as_matrix

from .errors import DimensionError, NotStabilizableError


def uncontrollable_unstable_modes(A, B, tol: float = 1e-9) -> list[complex]:
    """Eigenvalues ``|λ| >= 1`` that fail the PBH test ``rank [A - λI, B] = n``."""
    n = A.shape[0]
    bad = []
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1 - tol:
            M = np.hstack([A - lam * np.eye(n), B])
            s = np.linalg.svd(M, compute_uv=False)
            if s[-1] <= tol * max(1.0, s[0]):
                bad.append(complex(lam))
    return bad


def undetectable_unstable_modes(A, Q, tol: float = 1e-9) -> list[complex]:
    """Eigenvalues ``|λ| >= 1`` of ``A`` unobservable through ``Q^{1/2}``."""
    w, V = np.linalg.eigh((Q + Q.T) / 2)
    C = (V * np.sqrt(np.clip(w, 0, None))) @ V.T
    return uncontrollable_unstable_modes(A.T, C.T, tol)


def lqr(A, B, Q, R):
    """``(K, P)`` for ``u = -K x`` minimizing ``Σ x'Qx + u'Ru`` (see module docstring).

    Raises :class:`NotStabilizableError` if ``(A, B)`` is not stabilizable or ``(A, Q^½)``
    is not detectable (then no stabilizing DARE solution exists), naming the modes.
    """
    A = as_matrix(A, "A")
    B = as_matrix(B, "B", rows=A.shape[0])
    n, m = B.shape
    Q = as_matrix(np.atleast_2d(Q), "Q", rows=n, cols=n)
    R = as_matrix(np.atleast_2d(R), "R", rows=m, cols=m)
    if np.min(np.linalg.eigvalsh((Q + Q.T) / 2)) < -1e-12:
        raise DimensionError("Q must be positive semidefinite")
    if np.min(np.linalg.eigvalsh((R + R.T) / 2)) <= 0:
        raise DimensionError("R must be positive definite")
    bad = uncontrollable_unstable_modes(A, B)
    if bad:
        raise NotStabilizableError(f"(A, B) is not stabilizable: uncontrollable modes {bad}")
    bad = undetectable_unstable_modes(A, Q)
    if bad:
        raise NotStabilizableError(f"(A, Q^1/2) is not detectable: unobservable modes {bad}")
    try:
        P = solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise NotStabilizableError(f"the DARE has no stabilizing solution: {exc}") from None
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    rho = max(abs(np.linalg.eigvals(A - B @ K)))
    if rho >= 1:
        raise NotStabilizableError(f"DARE solution does not stabilize: spectral radius {rho:.6f}")
    return K, (P + P.T) / 2
