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
    """A parametric QP in ``x0`` (see module docstring)."""

    def __init__(self, H, G, w, E, tol: Tolerance | None = None, primal_tol: float = 1e-9):
        self.H = np.ascontiguousarray((H + H.T) / 2)
        norms = np.linalg.norm(G, axis=1)
        keep = norms > 0
        self.const_rows = (~keep)  # rows with no decision variable: 0 <= w + E x0
        self.Gc, self.wc, self.Ec = G[~keep], w[~keep], E[~keep]
        self.G = np.ascontiguousarray(G[keep] / norms[keep, None])
        self.w = w[keep] / norms[keep]
        self.E = E[keep] / norms[keep, None]
        self.tol = resolve(tol)
        self.primal_tol = primal_tol
        self._lower = np.full(len(self.w), -1e30)
        self._sense = np.zeros(len(self.w), dtype=np.int32)

    def solve(self, x0, f):
        """``(U, value, status, seconds)``; ``U`` is ``None`` unless solved and verified."""
        t0 = time.perf_counter()
        x0 = np.asarray(x0, float)
        if len(self.wc) and np.any(self.wc + self.Ec @ x0 < -self.tol.bound(self.wc)):
            return None, np.nan, "infeasible_initial_state", time.perf_counter() - t0
        upper = self.w + self.E @ x0
        U, val, flag, _ = daqp.solve(self.H, np.ascontiguousarray(f), self.G, upper,
                                     self._lower, self._sense, primal_tol=self.primal_tol)
        status = DAQP_STATUS.get(flag, f"daqp_exitflag_{flag}")
        if flag != 1:
            return None, np.nan, status, time.perf_counter() - t0
        U = np.asarray(U)
        viol = float(np.max(self.G @ U - upper, initial=0.0))
        if viol > self.tol.bound(np.max(np.abs(upper), initial=1.0)):
            return None, np.nan, f"verification_failed(violation={viol:.2e})", time.perf_counter() - t0
        return U, float(val), status, time.perf_counter() - t0
