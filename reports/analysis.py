"""The analysis behind ``mpcverify report`` and ``mpcverify check``: config -> results.

For every subsystem: LQR law, terminal set O∞, feasible set (``K_i`` computed exactly up to a
facet budget; start-state membership in ``X_N`` decided exactly by LP), the terminal-ingredient
certificate for each terminal-cost variant ("seed" = ``x_N'Q x_N`` as the report states it,
"textbook" = DARE ``P``), closed-loop campaigns from the computed feasible set, and the
regulation run from the start states. For the built-in quadcopter also the decomposition
checks and the nonlinear flights along the "MPC" path (tracking, offset-free, NMPC).
"""

from __future__ import annotations

import datetime as _dt
import platform
import time
from dataclasses import replace
from functools import partial

import numpy as np

from mpcverify.campaign import (
    CampaignSpec,
    initial_states,
    linear_plant,
    nominal_closed_loop,
    run_campaign,
    settling_time,
)
from mpcverify.lqr import lqr
from mpcverify.results import CheckResult, make_check
from mpcverify.sets import controllable_set, feasible_set_contains, lqr_terminal_set
from mpcverify.terminal import check_reference_range, check_terminal_ingredients
from polyset import DEFAULT

from .config import AnalysisConfig, SubsystemSpec


def _prefixed(checks, prefix: str, **details) -> list[CheckResult]:
    """The same checks with ids ``prefix.<id>`` (and extra ``details``)."""
    return [replace(c, id=f"{prefix}.{c.id}", details={**c.details, **details}) for c in checks]


def _make_mpc(system, Q, R, N, variant):
    from controllers.mpc import LinearMPC

    return LinearMPC(system, Q, R, N, terminal_cost=variant)


def _make_plant(system):
    return linear_plant(system)


def versions() -> dict:
    import casadi
    import daqp
    import scipy

    import polyset

    out = {"mpcverify": polyset.__version__, "python": platform.python_version(),
           "numpy": np.__version__, "scipy": scipy.__version__, "casadi": casadi.__version__,
           "daqp": getattr(daqp, "__version__", "unknown")}
    try:
        from importlib.metadata import version

        out["pycddlib-standalone"] = version("pycddlib-standalone")
        out["daqp"] = version("daqp")
    except Exception:  # noqa: BLE001
        pass
    return out




def analyse_subsystem(spec: SubsystemSpec, *, quick: bool, samples: int, steps: int, seed: int,
                      workers: int = 1, scheduler=None, progress: bool = False, log=print) -> dict:
    sysk, name = spec.system, spec.name
    t0 = time.perf_counter()
    K, P = lqr(sysk.A, sysk.B, spec.Q, spec.R)
    term = lqr_terminal_set(sysk, K)
    log(f"  [{name}] terminal set: {term.set.n_constraints} facets, {term.iterations} iterations"
        f" ({'converged' if term.converged else 'NOT converged'})")
    checks: list[CheckResult] = []
    checks.append(make_check("terminal_set.converged", name, 0.0 if term.converged else -1.0, 0.0,
                             statement="the O_inf iteration reached finite determination",
                             counterexample={"iterations": term.iterations},
                             reason=term.details.get("reason")))
    budget = 120 if quick else 400
    feas = controllable_set(sysk, term.set, spec.N, max_facets=budget, keep_intermediates=False)
    log(f"  [{name}] feasible set: K_{feas.iterations} of X_{spec.N} "
        f"({feas.set.n_constraints} facets{'' if feas.converged else ', facet budget reached'})")
    for j, x0 in enumerate(spec.start_states):
        inside, useq = feasible_set_contains(sysk, term.set, spec.N, x0)
        checks.append(make_check(
            f"feasible_set.start_state_{j}", name, 0.0 if inside else -1.0, 0.0,
            statement=f"start state {np.round(x0, 4).tolist()} lies in X_{spec.N} "
                      "(exact LP over the horizon's inputs)",
            counterexample={"x0": x0}, witness_inputs=None if useq is None else useq.ravel()))
    variants = {}
    for variant in spec.terminal_costs:
        Pf = spec.Q if variant == "seed" else P
        cert = check_terminal_ingredients(sysk, spec.Q, spec.R, K, Pf, term.set, name=name)
        checks.extend(_prefixed(cert, variant))
        # campaigns: start states sampled uniformly from the computed (inner) feasible set
        start_set = feas.set
        X0 = initial_states(start_set, samples, seed=seed)
        cspec = CampaignSpec(partial(_make_mpc, sysk, spec.Q, spec.R, spec.N, variant),
                             partial(_make_plant, sysk), sysk.X, sysk.U, steps=steps,
                             name=f"{name}/{variant}")
        camp = run_campaign(cspec, X0, workers=workers, scheduler=scheduler, progress=progress)
        checks.extend(_prefixed(camp.checks(name), variant))
        # regulation run from the start states
        ctrl = _make_mpc(sysk, spec.Q, spec.R, spec.N, variant)
        runs = []
        for x0 in spec.start_states:
            X_, U_, _ = nominal_closed_loop(sysk, ctrl.solve, x0, max(steps, 75))
            out_idx = sysk.n - 1
            runs.append({"x0": np.asarray(x0), "x": X_, "u": U_,
                         "settling_time_s": settling_time(X_[:, out_idx], sysk.Ts or 1.0)})
        variants[variant] = {"campaign": camp, "runs": runs}
        log(f"  [{name}] {variant}: campaign {camp.trajectories} trajectories, failures "
            f"{ {k: v for k, v in camp.failures.items() if v} or 'none' }")
    return {"name": name, "system": sysk, "Q": spec.Q, "R": spec.R, "N": spec.N, "K": K, "P": P,
            "terminal": term, "feasible": feas, "checks": checks, "variants": variants,
            "seconds": time.perf_counter() - t0}


def _make_merged(variant):
    from controllers.quadcopter import Quadcopter
    from controllers.simulation import MergedController, regulator_controllers

    quad = Quadcopter()
    return MergedController(quad, regulator_controllers(quad, variant))


def _make_merged_offset_free():
    from controllers.mpc import OffsetFreeMPC
    from controllers.quadcopter import Quadcopter
    from controllers.simulation import (
        TRACKING_TUNING,
        MergedController,
        ObserverController,
        regulator_controllers,
    )

    quad = Quadcopter()
    of = OffsetFreeMPC(quad.subsystems()["z"], *TRACKING_TUNING["z"], output=1)
    return MergedController(quad, regulator_controllers(quad, "textbook"), ObserverController(of))


def _make_nonlinear_plant(bias):
    from controllers.simulation import nonlinear_plant

    return nonlinear_plant(None, bias)


def nonlinear_campaigns(quick: bool, seed: int, workers: int = 1, scheduler=None,
                        progress: bool = False) -> dict:
    """Do the linear-model certificates carry over to the nonlinear plant?

    The four regulators merged into rotor commands (seed and textbook terminal costs), and the
    textbook regulators with the offset-free z-controller under a -0.1 rotor bias, flown on the
    nonlinear model from start states uniform on the product of the four terminal sets (the
    offset-free design: its own z terminal set). Constraints: |roll|, |pitch| <= 0.035 and
    the rotor limits [0, 1.5] (the plant's, not the subsystems' boxes).
    """
    from controllers.mpc import OffsetFreeMPC
    from controllers.quadcopter import Quadcopter
    from controllers.simulation import (
        TRACKING_TUNING,
        product_samples,
        quad_constraint_sets,
        regulator_controllers,
    )

    quad = Quadcopter()
    X, U = quad_constraint_sets(quad)
    n = 16 if quick else 120
    steps = 30 if quick else 50
    out = {}
    for variant in ("seed", "textbook"):
        sets = {k: c.Xf for k, c in regulator_controllers(quad, variant).items()}
        X0 = product_samples(sets, n, seed)
        spec = CampaignSpec(partial(_make_merged, variant), partial(_make_nonlinear_plant, None),
                            X, U, steps=steps, name=f"nonlinear/{variant}")
        out[variant] = run_campaign(spec, X0, workers=workers, scheduler=scheduler,
                                    progress=progress, chunk_size=max(4, n // 8))
    sets = {k: c.Xf for k, c in regulator_controllers(quad, "textbook").items()}
    sets["z"] = OffsetFreeMPC(quad.subsystems()["z"], *TRACKING_TUNING["z"], output=1).tracking.mpc.Xf
    X0 = product_samples(sets, n, seed)
    spec = CampaignSpec(_make_merged_offset_free, partial(_make_nonlinear_plant, np.full(4, -0.1)),
                        X, U, steps=steps, name="nonlinear/offset-free", check_lyapunov=False)
    out["offset-free (bias -0.1)"] = run_campaign(spec, X0, workers=workers, scheduler=scheduler,
                                                  progress=progress, chunk_size=max(4, n // 8))
    return out


def _make_tracking(name):
    from controllers.mpc import TrackingMPC
    from controllers.quadcopter import SUBSYSTEMS, Quadcopter
    from controllers.simulation import TRACKING_TUNING

    sub = next(s for s in SUBSYSTEMS if s.name == name)
    return TrackingMPC(Quadcopter().subsystem(name), *TRACKING_TUNING[name], output=sub.output)


def tracking_over_references(quick: bool, seed: int, workers: int = 1, scheduler=None) -> list:
    """Tracking controllers (seed Table 2) over admissible references.

    For each subsystem and each reference of a grid over the range the design is meant for
    (positions -2..2 m, yaw -π/4..π/4): the steady-state target, the terminal certificate at
    that target (shifted set ``x_s + Xf``, law ``u = u_s - K (x - x_s)``), and a campaign from
    start states uniform on ``x_s + Xf`` tracking it.
    """
    from controllers.quadcopter import SUBSYSTEMS

    checks = []
    n = 8 if quick else 60
    for sub in SUBSYSTEMS:
        ctrl = _make_tracking(sub.name)
        mpc = ctrl.mpc
        span = np.pi / 4 if sub.name == "yaw" else 2.0
        C = np.zeros((1, ctrl.system.n))
        C[0, sub.output] = 1.0
        checks.append(check_reference_range(ctrl.system, mpc.K, mpc.Xf, C, -span, span,
                                            name=sub.name))
        for j, r in enumerate(np.linspace(-span, span, 3 if quick else 5)):
            xs, us, exact = ctrl.target(r)
            cert = check_terminal_ingredients(ctrl.system, mpc.Q, mpc.R, mpc.K, mpc.P, mpc.Xf,
                                              target=(xs, us), name=sub.name)
            tag = f"tracking.r{j}"
            checks.extend(_prefixed([c for c in cert if not c.id.startswith("stage_cost")], tag,
                                    reference=float(r), target_exact=exact))
            X0 = initial_states(mpc.Xf.translate(xs), n, seed=seed + j)
            spec = CampaignSpec(partial(_make_tracking, sub.name), partial(_make_plant, ctrl.system),
                                ctrl.system.X, ctrl.system.U, steps=40, target=(xs, us),
                                reference=float(r), name=f"{sub.name}/tracking r={r:.3g}")
            camp = run_campaign(spec, X0, workers=workers, scheduler=scheduler,
                                chunk_size=max(4, n // 4))
            checks.extend(_prefixed(camp.checks(sub.name), tag, reference=float(r)))
    return checks


def analyse_quadcopter_plant(quick: bool, log=print, seed: int = 0, workers: int = 1,
                             scheduler=None, progress: bool = False) -> dict:
    from controllers.mpc import OffsetFreeMPC
    from controllers.nmpc import NonlinearMPC
    from controllers.quadcopter import Quadcopter
    from controllers.simulation import (
        TRACKING_TUNING,
        fly_merged,
        fly_nmpc,
        tracking_controllers,
        tracking_steps,
    )

    quad = Quadcopter()
    checks = quad.check_decomposition()
    steps_run = tracking_steps()
    for name, run in steps_run.items():
        ok = run["feasible"] and run["in_X"] and run["in_U"]
        checks.append(make_check(
            "tracking_step.admissible", name, 0.0 if ok else -1.0, 0.0,
            statement=f"step to the reference {run['reference']:.4g} (Table 2 tuning): every "
                      "problem feasible, states in X and inputs in U",
            counterexample={"feasible": run["feasible"], "in_X": run["in_X"], "in_U": run["in_U"]},
            settling_time_s=run["settling_time_s"]))
    Tf = 40.0
    t0 = time.perf_counter()
    ctrl = tracking_controllers(quad)
    flights = {"linear tracking": fly_merged(quad, ctrl, Tf=Tf)}
    log(f"  nonlinear plant: linear tracking flown ({time.perf_counter() - t0:.1f} s)")
    of = OffsetFreeMPC(quad.subsystems()["z"], *TRACKING_TUNING["z"], output=1)
    flights["offset-free (bias -0.1)"] = fly_merged(quad, ctrl, Tf=Tf, bias=np.full(4, -0.1),
                                                    offset_free=of)
    obs = of.observer_eigenvalues
    pole_error = float(np.max(np.abs(obs - of.requested_poles)))
    checks.append(make_check("offset_free.observer_poles", "z", -pole_error, 1e-6,
                             statement="observer eigenvalues equal the requested poles",
                             counterexample={"eigenvalues": obs, "requested": of.requested_poles},
                             gain=of.L.ravel()))
    fo = flights["offset-free (bias -0.1)"]
    zerr = fo.x[1:, 11] - fo.ref[:, 2]
    nm = NonlinearMPC(quad, N=20)
    flights["nonlinear MPC"] = fly_nmpc(quad, nm, Tf=8.0 if quick else Tf)
    log(f"  nonlinear plant: NMPC flown ({time.perf_counter() - t0:.1f} s)")
    metrics = {k: v.metrics(quad) for k, v in flights.items()}
    for label, m in metrics.items():
        checks.append(make_check(
            f"nonlinear.{label.split(' ')[0]}.feasible", "quadcopter", -float(m["infeasible_steps"]), 0.0,
            statement=f"{label}: every controller problem solved along the path",
            counterexample={"infeasible_steps": m["infeasible_steps"]}))
    metrics["offset-free (bias -0.1)"]["initial_drop_m"] = float(zerr.min())
    checks.extend(tracking_over_references(quick, seed, workers, scheduler))
    log(f"  tracking over admissible references checked ({time.perf_counter() - t0:.1f} s)")
    camps = nonlinear_campaigns(quick, seed, workers, scheduler, progress)
    for label, camp in camps.items():
        key = label.split(" ")[0]
        checks.extend(replace(c, id=f"nonlinear_campaign.{key}.{c.id.split('.', 1)[1]}")
                      for c in camp.checks("quadcopter"))
    log(f"  nonlinear plant: campaigns done ({time.perf_counter() - t0:.1f} s)")
    return {"quad": quad, "checks": checks, "flights": flights, "metrics": metrics,
            "campaigns": camps, "observer": {"eigenvalues": obs, "gain": of.L.ravel()},
            "tracking_steps": steps_run}


def run_analysis(cfg: AnalysisConfig, *, quick: bool = False, seed: int | None = None,
                 workers: int = 1, scheduler=None, progress: bool = False, log=print) -> dict:
    seed = cfg.seed if seed is None else seed
    samples = cfg.quick_samples if quick else cfg.samples
    steps = cfg.steps
    t0 = time.perf_counter()
    subs = []
    for spec in cfg.subsystems:
        log(f"subsystem {spec.name}:")
        subs.append(analyse_subsystem(spec, quick=quick, samples=samples, steps=steps, seed=seed,
                                      workers=workers, scheduler=scheduler, progress=progress,
                                      log=log))
    plant = (analyse_quadcopter_plant(quick, log, seed, workers, scheduler, progress)
             if cfg.model == "quadcopter" else None)
    checks = [c for s in subs for c in s["checks"]] + (plant["checks"] if plant else [])
    return {"config": cfg, "subsystems": subs, "plant": plant, "checks": checks,
            "meta": {"name": cfg.name, "config": cfg.path, "seed": seed, "quick": quick,
                     "samples": samples, "steps": steps,
                     "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                     "versions": versions(), "tolerance": DEFAULT.as_dict(),
                     "seconds": time.perf_counter() - t0}}


def results_json(res: dict) -> dict:
    """The documented JSON form (see docs/results-schema.md)."""
    from mpcverify.results import SCHEMA_VERSION, _plain

    out = {"schema_version": SCHEMA_VERSION, "meta": _plain(res["meta"]), "subsystems": {},
           "checks": [c.to_dict() for c in res["checks"]]}
    for s in res["subsystems"]:
        sets = [{"name": "terminal_set", **s["terminal"].set.to_dict(),
                 "iterations": s["terminal"].iterations, "converged": s["terminal"].converged},
                {"name": "feasible_set", **s["feasible"].set.to_dict(),
                 "iterations": s["feasible"].iterations, "converged": s["feasible"].converged,
                 "horizon": s["N"], "details": _plain(s["feasible"].details)}]
        out["subsystems"][s["name"]] = {
            "A": s["system"].A.tolist(), "B": s["system"].B.tolist(),
            "Q": s["Q"].tolist(), "R": s["R"].tolist(), "N": s["N"],
            "K": s["K"].tolist(), "P": s["P"].tolist(), "sets": sets,
            "checks": [c.to_dict() for c in s["checks"]],
            "campaigns": {v: d["campaign"].to_dict() for v, d in s["variants"].items()},
            "settling_time_s": {v: [r["settling_time_s"] for r in d["runs"]]
                                for v, d in s["variants"].items()},
            "seconds": s["seconds"]}
    if res["plant"]:
        out["tracking_steps"] = {
            name: {"reference": run["reference"], "settling_time_s": run["settling_time_s"],
                   "final_error": run["final_error"], "feasible": run["feasible"],
                   "in_X": run["in_X"], "in_U": run["in_U"]}
            for name, run in res["plant"]["tracking_steps"].items()}
        out["nonlinear"] = {"metrics": _plain(res["plant"]["metrics"]),
                            "observer": _plain(res["plant"]["observer"]),
                            "campaigns": {k: v.to_dict() for k, v in res["plant"]["campaigns"].items()}}
    return out
