"""The QP layer of controllers: condensed MPC QPs, solved by DAQP and re-verified.

``min_U 1/2 U'HU + (F x0 + f_r)'U  s.t.  G U <= w + E x0`` with ``U = (u_0, …, u_{N-1})``.
Built once per controller; each solve changes only the vectors. DAQP (dual active set,
exact active sets) solves it; the returned ``U`` is checked against every constraint with the
suite's tolerance policy, and an unsolved or violating answer is reported as not feasible,
never returned as an input.
"""

from __future__ import annotations

import copy
import time

import daqp
import numpy as np

from mpcverify.errors import DimensionError
from polyset import Tolerance
from polyset.errors import InvalidInputError
from polyset.tolerance import resolve

DAQP_STATUS = {1: "optimal", 2: "soft_optimal", -1: "infeasible", -2: "cycling",
               -3: "unbounded", -4: "iteration_limit", -5: "nonconvex", -6: "overdetermined"}


class CondensedQP:
    """A parametric QP in ``x0`` (see module docstring), on one DAQP workspace.

    The workspace (``daqp.Model``) is set up once, so ``H`` is factorized once; each solve
    updates only ``f`` and the upper bounds ``w + E x0`` and starts from the empty active set
    (not from the previous solve's), so an answer depends on its own problem only: a campaign
    gives the same digits however its trajectories are chunked or ordered.

    ``unconstrained_first`` (class attribute, default True): :meth:`solve_many` answers rows
    whose unconstrained minimizer is feasible without DAQP; False sends every row to DAQP
    (``bench/bench_nonlinear.py`` times both in one run).
    """

    unconstrained_first: bool = True

    def __init__(self, H, G, w, E, tol: Tolerance | None = None, primal_tol: float = 1e-9):
        self.H = np.ascontiguousarray((H + H.T) / 2)
        norms = np.linalg.norm(G, axis=1)
        keep = norms > 0
        self.tol = resolve(tol)
        # Rows with U are normalized and handed to DAQP; rows free of U (0 <= w + E x0) only
        # check x0, each to its own bound of the policy, which is added to its offset here.
        # Both sit in one stack, so one product gives all bounds: w + E x0.
        self.G = np.ascontiguousarray(G[keep] / norms[keep, None])
        self._keep, self._norms = keep, norms[keep]
        self.w = self._offsets(np.asarray(w, float))
        self.E = np.ascontiguousarray(np.vstack([E[keep] / norms[keep, None], E[~keep]]))
        self._m = int(keep.sum())
        self._has_free = not keep.all()
        self.primal_tol = primal_tol
        self._lower = np.full(self._m, -1e30)
        self._sense = np.zeros(self._m, dtype=np.int32)
        self._min_bound = self.tol.bound(0.0)  # the smallest bound of the policy
        self._workspace = [None]  # the DAQP model, shared with with_offsets() copies

    def _offsets(self, w):
        """The constructor's offsets ``w`` as stored: unit-row scaled, U-free rows last with
        their tolerance bound added."""
        keep = self._keep
        return np.concatenate([w[keep] / self._norms, w[~keep] + self.tol.bound(w[~keep])])

    def _offsets_many(self, W):
        """Per-row offsets ``W`` (``k x len(w)``, as given to the constructor) as stored."""
        W = np.asarray(W, float)
        if W.ndim != 2 or W.shape[1] != len(self._keep):
            raise DimensionError(f"offsets have shape {W.shape}, expected (k, {len(self._keep)})")
        keep = self._keep
        return np.concatenate([W[:, keep] / self._norms,
                               W[:, ~keep] + self.tol.bound(W[:, ~keep])], axis=1)

    def with_offsets(self, w) -> CondensedQP:
        """The same QP with offsets ``w`` (as given to the constructor) in place of its own:
        ``H``, ``G`` and ``E`` are shared, and so is the DAQP workspace (``H`` is not
        factorized again; every solve passes its own ``f`` and bounds)."""
        w = np.asarray(w, float)
        if w.shape != (len(self._keep),):
            raise DimensionError(f"offsets have shape {w.shape}, expected ({len(self._keep)},)")
        other = copy.copy(self)
        other.w = self._offsets(w)
        return other

    def _daqp(self, f, upper):
        """``(U, value, flag)`` from the workspace, set up on the first call (``H`` factorized
        once) and updated with ``f`` and the upper bounds afterwards."""
        model = self._workspace[0]
        if model is None:
            model = daqp.Model()
            flag, _ = model.setup(self.H, np.ascontiguousarray(f, dtype=float), self.G, upper,
                                  self._lower, self._sense)
            if flag < 0:   # DAQP could not factorize H: no solve may follow
                raise InvalidInputError(
                    f"the MPC's QP cannot be set up (DAQP flag {flag}): its Hessian is not "
                    f"numerically positive definite (condition number {np.linalg.cond(self.H):.2g}); "
                    "is A continuous-time (give Ac, Bc, Ts) or are the weights/horizon too extreme?")
            self._workspace[0] = model
            model.settings = {"primal_tol": self.primal_tol}
        else:
            model.update(f=f, bupper=upper, sense=self._sense)
        U, val, flag, _ = model.solve()
        return U, val, flag

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_workspace"] = [None]  # a workspace is rebuilt where the object lands
        return state

    def solve(self, x0, f):
        """``(U, value, status, seconds)``; ``U`` is ``None`` unless solved and verified.

        ``x0`` must be finite (the controllers check it); a NaN that gets here anyway fails
        a check, it is never returned as an input.
        """
        t0 = time.perf_counter()
        # One numpy call costs microseconds here, so the hot path uses the cheapest forms:
        # ndarray.dot over @, in-place updates, and argmax (a fraction of max's cost).
        bounds = self.E.dot(x0)
        bounds += self.w
        upper = bounds[:self._m]
        if self._has_free:  # x0 itself must satisfy the U-free rows: no QP for a lost cause
            free = bounds[self._m:]
            if not free[free.argmin()] >= 0.0:  # argmin returns a NaN if there is one
                return None, np.nan, "infeasible_initial_state", time.perf_counter() - t0
        U, val, flag = self._daqp(f, upper)
        if flag != 1:
            return None, np.nan, DAQP_STATUS.get(flag, f"daqp_exitflag_{flag}"), time.perf_counter() - t0
        # Re-verify the solution against every constraint (unit rows: violations are distances),
        # each row to its own bound of the policy; the smallest bound decides most solves.
        r = self.G.dot(U)
        r -= upper
        viol = r[r.argmax()]  # a NaN if there is one
        if not viol <= self._min_bound and not np.all(r <= self.tol.bound(upper)):
            return None, np.nan, f"verification_failed(violation={viol:.2e})", time.perf_counter() - t0
        return U, val, "optimal", time.perf_counter() - t0

    def _unconstrained(self, F):
        """``(U, values)``: the unconstrained minimizers ``U = −H⁻¹ f`` of every row ``f`` of
        ``F`` with one step of iterative refinement, and ``1/2 U'HU + f'U = f'U / 2``, row-wise
        (``einsum``: a row's numbers do not depend on the batch nor on BLAS threads)."""
        if getattr(self, "_Hinv", None) is None:
            try:  # H = L L' (raises unless H is numerically positive definite)
                Linv = np.linalg.inv(np.linalg.cholesky(self.H))
                self._Hinv = np.ascontiguousarray(Linv.T @ Linv)
            except np.linalg.LinAlgError:
                self._Hinv = False
        if self._Hinv is False:  # no fast path: every row goes to DAQP (which then reports)
            return np.full((len(F), self.H.shape[0]), np.nan), np.full(len(F), np.nan)
        U = -np.einsum("ij,kj->ki", self._Hinv, F)
        residual = np.einsum("ij,kj->ki", self.H, U) + F
        U -= np.einsum("ij,kj->ki", self._Hinv, residual)
        # at the minimizer (H U = −f) the value 1/2 U'HU + f'U equals f'U / 2
        return U, 0.5 * np.einsum("ki,ki->k", F, U)

    def solve_many(self, X0, F, offsets=None):
        """Solve for every row of ``X0`` (``k x n``) with linear terms ``F`` (``k x Nm``)
        and, when given, offsets ``offsets`` (``k x len(w)``, one ``w`` per row, as given to
        the constructor) in place of the QP's own.

        The same QPs as :meth:`solve`, with the linear algebra around them (bounds, the
        initial-state rows, the re-verification) done once for the batch. A row whose
        unconstrained minimizer ``−H⁻¹ f`` satisfies every constraint exactly is answered by
        it (for a strictly convex QP that point is the optimum; DAQP returns it too, with an
        empty active set, up to rounding); every other row is one DAQP solve.
        Returns ``(U, values, statuses, seconds)``: ``U`` is ``k x Nm`` with a NaN row
        wherever a problem was not solved and verified, ``statuses`` a list of status words,
        ``seconds`` the wall time of the whole batch.
        """
        t0 = time.perf_counter()
        X0 = np.ascontiguousarray(X0, dtype=float)
        F = np.ascontiguousarray(F, dtype=float)
        k = len(X0)
        # row-wise einsum, not a BLAS product: a row's numbers do not depend on the batch
        # nor on the number of BLAS threads (campaigns give identical numbers everywhere)
        bounds = np.einsum("ij,kj->ki", self.E, X0)
        if offsets is None:
            bounds += self.w
        else:
            if len(offsets) != k:
                raise DimensionError(f"{len(offsets)} rows of offsets for {k} states")
            bounds += self._offsets_many(offsets)
        upper = np.ascontiguousarray(bounds[:, :self._m])
        statuses = ["optimal"] * k
        U = np.full((k, self.G.shape[1]), np.nan)
        values = np.full(k, np.nan)
        attempt = np.ones(k, bool)
        if self._has_free:
            attempt = np.all(bounds[:, self._m:] >= 0.0, axis=1)  # False for NaN too
            for i in np.flatnonzero(~attempt).tolist():
                statuses[i] = "infeasible_initial_state"
        # Rows whose unconstrained minimizer -H⁻¹f satisfies every constraint (no tolerance) are
        # solved by it: for a strictly convex QP a feasible unconstrained minimizer is the
        # optimum (KKT with zero multipliers; DAQP would return the same point with an empty
        # active set). Inside a terminal set that is most rows; the others go to DAQP.
        if self.unconstrained_first and attempt.any():
            rows = np.flatnonzero(attempt)
            Uf, vf = self._unconstrained(F[rows])
            rf = np.einsum("ij,kj->ki", self.G, Uf)
            ok = np.all(rf <= upper[rows], axis=1)  # False for NaN too
            U[rows[ok]], values[rows[ok]] = Uf[ok], vf[ok]
            attempt[rows[ok]] = False  # exactly feasible: the verification below holds a fortiori
        by_daqp = np.zeros(k, bool)
        for i in np.flatnonzero(attempt).tolist():
            Ui, val, flag = self._daqp(F[i], upper[i])
            if flag == 1:
                U[i] = Ui
                values[i] = val
                by_daqp[i] = True
            else:
                statuses[i] = DAQP_STATUS.get(flag, f"daqp_exitflag_{flag}")
        # Re-verify every solution from DAQP, each row of G to its own bound of the policy.
        r = np.einsum("ij,kj->ki", self.G, U[by_daqp])
        r -= upper[by_daqp]
        bad = ~np.all(r <= self.tol.bound(upper[by_daqp]), axis=1)  # NaN counts as violated
        for i, v in zip(np.flatnonzero(by_daqp)[bad].tolist(), r[bad].max(axis=1).tolist()):
            statuses[i] = f"verification_failed(violation={v:.2e})"
            U[i] = np.nan
            values[i] = np.nan
        return U, values, statuses, time.perf_counter() - t0


def solve_dense_qp(H, f, A_in, b_in, A_eq, b_eq, tol: Tolerance | None = None):
    """``min 1/2 z'Hz + f'z  s.t.  A_in z <= b_in, A_eq z = b_eq`` (DAQP), verified.

    Returns ``z`` or ``None`` when not solved or when the solution violates a constraint
    beyond the tolerance policy.
    """
    tol = resolve(tol)
    A = np.ascontiguousarray(np.vstack([A_in, A_eq]))
    up = np.concatenate([b_in, b_eq])
    lo = np.concatenate([np.full(len(b_in), -1e30), b_eq])
    sense = np.concatenate([np.zeros(len(b_in), np.int32), np.full(len(b_eq), 5, np.int32)])
    z, _, flag, _ = daqp.solve(np.ascontiguousarray(H), np.ascontiguousarray(f, dtype=float),
                               A, up, lo, sense, primal_tol=tol.lp)
    if flag != 1:
        return None
    z = np.asarray(z)
    # Each row judged on its unit-normalized scale against its own bound of the policy.
    for M, rhs, r in ((A_in, b_in, A_in @ z - b_in), (A_eq, b_eq, np.abs(A_eq @ z - b_eq))):
        if len(rhs) and not np.all(r <= tol.bound(rhs) * np.maximum(np.linalg.norm(M, axis=1), 1e-300)):
            return None
    return z
