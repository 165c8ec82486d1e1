"""Nonlinear campaigns: the batched RK4 quadcopter plant and the merged MPCs in lockstep,
against the one-state-at-a-time ``solve_ivp`` path, in the same run.

Prints
1. the integration error of :meth:`Quadcopter.step_many` (RK4, 4 and 8 sub-steps) and of
   the adaptive :meth:`Quadcopter.step` (RK45, rtol 1e-8) against ``solve_ivp`` DOP853 with
   ``rtol=1e-10, atol=1e-12``, over one sampling interval, from wide states;
2. plant throughput (trajectory-steps/s): ``step_many`` on a chunk of 250 vs ``step``;
3. the QP layer's unconstrained shortcut on and off (CPU time, 1 process, same failures);
4. campaign throughput (trajectories x 50 steps per second) of the merged textbook
   regulators on the nonlinear plant: one-at-a-time ``solve`` + ``solve_ivp`` (the path the
   campaigns took before), lockstep ``solve_many`` + ``step_many`` on 1 and 2 processes, and
   the time a campaign of ``n`` trajectories takes on 2 processes.

Run: python bench/bench_nonlinear.py [n_trajectories]   (default 2000; 10000 for the target)
The machine is shared: read ratios within one run, not absolute times.
"""

from __future__ import annotations

import sys
import time
from functools import partial

import numpy as np
from common import median_time, table
from scipy.integrate import solve_ivp

from controllers.nonlinear_campaigns import (
    merged_campaign_spec,
    merged_regulators,
    start_region,
    start_states,
)
from controllers.quadcopter import RK4_SUBSTEPS, Quadcopter
from controllers.simulation import MergedController, nonlinear_plant, quad_constraint_sets
from mpcverify.campaign import CampaignSpec, run_campaign
from reports.quadcopter_config import builtin_tunings

TUNING = builtin_tunings()["regulator"]


class OneAtATime(MergedController):
    """The merged regulators through ``solve`` only (``reset``: one trajectory at a time)."""

    def reset(self):
        pass


def make_one_at_a_time():
    inner = merged_regulators(TUNING, "textbook")
    return OneAtATime(inner.quad, inner.controllers)


def wide_states(k, seed=0):
    rng = np.random.default_rng(seed)
    X = np.zeros((k, 12))
    X[:, 0:3] = rng.uniform(-1, 1, (k, 3))
    X[:, 3:5] = rng.uniform(-0.1, 0.1, (k, 2))
    X[:, 5] = rng.uniform(-np.pi, np.pi, k)
    X[:, 6:9] = rng.uniform(-2, 2, (k, 3))
    X[:, 9:12] = rng.uniform(-3, 3, (k, 3))
    return X, rng.uniform(-0.2, 1.7, (k, 4))


def integration_error(quad, k=200):
    X, U = wide_states(k)

    def ref(x, u):
        uu = np.clip(u, quad.p.u_min, quad.p.u_max)
        return solve_ivp(lambda t, y: quad.f(y, uu), (0.0, quad.p.Ts), x, method="DOP853",
                         rtol=1e-10, atol=1e-12).y[:, -1]

    R = np.array([ref(x, u) for x, u in zip(X, U)])
    rows = []
    for label, Y in ((f"RK4, {s} sub-steps" + (" (default)" if s == RK4_SUBSTEPS else ""),
                      quad.step_many(X, U, substeps=s)) for s in (4, 8)):
        e = np.abs(Y - R)
        rows.append((label, f"{e.max():.1e}", f"{e[:, [3, 4]].max():.1e}"))
    e = np.abs(np.array([quad.step(x, u) for x, u in zip(X, U)]) - R)
    rows.append(("RK45 solve_ivp rtol 1e-8 (old path)", f"{e.max():.1e}", f"{e[:, [3, 4]].max():.1e}"))
    print(f"integration error over one Ts = {quad.p.Ts} s vs DOP853 rtol 1e-10 ({k} wide states)")
    table(rows, ["integrator", "max |err| any entry", "max |err| roll/pitch [rad]"])
    print("  (roll/pitch limit 0.035 rad; tolerance policy's absolute bound 1e-8)\n")


def plant_throughput(quad):
    X, U = wide_states(250, seed=1)
    t_batch = median_time(lambda: quad.step_many(X, U), repeats=7)
    t_one = median_time(lambda: [quad.step(x, u) for x, u in zip(X[:25], U[:25])], repeats=3) / 25
    t_row = median_time(lambda: quad.step_many(X[:1], U[:1]), repeats=25)
    rows = [("step, one state (solve_ivp RK45, old path)", f"{1 / t_one:,.0f}", "1.0x"),
            ("step_many, one state (RK4)", f"{1 / t_row:,.0f}", f"{t_one / t_row:.1f}x"),
            ("step_many, chunk of 250 (RK4)", f"{250 / t_batch:,.0f}", f"{250 * t_one / t_batch:.0f}x")]
    print("plant alone (trajectory-steps per second)")
    table(rows, ["path", "steps/s", "vs old"])
    print()


def campaign_throughput(n, steps=50):
    X0 = start_states(start_region(TUNING, "terminal", "textbook"), n, seed=0)
    X, U = quad_constraint_sets()
    old = CampaignSpec(make_one_at_a_time, partial(nonlinear_plant, None, None, "rk45"),
                       X, U, steps=steps, name="one-at-a-time")
    new = merged_campaign_spec(TUNING, "textbook", steps=steps)
    m = min(n, 60)
    rows = []
    t0 = time.perf_counter()
    r_old = run_campaign(old, X0[:m], chunk_size=250)
    rows.append(("one-at-a-time solve + solve_ivp, 1 process", m, time.perf_counter() - t0, r_old))
    m1 = min(n, 1000)
    t0 = time.perf_counter()
    r1 = run_campaign(new, X0[:m1], chunk_size=250)
    rows.append(("lockstep solve_many + step_many, 1 process", m1, time.perf_counter() - t0, r1))
    t0 = time.perf_counter()
    r2 = run_campaign(new, X0, chunk_size=250, workers=2)
    rows.append(("lockstep solve_many + step_many, 2 processes", n, time.perf_counter() - t0, r2))
    base = rows[0][1] / rows[0][2]
    print(f"campaign: merged textbook regulators on the nonlinear plant, {steps} steps, start "
          "states uniform on the product of the terminal sets")
    table([(label, k, f"{dt:.1f}", f"{k / dt:.1f}", f"{k / dt / base:.1f}x",
            f"{10_000 / (k / dt) / 60:.1f}") for label, k, dt, _ in rows],
          ["path", "trajectories", "s", "traj/s", "vs old", "10^4 traj [min]"])
    f = {c: v for c, v in r2.failures.items() if v}
    print(f"\n{n} trajectories on 2 processes: {rows[-1][2]:.1f} s; failures {f or 'none'}; "
          f"95% upper bound on the recursive-feasibility failure rate "
          f"{r2.upper_bound('recursive_feasibility'):.2e}")
    same = {c: r_old.failures[c] for c in r_old.failures} == \
        run_campaign(new, X0[:m], chunk_size=250).failures
    print(f"old and new paths agree on the failures of the first {m} trajectories: {same}")


def qp_shortcut(n, steps=50):
    """CPU time of the lockstep campaign with and without the unconstrained shortcut of
    :meth:`controllers.qp.CondensedQP.solve_many` (same run, 1 process), and whether the two
    give the same failures."""
    from controllers.qp import CondensedQP

    X0 = start_states(start_region(TUNING, "terminal", "textbook"), n, seed=0)
    spec = merged_campaign_spec(TUNING, "textbook", steps=steps)
    rows, results = [], {}
    for label, on in (("every QP through DAQP", False), ("unconstrained shortcut first", True)):
        CondensedQP.unconstrained_first = on
        try:
            t0 = time.process_time()
            results[on] = run_campaign(spec, X0, chunk_size=250)
            rows.append((label, n, time.process_time() - t0))
        finally:
            CondensedQP.unconstrained_first = True
    print(f"QP layer: merged textbook regulators, {n} trajectories x {steps} steps, 1 process, "
          "CPU time")
    table([(label, k, f"{dt:.1f}", f"{rows[0][2] / dt:.1f}x") for label, k, dt in rows],
          ["path", "trajectories", "CPU s", "vs DAQP only"])
    print(f"same failures with and without the shortcut: "
          f"{results[True].failures == results[False].failures}\n")


def main(n: int = 2000):
    quad = Quadcopter()
    integration_error(quad)
    plant_throughput(quad)
    qp_shortcut(min(n, 1000))
    campaign_throughput(n)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2000)
