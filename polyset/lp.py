"""The one LP layer of the suite.

Every linear program of polyset and mpcverify goes through :func:`maximize`::

    maximize   c' x
    subject to A x <= b,   Ae x = be

Two solvers stand behind it:

* DAQP (dense dual active-set, proximal-point iterations for LPs) is tried first: for the
  small dense LPs of set computations it answers in tens of microseconds. Its answer is only
  accepted with a certificate: the primal point is re-verified against every constraint, the
  dual multipliers are checked for sign and stationarity (``A' y + Ae' z = c``, ``y >= 0``) and
  the duality gap ``b' y + be' z - c' x`` must vanish to tolerance.
* HiGHS (through scipy) answers everything DAQP cannot certify. Its optimum gets the same
  certificate (the point re-verified, its multipliers checked for sign, stationarity and
  gap; a presolve-free re-solve is tried if they fail). Its "infeasible" and
  "unbounded" statuses are not trusted as they stand (scipy 1.17 reports some unbounded LPs
  as infeasible with presolve on): infeasibility is confirmed by a presolve-free feasibility
  LP, unboundedness by a verified recession direction ``d`` with ``A d <= 0``, ``Ae d = 0``,
  ``c' d = 1``.

A result that can be neither certified nor confirmed raises :class:`SolverError`.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import daqp
import numpy as np
from scipy.optimize import linprog

from .errors import InvalidInputError, SolverError
from .tolerance import Tolerance, resolve

OPTIMAL, INFEASIBLE, UNBOUNDED = "optimal", "infeasible", "unbounded"


class LPResult(NamedTuple):
    """Outcome of :func:`maximize`.

    ``status`` is ``"optimal"``, ``"infeasible"`` or ``"unbounded"``; ``value`` is the optimal
    value (``-inf`` if infeasible, ``+inf`` if unbounded); ``x`` a verified optimal point
    (or ``None``); ``solver`` names the solver whose answer was certified; ``y`` the certified
    multipliers ``y >= 0`` of the inequalities ``A x <= b`` of an optimal answer.
    """

    status: str
    value: float
    x: np.ndarray | None
    solver: str
    y: np.ndarray | None = None  # None only for infeasible or unbounded answers


class _Stats:
    """Counts of LPs per solver, for benchmarks and for the appendix of reports."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.daqp = 0
        self.highs = 0

    @property
    def total(self) -> int:
        return self.daqp + self.highs


stats = _Stats()


def _empty(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((0, n)), np.zeros(0)


def _row_norms(M) -> np.ndarray:
    return np.maximum(np.sqrt(np.einsum("ij,ij->i", M, M)), 1e-300)


def _violation(A, b, Ae, be, x) -> float:
    """Largest constraint violation of ``x``, on unit-normalized rows."""
    worst = 0.0
    if len(b):
        worst = max(worst, float(((A @ x - b) / _row_norms(A)).max()))
    if len(be):
        worst = max(worst, float((np.abs(Ae @ x - be) / _row_norms(Ae)).max()))
    return worst


def _feasible(A, b, Ae, be, x, tol: Tolerance) -> bool:
    """Whether ``x`` satisfies every row to the policy's bound for that row."""
    if len(b) and np.any((A @ x - b) / _row_norms(A) > tol.bound(b)):
        return False
    return not (len(be) and np.any(np.abs(Ae @ x - be) / _row_norms(Ae) > tol.bound(be)))


# Constant DAQP inputs, built once per shape (DAQP reads them and never writes them;
# ``test_lp_leaves_cached_inputs_untouched`` checks that).
_CONSTANTS: dict[tuple, np.ndarray] = {}


def _constant(shape, value, dtype=np.float64) -> np.ndarray:
    key = (shape, value, dtype)
    arr = _CONSTANTS.get(key)
    if arr is None:
        arr = _CONSTANTS[key] = np.full(shape, value, dtype)
    return arr


def _writable(M) -> np.ndarray:
    # DAQP needs writable C-contiguous float buffers (polyset's own arrays are read-only).
    if M.flags.writeable and M.flags.c_contiguous and M.dtype == np.float64:
        return M
    return np.array(M, dtype=float, order="C")


def _try_daqp(c, A, b, Ae, be, tol: Tolerance, unit_rows: bool = False) -> LPResult | None:
    """DAQP's answer with its certificate, or ``None`` when it cannot be certified.

    The certificate, each part on the scale of the policy (:mod:`polyset.tolerance`):
    primal, every row ``(a_i x - b_i) / ||a_i|| <= tol.bound(b_i)`` (equalities in ``|.|``);
    dual, :func:`_dual_certified` (the one HiGHS's answers get too).

    ``unit_rows`` is the caller's promise that every row of ``A`` and ``Ae`` has unit norm
    (the primal check then needs no row norms).
    """
    n = len(c)
    m, me = len(b), len(be)
    if m + me == 0:
        return None
    if me:
        C = np.vstack([A, Ae])
        upper = np.concatenate([b, be])
        lower = np.concatenate([np.full(m, -1e30), be])
        sense = np.concatenate([np.zeros(m, np.int32), np.full(me, 5, np.int32)])
    else:
        C, upper = _writable(A), _writable(b)
        lower = _constant(m, -1e30)
        sense = _constant(m, 0, np.int32)
    stats.daqp += 1
    x, _, flag, info = daqp.solve(_constant((n, n), 0.0), -c, C, upper, lower, sense,
                                  eps_prox=1e-2, primal_tol=tol.lp, iter_limit=5000)
    if flag != 1:
        return None
    # One numpy call costs microseconds here: ndarray.dot, in-place updates and arg-reductions
    # are the cheap forms. Every comparison is written so that a NaN fails it.
    lam = info["lam"]
    r = C.dot(x)
    r -= upper
    if me:
        r[m:] = np.abs(r[m:])
    # tol.bound(0) is the smallest per-row bound; only a row beyond it needs its own.
    if not r[r.argmax()] <= (tol.bound(0.0) if unit_rows else 0.0):
        if not unit_rows:
            r = r / _row_norms(C)
        if not np.all(r <= tol.bound(upper)):
            return None
    return _dual_certified(c, C, upper, lam, m, x, "daqp", tol)


def _dual_certified(c, C, upper, lam, m, x, solver: str, tol: Tolerance) -> LPResult | None:
    """The optimum ``x`` (already re-verified) with multipliers ``lam`` for the rows
    ``C x <= upper`` (the first ``m``; the rest equalities), or ``None`` unless they pass:

    * dual sign: ``y >= -absolute * max(1, ||c||)``;
    * stationarity: ``||C' lam - c|| <= absolute * max(1, ||c||)``;
    * gap: ``|upper' lam - c'x| <= absolute + relative * max(1, |c'x|, sum_i |upper_i lam_i|)``
      (judged on the terms of ``upper' lam``: their cancellation is rounding).
    """
    cc = float(c.dot(c))
    dual_tol = tol.absolute * (1.0 if cc <= 1.0 else cc ** 0.5)
    # (argmin is the cheap form of a minimum here; the equality part has no sign.)
    y_min = float(lam[lam.argmin()] if 0 < m == len(lam) else lam[:m].min(initial=0.0))
    if not y_min >= -dual_tol:
        return None
    resid = C.T.dot(lam)
    resid -= c
    if not float(resid.dot(resid)) <= dual_tol * dual_tol:
        return None
    if y_min < 0.0:  # the dual bound uses y >= 0 only
        lam = lam.copy()
        lam[:m] = np.maximum(lam[:m], 0.0)
    primal = float(c.dot(x))
    gap = abs(float(upper.dot(lam)) - primal)
    if not gap <= tol.bound(primal):  # the cheap bound first; the terms only if it fails
        finite = np.abs(upper) < 1e29  # rows at DAQP's infinity are absent
        terms = float(np.abs(upper[finite]) @ np.abs(lam[finite]))
        if not gap <= tol.bound(max(abs(primal), terms)):
            return None
    return LPResult(OPTIMAL, primal, x, solver, lam[:m])


def dual_certified_many(c, C, upper, lam, x, tol: Tolerance):
    """:func:`_dual_certified` row by row for ``r`` LPs with inequalities only, already
    solved: objectives ``c`` (r, n), rows ``C`` (r, k, n) with offsets ``upper`` (r, k),
    multipliers ``lam`` (r, k) and points ``x`` (r, n), re-verified by the caller. Returns
    ``(certified, values)``, a mask and the values ``c'x``, (r,) each."""
    dual_tol = tol.absolute * np.maximum(1.0, np.sqrt((c * c).sum(axis=1)))
    resid = (C * lam[:, :, None]).sum(axis=1) - c
    primal = (c * x).sum(axis=1)
    y = np.maximum(lam, 0.0)  # the dual bound uses y >= 0 only
    gap = abs((y * upper).sum(axis=1) - primal)
    terms = abs(y * upper).sum(axis=1)
    certified = ((lam >= -dual_tol[:, None]).all(axis=1)
                 & ((resid * resid).sum(axis=1) <= dual_tol * dual_tol)
                 & (gap <= tol.bound(np.maximum(abs(primal), terms))))
    return certified, primal


def _highs(c, A, b, Ae, be, tol: Tolerance, presolve: bool):
    stats.highs += 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return linprog(
            -c,
            A_ub=A if len(b) else None,
            b_ub=b if len(b) else None,
            A_eq=Ae if len(be) else None,
            b_eq=be if len(be) else None,
            bounds=[(None, None)] * len(c),
            method="highs",
            options={
                "presolve": presolve,
                "primal_feasibility_tolerance": max(tol.lp, 1e-10),
                "dual_feasibility_tolerance": max(tol.lp, 1e-10),
            },
        )


def _highs_certified(res, c, A, b, Ae, be, tol: Tolerance) -> LPResult | None:
    """HiGHS's optimum with the certificate DAQP's answers get (primal point re-verified;
    multipliers: sign, stationarity, gap), or ``None``."""
    if res.status != 0:
        return None
    x = np.asarray(res.x)
    if not _feasible(A, b, Ae, be, x, tol):
        return None
    # scipy reports d(min -c'x)/d(b): the multipliers of max c'x are their negatives.
    y = -np.asarray(res.ineqlin.marginals) if len(b) else np.zeros(0)
    z = -np.asarray(res.eqlin.marginals) if len(be) else np.zeros(0)
    return _dual_certified(c, np.vstack([A, Ae]), np.r_[b, be], np.r_[y, z], len(b), x,
                           "highs", tol)


def _feasible_point(A, b, Ae, be, tol: Tolerance) -> np.ndarray | None:
    """A verified feasible point, or ``None`` when HiGHS (presolve off) says infeasible."""
    n = A.shape[1]
    res = _highs(np.zeros(n), A, b, Ae, be, tol, presolve=False)
    if res.status == 0:
        x = np.asarray(res.x)
        if _feasible(A, b, Ae, be, x, tol):
            return x
        raise SolverError("HiGHS returned a feasible point that violates the constraints",
                          status=f"violation {_violation(A, b, Ae, be, x):.3e}")
    if res.status == 2:
        return None
    raise SolverError("feasibility LP not solved", status=res.message)


def _recession_direction(c, A, Ae, tol: Tolerance) -> np.ndarray | None:
    """A verified direction with ``A d <= 0``, ``Ae d = 0``, ``c' d = 1``, or ``None``."""
    n = len(c)
    Ae2 = np.vstack([Ae, c[None, :]]) if len(Ae) else c[None, :]
    be2 = np.r_[np.zeros(len(Ae)), 1.0]
    res = _highs(np.zeros(n), A, np.zeros(len(A)), Ae2, be2, tol, presolve=False)
    if res.status != 0:
        return None
    d = np.asarray(res.x)
    return d if _feasible(A, np.zeros(len(A)), Ae2, be2, d, tol) else None


def maximize(
    c,
    A=None,
    b=None,
    Ae=None,
    be=None,
    tol: Tolerance | None = None,
) -> LPResult:
    """Solve ``max c'x  s.t.  A x <= b, Ae x = be`` with a certified answer (see module doc)."""
    tol = resolve(tol)
    c = np.asarray(c, dtype=float).ravel()
    n = len(c)
    if A is None:
        A, b = _empty(n)
    else:
        A, b = np.asarray(A, float).reshape(-1, n), np.asarray(b, float).ravel()
    if Ae is None:
        Ae, be = _empty(n)
    else:
        Ae, be = np.asarray(Ae, float).reshape(-1, n), np.asarray(be, float).ravel()
    if len(A) != len(b) or len(Ae) != len(be):
        raise InvalidInputError(
            f"LP rows and offsets disagree: A has {len(A)} rows, b {len(b)}; Ae {len(Ae)}, be {len(be)}"
        )
    for name, arr in (("c", c), ("A", A), ("b", b), ("Ae", Ae), ("be", be)):
        if not np.all(np.isfinite(arr)):
            raise InvalidInputError(f"LP data {name} contains NaN or Inf")
    return _maximize_checked(c, A, b, Ae, be, tol)


_NO_ROWS: dict = {}


def maximize_trusted(c, A, b, Ae=None, be=None, tol: Tolerance | None = None, *,
                     unit_rows: bool = False) -> LPResult:
    """:func:`maximize` for polyset's own callers, whose arrays are already validated
    (finite, consistent shapes, at construction of the :class:`Polytope`). Same certificate;
    ``unit_rows`` promises unit-norm rows (the certificate then needs no row norms)."""
    n = len(c)
    if Ae is None:
        if n not in _NO_ROWS:
            _NO_ROWS[n] = (np.zeros((0, n)), np.zeros(0))
        Ae, be = _NO_ROWS[n]
    return _maximize_checked(np.asarray(c, float), A, b, Ae, be, resolve(tol), unit_rows)


def _maximize_checked(c, A, b, Ae, be, tol: Tolerance, unit_rows: bool = False) -> LPResult:
    fast = _try_daqp(c, A, b, Ae, be, tol, unit_rows)
    if fast is not None:
        return fast

    res = _highs(c, A, b, Ae, be, tol, presolve=True)
    certified = _highs_certified(res, c, A, b, Ae, be, tol)
    if certified is not None:
        return certified
    # Anything else is confirmed independently: feasibility first, then boundedness.
    x0 = _feasible_point(A, b, Ae, be, tol)
    if x0 is None:
        return LPResult(INFEASIBLE, -np.inf, None, "highs")
    if _recession_direction(c, A, Ae, tol) is not None:
        return LPResult(UNBOUNDED, np.inf, None, "highs")
    res = _highs(c, A, b, Ae, be, tol, presolve=False)
    certified = _highs_certified(res, c, A, b, Ae, be, tol)
    if certified is not None:
        return certified
    raise SolverError("LP not solved by DAQP nor HiGHS", status=getattr(res, "message", None))


_CHEBYSHEV_OBJECTIVE: dict[int, np.ndarray] = {}  # max r, one per dimension (read-only use)


def chebyshev_ball(A, b, Ae=None, be=None, tol: Tolerance | None = None):
    """Largest Euclidean ball ``{c + r u : ||u|| <= 1}`` inside ``{A x <= b, Ae x = be}``.

    Solves ``max r  s.t.  a_i' c + ||a_i|| r <= b_i,  Ae c = be,  r <= 1e9`` (the cap keeps the LP
    bounded for unbounded sets; ``r = inf`` is reported then). Returns ``(center, radius)``;
    ``radius < 0`` means the set is empty, ``radius == 0`` that it has empty interior (within
    its affine hull when equalities are given, the ball lives in that hull).
    """
    tol = resolve(tol)
    A = np.asarray(A, float)
    b = np.asarray(b, float).ravel()
    if A.ndim != 2 or len(A) != len(b):
        raise InvalidInputError(f"A must be m x n with m = len(b); got {A.shape} and {b.shape}")
    if not (np.isfinite(A).all() and np.isfinite(b).all()):
        raise InvalidInputError("Chebyshev-ball data contains NaN or Inf")
    return chebyshev_ball_trusted(A, b, Ae, be, tol)


def chebyshev_ball_trusted(A, b, Ae=None, be=None, tol: Tolerance | None = None, *,
                           unit_rows: bool = False):
    """:func:`chebyshev_ball` for polyset's own, already validated arrays; ``unit_rows``
    promises unit-norm rows of ``A`` (no norms to compute when there are no equalities)."""
    tol = resolve(tol)
    n = A.shape[1]
    m = len(b)
    Ae_ = None if Ae is None or len(Ae) == 0 else np.asarray(Ae, float)
    if Ae_ is not None:
        # Distance inside the affine hull: project each normal onto the hull's tangent space.
        N = np.linalg.svd(Ae_)[2][np.linalg.matrix_rank(Ae_):].T  # basis of null(Ae)
        norms = np.linalg.norm(A @ N @ N.T, axis=1)
    else:
        norms = 1.0 if unit_rows else _row_norms(A)
    cap = 1e9
    Aub = np.zeros((m + 1, n + 1))
    Aub[:m, :n], Aub[:m, n], Aub[m, n] = A, norms, 1.0
    bub = np.empty(m + 1)
    bub[:m], bub[m] = b, cap
    objective = _CHEBYSHEV_OBJECTIVE.get(n)
    if objective is None:
        objective = _CHEBYSHEV_OBJECTIVE[n] = np.zeros(n + 1)
        objective[n] = 1.0
    if Ae_ is None:
        res = _maximize_checked(objective, Aub, bub, *_empty(n + 1), tol)
    else:
        Aeq = np.zeros((len(Ae_), n + 1))
        Aeq[:, :n] = Ae_
        res = _maximize_checked(objective, Aub, bub, Aeq, np.asarray(be, float), tol)
    if res.status == INFEASIBLE:
        return np.full(n, np.nan), -np.inf
    if res.status != OPTIMAL:
        raise SolverError("Chebyshev-ball LP not solved", status=res.status)
    r = res.x[-1]
    return res.x[:n], (np.inf if r >= cap * (1 - 1e-9) else float(r))
