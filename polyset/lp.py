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

from .errors import InvalidInputError, SolverError, UncertifiedLPError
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
        self.daqp = 0      # DAQP solves
        self.highs = 0     # HiGHS solves (the fallback, and the confirmations)
        self.refined = 0   # answers certified after the vertex refinement
        self.exact = 0     # answers certified by the exact rational refinement
        self.undecided = 0  # decisions a caller left open after an UncertifiedLPError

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


def _try_daqp(c, A, b, Ae, be, tol: Tolerance, unit_rows: bool = False,
              near: list | None = None) -> LPResult | None:
    """DAQP's answer with its certificate, or ``None`` when it cannot be certified.

    The certificate, each part on the scale of the policy (:mod:`polyset.tolerance`):
    primal, every row ``(a_i x - b_i) / ||a_i|| <= tol.bound(b_i)`` (equalities in ``|.|``);
    dual, :func:`_dual_certified` (the one HiGHS's answers get too).

    ``unit_rows`` is the caller's promise that every row of ``A`` and ``Ae`` has unit norm
    (the primal check then needs no row norms). ``near`` (a list) receives DAQP's point when
    it stopped near an optimum without a certificate (a start for :func:`_vertex_refined`).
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
                                  eps_prox=1e-2, eta_prox=tol.lp, primal_tol=tol.lp, iter_limit=5000)
    if flag != 1:
        if near is not None and flag in (2, -2, -4):  # soft optimum, cycling, iteration limit
            near.append(x)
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
            if near is not None:
                near.append(x)
            return None
    out = _dual_certified(c, C, upper, lam, m, x, "daqp", tol)
    if out is None and near is not None:
        near.append(x)
    return out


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


# Pivots allowed to the vertex refinement before it gives up (it starts next to an optimum).
_MAX_PIVOTS = 60
# The exact refinement runs in Fractions: only for LPs this small (rows x variables).
_EXACT_MAX_SIZE = 4000


def _vertex_refined(c, A, b, Ae, be, x, tol: Tolerance, exact: bool = False,
                    solver: str = "refined") -> LPResult | None:
    """An optimal vertex reached from a near-optimal point ``x``, with its certificate, or
    ``None`` (a crossover, as simplex codes do after an interior or proximal method).

    The basis is ``Ae`` and the ``n - len(be)`` rows tightest at ``x`` that keep it
    independent; from there primal simplex pivots (while the vertex is feasible: leave the
    first row whose multiplier is negative, ratio test, Bland's rule) or dual simplex pivots
    (while the multipliers are non-negative: enter the most violated row) until the vertex
    is feasible and its multipliers non-negative, at most ``_MAX_PIVOTS``. A solver whose
    answer misses the certificate by a hair (HiGHS drops a multiplier of 1.7e-10 below its own
    dual tolerance; DAQP stops one active-set change early) is usually one solve of the
    active system away from a certified optimum.

    ``exact``: the same pivots in rational arithmetic (every float taken exactly); the vertex
    is then feasible, its multipliers non-negative and stationary exactly, so the answer is
    exact whatever the tolerance asks for. Floats: the certificate of :func:`_dual_certified`.
    """
    n, m, me = len(c), len(b), len(be)
    if x is None or not np.all(np.isfinite(x)) or m + me < n:
        return None
    norms = _row_norms(A) if m else np.zeros(0)
    slack = (b - A.dot(x)) / norms if m else np.zeros(0)
    rows: list[int] = []  # inequality rows of the basis, greedily independent of Ae and each other
    Q = np.zeros((0, n))
    for a in Ae:
        r = a - Q.T.dot(Q.dot(a))
        if np.linalg.norm(r) <= 1e-9 * np.linalg.norm(a):
            return None  # dependent equalities: not a square basis
        Q = np.vstack([Q, r / np.linalg.norm(r)])
    tight = 0.1 * tol.bound(b) if m else np.zeros(0)
    for i in np.argsort(slack, kind="stable"):  # the rows active at x, kept independent
        if len(rows) + me == n or slack[i] > tight[i]:
            break
        a = A[i] / norms[i]
        r = a - Q.T.dot(Q.dot(a))
        nr = np.linalg.norm(r)
        if nr > 1e-7:
            rows.append(int(i))
            Q = np.vstack([Q, r / nr])
    # Purification: a point on a face (DAQP's proximal iterations stop inside one) moves to a
    # vertex without losing feasibility or objective. Along the objective projected onto the
    # face (else any direction of it) until a new row blocks; that row joins the basis.
    x = np.array(x, float)
    while len(rows) + me < n:
        P = np.eye(n) - Q.T.dot(Q)
        d = P.dot(c)
        options = [d] if np.linalg.norm(d) > 1e-12 * max(1.0, np.linalg.norm(c)) else []
        k = int(np.argmax(np.diag(P)))
        options += [P[:, k], -P[:, k]]
        for d in options:
            ad = A.dot(d) / norms
            s_now = np.maximum(b - A.dot(x), 0.0) / norms
            block = ad > 1e-12 * np.linalg.norm(d)
            block[rows] = False
            if block.any():
                t = np.full(m, np.inf)
                t[block] = s_now[block] / ad[block]
                i = int(np.argmin(t))
                x = x + t[i] * d
                a = A[i] / norms[i]
                r = a - Q.T.dot(Q.dot(a))
                rows.append(i)
                Q = np.vstack([Q, r / np.linalg.norm(r)])
                break
            if d is options[0] and len(options) == 3:
                return None  # the objective grows without bound along the face
        else:
            return None  # a line in the face: no vertex
    if len(rows) + me < n:
        return None
    if exact:
        from .exact import solve_exact, to_fractions

        Aq, bq, Aeq, beq, cq = (to_fractions(M) for M in (A, b, Ae, be, c))
        zero = 0

        def solve(M, rhs):
            return solve_exact(M, rhs)

        def dot(u, v):
            return sum(p * q for p, q in zip(u, v))
    else:
        Aq, bq, Aeq, beq, cq = A, b, Ae, be, c
        zero = 0.0
        feas_tol = 0.1 * tol.bound(b) * norms if m else np.zeros(0)

        def solve(M, rhs):
            try:
                return np.linalg.solve(np.asarray(M, float), np.asarray(rhs, float))
            except np.linalg.LinAlgError:
                return None

        def dot(u, v):
            return float(np.dot(u, v))
    for _ in range(_MAX_PIVOTS):
        if exact:
            M = [list(r) for r in Aeq] + [list(Aq[i]) for i in rows]
            MT = [list(col) for col in zip(*M)]
        else:
            M = np.vstack([Ae, A[rows]])
            MT = M.T
        xv = solve(M, list(beq) + [bq[i] for i in rows])
        yv = solve(MT, list(cq))
        if xv is None or yv is None:
            return None
        if exact:
            resid = [dot(Aq[i], xv) - bq[i] for i in range(m)]
            violated = [i for i in range(m) if resid[i] > 0]
        else:
            xv, yv = np.asarray(xv), np.asarray(yv)
            resid = A.dot(xv) - b if m else np.zeros(0)
            violated = np.flatnonzero(resid > feas_tol).tolist()
        yB = list(yv[me:])
        negative = [j for j in range(len(rows)) if yB[j] < zero]
        if not violated and not negative:
            y = np.zeros(m)
            y[rows] = [float(v) for v in yB]
            if exact:
                return LPResult(OPTIMAL, float(dot(cq, xv)), np.array([float(v) for v in xv]),
                                "exact", y)
            if not _feasible(A, b, Ae, be, xv, tol):
                return None
            lam = np.r_[y, np.asarray(yv[:me], float)]
            return _dual_certified(c, np.vstack([A, Ae]), np.r_[b, be], lam, m, xv, solver, tol)
        if not violated:  # primal simplex: leave the first basis row with y_j < 0 (Bland)
            j = min(negative, key=lambda k: rows[k])
            e = [zero] * n
            e[me + j] = -1 if exact else -1.0
            d = solve(M, e)
            if d is None:
                return None
            best, enter = None, None
            if exact:
                basis = set(rows)
                for i in range(m):
                    ad = dot(Aq[i], d) if i not in basis else zero
                    if ad > zero:
                        t = (bq[i] - dot(Aq[i], xv)) / ad
                        if best is None or t < best:
                            best, enter = t, i
            else:
                ad = A.dot(d)
                blocks = ad > 1e-12 * norms
                blocks[rows] = False
                if blocks.any():
                    idx = np.flatnonzero(blocks)
                    t = np.maximum(b[idx] - A[idx].dot(xv), 0.0) / ad[idx]
                    enter = int(idx[np.argmin(t)])  # the first of equal ratios (Bland)
            if enter is None:
                return None  # unbounded along d: left to the confirmed path
            rows[j] = enter
        elif not negative:  # dual simplex: enter the most violated row
            r = max(violated, key=lambda i: (resid[i], -i)) if not exact else violated[0]
            w = solve(MT, list(Aq[r]))
            if w is None:
                return None
            wB = list(w[me:])
            cands = [j for j in range(len(rows)) if wB[j] > (zero if exact else 1e-12)]
            if not cands:
                return None  # primal infeasible: left to the confirmed path
            j = min(cands, key=lambda k: (yB[k] / wB[k], rows[k]))
            rows[j] = r
        else:
            return None  # neither feasible side: not near an optimum
    return None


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


def maximize_on_working_set(c, A, b, live, start, tol: Tolerance, *, enough: float | None = None,
                            rounds: int = 8) -> LPResult | None:
    """``max c'x`` over ``{A[live] x <= b[live]}`` (unit rows, no equalities) by constraint
    generation, or ``None`` when it does not settle (then solve the LP over all rows).

    The cutting-plane form of the simplex method's working set (Bertsimas & Tsitsiklis,
    *Introduction to Linear Optimization*, 1997, §6.3): the certified LP over the rows
    ``start`` (which must keep it bounded, e.g. a cap row on ``c``) and the ``8n + 8`` live
    rows most aligned with ``c``. Its value bounds the LP over all live rows from above, so
    it is returned at once when it is at most ``enough`` (a redundancy proof needs no more).
    Otherwise its maximizer is checked against every live row: if it violates none (to the
    tolerance), it is optimal for all of them and returned; else the violated rows join and
    the LP is solved again. ``y`` of the result has one entry per row of ``A`` (0 off the
    working set). Infeasible working sets return their (certified) infeasible answer: the
    whole set is infeasible too.
    """
    m, n = A.shape
    live = np.asarray(live)
    working = np.zeros(m, bool)
    cos = (A @ c)[live]
    k = min(len(live), 8 * n + 8)
    if k:
        working[live[np.argpartition(-cos, k - 1)[:k]]] = True
    working[np.asarray(start, int)] = True
    bound = tol.bound(b[live])
    for _ in range(rounds):
        rows = np.flatnonzero(working)
        try:
            res = maximize_trusted(c, A[rows], b[rows], None, None, tol, unit_rows=True)
        except UncertifiedLPError:
            return None
        if res.status == INFEASIBLE:
            return res
        if res.status != OPTIMAL or res.x is None:
            return None
        y = None
        if res.y is not None:
            y = np.zeros(m)
            y[rows] = res.y[:len(rows)]
        out = LPResult(res.status, res.value, res.x, res.solver, y)
        if enough is not None and res.value <= enough:
            return out
        violated = live[((A @ res.x)[live] - b[live] > bound) & ~working[live]]
        if not len(violated):
            return out
        working[violated] = True
    return None


def _maximize_checked(c, A, b, Ae, be, tol: Tolerance, unit_rows: bool = False) -> LPResult:
    """The chain behind :func:`maximize`; every answer it returns carries a certificate.

    1. DAQP, certified; else the vertex refinement from DAQP's point (no HiGHS call);
    2. HiGHS (presolve on), certified, else refined from its point;
    3. any other HiGHS status confirmed: infeasible by a feasibility LP, unbounded by a
       recession direction;
    4. HiGHS without presolve, then on unit-normalized rows, each certified or refined;
    5. for small LPs the refinement in exact rational arithmetic (whatever the tolerance).

    Raises :class:`UncertifiedLPError` (a :class:`SolverError`) with the measured cause when
    no step yields a certificate; callers that can keep a decision open catch it.
    """
    near: list = []
    fast = _try_daqp(c, A, b, Ae, be, tol, unit_rows, near=near)
    if fast is not None:
        return fast
    if near:
        refined = _vertex_refined(c, A, b, Ae, be, near[0], tol, solver="daqp-refined")
        if refined is not None:
            stats.refined += 1
            return refined

    candidates = []  # points the solvers returned, for the refinement and the diagnosis
    res = _highs(c, A, b, Ae, be, tol, presolve=True)
    certified = _highs_or_refined(res, c, A, b, Ae, be, tol, candidates)
    if certified is not None:
        return certified
    # Anything else is confirmed independently: feasibility first, then boundedness.
    x0 = _feasible_point(A, b, Ae, be, tol)
    if x0 is None:
        return LPResult(INFEASIBLE, -np.inf, None, "highs")
    if _recession_direction(c, A, Ae, tol) is not None:
        return LPResult(UNBOUNDED, np.inf, None, "highs")
    res = _highs(c, A, b, Ae, be, tol, presolve=False)
    certified = _highs_or_refined(res, c, A, b, Ae, be, tol, candidates)
    if certified is not None:
        return certified
    if not unit_rows and len(b):  # the same LP on unit rows (HiGHS scales, but not this way)
        nA, ne = _row_norms(A), _row_norms(Ae) if len(be) else np.ones(0)
        res_n = _highs(c, A / nA[:, None], b / nA, Ae / ne[:, None] if len(be) else Ae,
                       be / ne if len(be) else be, tol, presolve=False)
        certified = _highs_or_refined(res_n, c, A, b, Ae, be, tol, candidates)
        if certified is not None:
            return certified
    candidates.append(x0)
    if (len(b) + len(be)) * len(c) <= _EXACT_MAX_SIZE:
        for x in candidates:
            exact = _vertex_refined(c, A, b, Ae, be, x, tol, exact=True)
            if exact is not None:
                stats.exact += 1
                return exact
    raise UncertifiedLPError(_diagnosis(c, A, b, Ae, be, tol, res, candidates),
                             status=getattr(res, "message", None))


def _highs_or_refined(res, c, A, b, Ae, be, tol: Tolerance, candidates: list) -> LPResult | None:
    """HiGHS's optimum certified, else refined from its point (kept in ``candidates``)."""
    certified = _highs_certified(res, c, A, b, Ae, be, tol)
    if certified is not None or res.status != 0:
        return certified
    x = np.asarray(res.x)
    candidates.append(x)
    refined = _vertex_refined(c, A, b, Ae, be, x, tol, solver="highs-refined")
    if refined is not None:
        stats.refined += 1
    return refined


def _diagnosis(c, A, b, Ae, be, tol: Tolerance, res, candidates) -> str:
    """Why no answer could be certified, in measured terms."""
    size = f"{len(b)} inequalities, {len(be)} equalities, {len(c)} variables"
    parts = [f"no certified optimum for an LP with {size} at tolerance absolute "
             f"{tol.absolute:g}, relative {tol.relative:g} (solvers asked for {tol.lp:g})"]
    if candidates:
        worst = min(_violation(A, b, Ae, be, x) for x in candidates)
        parts.append(f"the best point the solvers returned violates a row by {worst:.3g}")
    if getattr(res, "status", None) == 0:
        y = -np.asarray(res.ineqlin.marginals) if len(b) else np.zeros(0)
        z = -np.asarray(res.eqlin.marginals) if len(be) else np.zeros(0)
        C = np.vstack([A, Ae])
        stationarity = float(np.linalg.norm(C.T @ np.r_[y, z] - c))
        parts.append(f"HiGHS's multipliers miss stationarity by {stationarity:.3g} "
                     f"(allowed {tol.absolute * max(1.0, float(np.linalg.norm(c))):.3g})")
    if tol.absolute < 1e-9:
        parts.append("HiGHS's own feasibility tolerance does not go below 1e-10, so an "
                     "absolute tolerance this small is at the limit of what its answers meet")
    if (len(b) + len(be)) * len(c) > _EXACT_MAX_SIZE:
        parts.append(f"the exact rational refinement is limited to {_EXACT_MAX_SIZE} "
                     "rows x variables")
    else:
        parts.append("the exact rational refinement did not reach a vertex from the solvers' points")
    return "; ".join(parts)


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
