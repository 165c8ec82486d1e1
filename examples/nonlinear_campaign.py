"""Do the quadcopter's linear certificates hold on the nonlinear plant? A campaign at scale.

The four subsystem regulators (seed Table 1, textbook terminal cost), merged into rotor
commands, fly the 12-state nonlinear model (batched RK4, 8 sub-steps per Ts = 0.2 s) for 50
steps from start states uniform on

* the product of the four terminal sets (where the *linear* certificates hold), and
* a larger region, 1.5 x the terminal sets within the subsystem state constraints,

in lockstep, on two worker processes. Each campaign reports its failures per check with a
95 % Clopper–Pearson upper bound on the failure rate, and the first counterexample is
replayed on its own (the same numbers, in the model's units: rad, rad/s, m, m/s).

Then the design that does hold: the robust constraint-tightening design
(:func:`controllers.tube.robust_design`: rigorous mismatch bound, tightened MPCs, certificate)
from its certified region and from a larger one, where the certificate covers only the
start states its MPCs are feasible from.

Run: python examples/nonlinear_campaign.py [n_per_region]   (default 2000; 10000 takes a
couple of minutes on 2 cores)
"""

from __future__ import annotations

import sys
import time

import numpy as np

from controllers.nonlinear_campaigns import merged_campaign, merged_campaign_spec
from controllers.quadcopter import STATE_NAMES
from mpcverify.campaign import CHECKS, replay
from reports.quadcopter_config import builtin_tunings

TUNING = builtin_tunings()["regulator"]


def main(n: int = 2000) -> None:
    for region, scale in (("terminal", 1.0), ("larger", 1.5)):
        t0 = time.perf_counter()
        res = merged_campaign(TUNING, "textbook", region, n, steps=50, workers=2, scale=scale)
        print(f"\n{res.name}: {res.trajectories} trajectories x 50 steps in "
              f"{time.perf_counter() - t0:.1f} s")
        for c in CHECKS:
            print(f"  {c:22s} {res.failures.get(c, 0):6d} failures   rate <= {res.upper_bound(c):.2e} "
                  "(95 % upper bound)")
        cex = next((f for f in res.counterexamples if f["check"] == "state_constraints"), None)
        if cex is None:
            continue
        x = np.asarray(cex["state"])
        print(f"  counterexample: from x0 = {np.round(cex['initial_state'], 4).tolist()}")
        print(f"    at step {cex['step']}: " + ", ".join(
            f"{name} = {v:.5f}" for name, v in zip(STATE_NAMES, x) if name in ("alpha", "beta")))
        failed, _ = replay(merged_campaign_spec(TUNING, "textbook", steps=50), cex)
        print(f"    replayed alone, it fails: {sorted(failed)}")
    robust(n)


def robust(n: int) -> None:
    from controllers.nonlinear_campaigns import robust_campaign
    from controllers.tube import robust_design

    t0 = time.perf_counter()
    design = robust_design()
    print(f"\nrobust design: certificate {design.verdict} ({time.perf_counter() - t0:.1f} s)")
    for region in ("certified", "larger"):
        t0 = time.perf_counter()
        res = robust_campaign(design, n, region=region, steps=50, workers=2)
        print(f"{res.name}: {res.trajectories} trajectories x 50 steps in "
              f"{time.perf_counter() - t0:.1f} s")
        for c in CHECKS:
            if c in res.settings.get("skip", ()):
                continue  # not judged: the value decrease is not part of the robust claim
            print(f"  {c:22s} {res.failures.get(c, 0):6d} failures   rate <= "
                  f"{res.upper_bound(c):.2e} (95 % upper bound)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2000)
