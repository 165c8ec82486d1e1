"""Closed-loop QP solves for the x-subsystem regulator (N = 15): our hot path against a
parameterized cvxpy problem re-solved with Clarabel, on the same random feasible states;
then the NMPC's median solve time.

Run: python bench/bench_qp.py
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from controllers import LinearMPC, Quadcopter
from controllers.simulation import REGULATOR_TUNING


def main(samples: int = 2000):
    s = Quadcopter().subsystems()["x"]
    Q, R, N = REGULATOR_TUNING["x"]
    mpc = LinearMPC(s, Q, R, N, terminal_cost="textbook")
    X0 = mpc.Xf.sample(samples, 0) * 1.2
    # hot path: the verified QP layer, and the whole controller call
    qp = mpc._qp
    fs = X0 @ mpc.F.T
    for x, f in zip(X0[:50], fs[:50]):
        qp.solve(x, f)
    t0 = time.perf_counter()
    for x, f in zip(X0, fs):
        qp.solve(x, f)
    t_qp = (time.perf_counter() - t0) / samples
    t0 = time.perf_counter()
    results = [mpc.solve(x) for x in X0]
    t_ctrl = (time.perf_counter() - t0) / samples
    feasible = [r.feasible for r in results]

    import cvxpy as cp

    from controllers.oracle import cvxpy_regulator

    prob, x0, u = cvxpy_regulator(mpc)
    m = min(samples, 300)
    times, diffs = [], []
    for xi, r in zip(X0[:m], results[:m]):
        x0.value = xi
        t0 = time.perf_counter()
        prob.solve(solver=cp.CLARABEL)
        times.append(time.perf_counter() - t0)
        if r.feasible and prob.status == cp.OPTIMAL:
            # the difference is judged at tight Clarabel tolerances (the timing above is default)
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
            diffs.append(float(np.max(np.abs(u.value.ravel() - r.u_pred.ravel()))))
    t_cvx = statistics.median(times)
    print(f"x-subsystem regulator, N = {N}, {samples} states ({sum(feasible)} feasible)")
    print(f"  verified DAQP QP layer     : {t_qp * 1e6:8.1f} us/solve  ({1 / t_qp:9.0f} solves/s)")
    print(f"  whole controller call      : {t_ctrl * 1e6:8.1f} us/solve  ({1 / t_ctrl:9.0f} solves/s)")
    print(f"  cvxpy + Clarabel re-solve  : {t_cvx * 1e6:8.1f} us/solve  (median of {m})")
    print(f"  ratio cvxpy / QP layer     : {t_cvx / t_qp:8.1f}x;  / controller call: {t_cvx / t_ctrl:.1f}x")
    print(f"  max |u_ours - u_cvxpy|     : {max(diffs):.2e} over {len(diffs)} states (tight tolerances)")

    from controllers.nmpc import NonlinearMPC
    from controllers.quadcopter import mpc_reference

    quad = Quadcopter()
    nm = NonlinearMPC(quad, N=20)
    xk = np.zeros(12)
    ts = []
    for k in range(40):
        r = nm.solve(xk, mpc_reference(k * 0.2))
        ts.append(r.solve_time)
        xk = quad.step(xk, r.u if r.feasible else np.full(4, quad.p.hover_input))
    print(f"  NMPC (N = 20, IPOPT)       : median {statistics.median(ts) * 1e3:.1f} ms/solve over 40 steps")


if __name__ == "__main__":
    main()
