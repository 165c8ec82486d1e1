"""The QP layer of controllers: condensed MPC QPs, solved by DAQP and re-verified.

``min_U 1/2 U'HU + (F x0 + f_r)'U  s.t.  G U <= w + E x0`` with ``U = (u_0, …, u_{N-1})``.
Built once per controller; each solve changes only the vectors. DAQP (dual active set,
exact active sets) solves it; the returned ``U`` is checked against every constraint with the
suite's tolerance policy, and an unsolved or violating answer is reported as not feasible,
never returned as an input.
"""

from __future__ import annotations

import time

import daqp
import numpy as np

from polyset import Tolerance
from polyset.tolerance import resolve

DAQP_STATUS = {1: "optimal", 2: "soft_optimal", -1: "infeasible", -2: "cycling",
               -3: "unbounded", -4: "iteration_limit", -5: "nonconvex", -6: "overdetermined"}


class CondensedQP:
    """A parametric QP in ``x0`` (see module docstring), on one DAQP workspace.

    The workspace (``daqp.Model``) is set up once, so ``H`` is factorized once; each solve
    updates only ``f`` and the upper bounds ``w + E x0``.
    """

    def __init__(self, H, G, w, E, tol: Tolerance | None = None, primal_tol: float = 1e-9):
        self.H = np.ascontiguousarray((H + H.T) / 2)
        norms = np.linalg.norm(G, axis=1)
        keep = norms > 0
        self.Gc, self.wc, self.Ec = G[~keep], w[~keep], E[~keep]  # rows free of U: 0 <= w + E x0
        self.G = np.ascontiguousarray(G[keep] / norms[keep, None])
        self.w = w[keep] / norms[keep]
        self.E = np.ascontiguousarray(E[keep] / norms[keep, None])
        # One product gives the QP's bounds and the U-free rows: [w; wc] + [E; Ec] x0.
        self._m = len(self.w)
        self._w_all = np.concatenate([self.w, self.wc])
        self._E_all = np.ascontiguousarray(np.vstack([self.E, self.Ec]))
        self.tol = resolve(tol)
        self.primal_tol = primal_tol
        self._lower = np.full(len(self.w), -1e30)
        self._sense = np.zeros(len(self.w), dtype=np.int32)
        self._ctol = float(self.tol.bound(np.max(np.abs(self.wc), initial=1.0)))
        self._min_bound = self.tol.absolute + self.tol.relative  # tol.bound(b) for |b| <= 1
        self._model = None

    def _workspace(self, f, upper):
        if self._model is None:
            self._model = daqp.Model()
            self._model.setup(self.H, f, self.G, upper, self._lower, self._sense)
            self._model.settings = {"primal_tol": self.primal_tol}
        else:
            self._model.update(f=f, bupper=upper)
        return self._model

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_model"] = None  # a workspace is rebuilt where the object lands
        return state

    def solve(self, x0, f):
        """``(U, value, status, seconds)``; ``U`` is ``None`` unless solved and verified."""
        t0 = time.perf_counter()
        bounds = self._E_all @ x0
        bounds += self._w_all
        upper = bounds[:self._m]
        if len(self.wc) and min(bounds[self._m:].tolist()) < -self._ctol:  # few rows: no ufunc
            return None, np.nan, "infeasible_initial_state", time.perf_counter() - t0
        model = self._model
        if model is None:
            model = self._workspace(np.ascontiguousarray(f, dtype=float), upper)
        else:
            model.update(f=f, bupper=upper)
        U, val, flag, _ = model.solve()
        if flag != 1:
            return None, np.nan, DAQP_STATUS.get(flag, f"daqp_exitflag_{flag}"), time.perf_counter() - t0
        # Re-verify the solution against every constraint (unit rows: violations are distances),
        # each row to its own bound of the policy; the smallest bound decides most solves.
        r = self.G @ U - upper
        viol = r.max()
        if viol > self._min_bound and np.any(r > self.tol.bound(upper)):
            return None, np.nan, f"verification_failed(violation={viol:.2e})", time.perf_counter() - t0
        return U, val, "optimal", time.perf_counter() - t0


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
    bound = tol.bound(float(np.max(np.abs(up), initial=1.0)))
    if len(b_in) and np.max(A_in @ z - b_in) > bound:
        return None
    if len(b_eq) and np.max(np.abs(A_eq @ z - b_eq)) > bound:
        return None
    return z
