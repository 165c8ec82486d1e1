"""The quadcopter NMPC with certified Chen–Allgöwer terminal ingredients, and the seed's NMPC
judged by the same checks beside it.

1. Design the ingredients at hover (LQR K, Lyapunov P with a margin, largest certified α) and
   check them: rotor limits on Ω_α (exact) and the decrease V_f(x⁺) − V_f(x) ≤ −ℓ on Ω_α
   (rigorous second-order bound), with the sampled maximum beside the bound, and the check at
   a slightly larger α.
2. Fly the "MPC" path with the NMPC with terminal set (nonlinear plant, RK45).
3. Campaigns of both NMPCs on their prediction model: recursive feasibility and decrease of
   the optimal value, with one-sided 95 % Clopper–Pearson bounds.

Run: python examples/nmpc_terminal.py [--trajectories 1000] [--steps 50] [--workers 2]
                                     [--dask] [--tilt 0.2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.nmpc import (  # noqa: E402
    NonlinearMPC,
    StateConstraints,
    nmpc_campaign_spec,
    nmpc_start_states,
    rk4_model,
    terminal_design,
)
from controllers.quadcopter import STATE_NAMES, Quadcopter  # noqa: E402
from controllers.simulation import fly_nmpc  # noqa: E402
from mpcverify.campaign import CHECKS, run_campaign  # noqa: E402
from mpcverify.nonlinear_terminal import check_nonlinear_terminal  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trajectories", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--dask", action="store_true", help="run the campaigns on a dask LocalCluster")
    ap.add_argument("--tilt", type=float, default=0.0, help="|roll|, |pitch| limit [rad] (0: none)")
    ap.add_argument("--no-flight", action="store_true")
    ap.add_argument("--uncompiled", action="store_true",
                    help="evaluate the NLP in CasADi's virtual machine (no C compiler needed)")
    args = ap.parse_args()
    quad = Quadcopter()
    sc = StateConstraints.box({3: (-args.tilt, args.tilt), 4: (-args.tilt, args.tilt)}) if args.tilt else None

    t0 = time.perf_counter()
    ing, cons = terminal_design(quad, state_constraints=sc, cache=True)
    print(f"terminal ingredients designed in {time.perf_counter() - t0:.1f} s: alpha = {ing.alpha:.5g}, "
          f"epsilon = {ing.epsilon:.4g}, limited by {ing.details['limited_by']} "
          f"(constraints alone: alpha <= {ing.details['alpha_constraints']:.4g})")
    print("half-widths of Omega_alpha: " + ", ".join(
        f"{n} ±{w:.4g}" for n, w in zip(STATE_NAMES, ing.half_widths())))
    model = rk4_model(quad)
    for label, alpha in (("certified alpha", ing.alpha), ("1.1 x alpha", 1.1 * ing.alpha)):
        print(f"\ncertificate at {label}:")
        for c in check_nonlinear_terminal(model, ing.with_changes(alpha=alpha), cons):
            print("  " + c.describe().replace("\n", "\n  "))
            if c.id == "terminal.lyapunov_decrease":
                print(f"  rigorous bound on max D/V_f: {c.details['rigorous_upper']:.4g}; "
                      f"sampled maximum: {c.details['sampled_max']:.4g}")

    if not args.no_flight:
        nm = NonlinearMPC(quad, terminal=ing, state_constraints=sc, compiled=not args.uncompiled)
        log = fly_nmpc(quad, nm)
        m = log.metrics(quad, float("inf"))
        print(f"\n'MPC' path with the terminal set: infeasible steps {m['infeasible_steps']}, "
              f"max |roll| {m['max_roll_rad']:.3f} rad, max |pitch| {m['max_pitch_rad']:.3f} rad, "
              f"rotor commands in [{log.u.min():.3f}, {log.u.max():.3f}], median solve "
              f"{1e3 * m['median_solve_time_s']:.2f} ms (wall, this machine)")

    X0 = nmpc_start_states(args.trajectories, seed=0)
    client = cluster = None
    if args.dask:
        from dask.distributed import Client, LocalCluster

        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True)
        client = Client(cluster)
    try:
        for term in (None, ing):
            cons_x = sc if term else None
            if not args.uncompiled:   # build (or load) the compiled solver once, here
                built = NonlinearMPC(quad, terminal=term, state_constraints=cons_x, compiled=True)
                print(f"solver: {built.solver_label}")
            spec = nmpc_campaign_spec(quad, term, state_constraints=cons_x, steps=args.steps,
                                      compiled=not args.uncompiled)
            t0 = time.perf_counter()
            res = run_campaign(spec, X0, workers=args.workers, scheduler=client,
                               chunk_size=max(2, len(X0) // (8 * args.workers)), progress=True)
            print(f"\n{res.name}: {res.trajectories} trajectories x {args.steps} steps in "
                  f"{time.perf_counter() - t0:.1f} s ({'dask' if client else 'local'}, "
                  f"{args.workers} workers); {res.steps} solves after the first of each")
            for c in CHECKS:
                print(f"  {c:22s} {res.failures.get(c, 0):6d} failures   rate <= "
                      f"{res.upper_bound(c):.2e} (95 % upper bound)")
            cex = next((f for f in res.counterexamples if f["check"] == "lyapunov_decrease"), None)
            if cex is not None:
                print(f"  decrease counterexample: start {np.round(cex['initial_state'], 4).tolist()}, "
                      f"step {cex['step']}, V(x+) - V(x) + l = {cex['value']:.4g}")
    finally:
        if client is not None:
            client.close()
            cluster.close()


if __name__ == "__main__":
    main()
