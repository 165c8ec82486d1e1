"""Closed-loop QP solves for the x-subsystem regulator (N = 15): our hot path against a
parameterized cvxpy problem re-solved with Clarabel, on the same random feasible states;
then the NMPC's median solve time.

Run: python bench/bench_qp.py
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from common import median_time

from controllers import LinearMPC, Quadcopter
from reports.quadcopter_config import builtin_tunings

REGULATOR_TUNING = builtin_tunings()["regulator"]  # from the built-in TOML


def main(samples: int = 2000):
    s = Quadcopter().subsystems()["x"]
    Q, R, N = REGULATOR_TUNING["x"]
    mpc = LinearMPC(s, Q, R, N, terminal_cost="textbook")
    # random *feasible* states: sampled around the terminal set, kept where the problem solves
    cand = mpc.Xf.sample(3 * samples, 0) * 1.2
    feasible_mask = np.array([r.feasible for r in mpc.solve_many(cand)])
    X0 = cand[feasible_mask][:samples]
    qp = mpc._qp
    fs = X0 @ mpc.F.T

    def one_at_a_time():
        for x, f in zip(X0, fs):
            qp.solve(x, f)

    t_qp = median_time(one_at_a_time) / len(X0)
    t_qp_many = median_time(lambda: qp.solve_many(X0, fs)) / len(X0)
    t_ctrl = median_time(lambda: [mpc.solve(x) for x in X0], repeats=5) / len(X0)
    t_ctrl_many = median_time(lambda: mpc.solve_many(X0), repeats=5) / len(X0)
    results = mpc.solve_many(X0)

    # closed loop: every state its own trajectory, all advanced together (as a campaign does)
    def closed_loop(steps=10):
        X, solves = X0.copy(), 0
        for _ in range(steps):
            res = mpc.solve_many(X)
            ok = np.array([r.feasible for r in res])
            U = np.array([r.u for r in res if r.feasible])
            X = X[ok] @ s.A.T + U @ s.B.T
            solves += int(ok.sum())
        return solves

    solves = closed_loop()
    t_loop = median_time(closed_loop, repeats=5) / solves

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
    print(f"x-subsystem regulator, N = {N}, {len(X0)} random feasible states, one core")
    rows = [("verified QP layer, one call per state", t_qp),
            ("verified QP layer, solve_many", t_qp_many),
            ("controller.solve, one call per state", t_ctrl),
            ("controller.solve_many", t_ctrl_many),
            (f"closed loop, {len(X0)} trajectories x 10 steps (solve_many)", t_loop)]
    for label, t in rows:
        print(f"  {label:58s}: {t * 1e6:7.1f} us/solve  ({1 / t:8.0f} solves/s)")
    print(f"  {'cvxpy + Clarabel re-solve':58s}: {t_cvx * 1e6:7.1f} us/solve  (median of {m})")
    print(f"  ratio cvxpy / QP layer: {t_cvx / t_qp:.0f}x one call, {t_cvx / t_qp_many:.0f}x batched;"
          f"  / closed loop: {t_cvx / t_loop:.0f}x")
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
    print(f"  NMPC (N = 20, {nm.solver_label}): median {statistics.median(ts) * 1e3:.1f} ms/solve "
          "(wall) over 40 steps")


if __name__ == "__main__":
    main()
