"""Nonlinear campaigns at scale: the merged subsystem MPCs on the 12-state quadcopter.

The four subsystem regulators (:func:`controllers.simulation.regulator_controllers`; their
tunings ``{subsystem: (Q, R, N)}`` are the design's and are passed in, e.g. from the report
config) merged into rotor commands ``u = u_hover + Σ_k t_k v_k`` (:class:`~controllers.
simulation.MergedController`) fly the nonlinear model (:meth:`~controllers.quadcopter.
Quadcopter.step_many`, RK4 with 8 sub-steps per ``Ts = 0.2 s`` under zero-order hold) from
sampled start states. A chunk of trajectories advances in lockstep: one ``solve_many`` per
subsystem and one ``step_many`` of the plant per time step, so a campaign of 10⁴
trajectories x 50 steps takes about two minutes per core (``bench/bench_nonlinear.py``)
instead of the ~6-13 trajectories/s of the one-at-a-time ``solve_ivp`` path. The offset-free
design (:func:`merged_offset_free`) runs in lockstep too, one observer per trajectory.

Start regions (each subsystem's part sampled uniformly, independently: uniform on the
product, :func:`~controllers.simulation.product_samples`):

``terminal``  the product of the four LQR terminal sets ``Xf_k`` — invariant for each
              subsystem's *linear* model under its LQR law, so the region in which the
              linear certificates hold; on the nonlinear plant nothing is certified there,
              and failures are findings about the decomposition.
``larger``    the product of ``(s · Xf_k) ∩ X_k`` (``s = 1.5`` by default): outside the
              terminal sets, inside each subsystem's state constraints. Start states
              outside the MPC's feasible set are counted as ``initial_feasibility``, never as
              a recursive failure.

A user's certified region (e.g. a robust design's) is a dict ``{subsystem: Polytope}`` of
the same form and goes through :func:`start_states` unchanged.

The constraints judged are the plant's own (:func:`~controllers.simulation.
quad_constraint_sets`): ``|roll|, |pitch| <= 0.035 rad`` and every rotor command in
``[0, 1.5]``.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from mpcverify.campaign import CampaignResult, CampaignSpec, run_campaign
from polyset import Polytope
from polyset.errors import InvalidInputError

from .quadcopter import SUBSYSTEMS, Quadcopter
from .simulation import (
    MergedController,
    nonlinear_plant,
    product_samples,
    quad_constraint_sets,
    quad_state_bounds,
    regulator_controllers,
)

REGIONS = ("terminal", "larger")


def merged_regulators(tuning: dict, variant: str = "textbook") -> MergedController:
    """The four regulators ``tuning = {subsystem: (Q, R, N)}`` (terminal cost ``variant``:
    "seed" or "textbook") merged into rotor commands; stateless, so campaigns run it in
    lockstep (a picklable factory with ``functools.partial``)."""
    quad = Quadcopter()
    return MergedController(quad, regulator_controllers(quad, variant, tuning))


def merged_offset_free(tuning: dict, tracking_tuning: dict, subsystem: str = "z",
                       poles=(0.1, 0.2, 0.3)) -> MergedController:
    """The textbook regulators with the offset-free controller (``tracking_tuning[subsystem]
    = (Q, R, N)``, observer ``poles``) in place of ``subsystem``'s, driven by its measured
    output: a :class:`~controllers.simulation.MergedObserverController`, which campaigns
    run in lockstep with one observer per trajectory."""
    from .mpc import OffsetFreeMPC
    from .simulation import ObserverController

    quad = Quadcopter()
    sub = next(s for s in SUBSYSTEMS if s.name == subsystem)
    of = OffsetFreeMPC(quad.subsystems()[subsystem], *tracking_tuning[subsystem],
                       output=sub.output, poles=poles)
    return MergedController(quad, regulator_controllers(quad, "textbook", tuning),
                            ObserverController(of, measured_index=sub.states[sub.output]))


def merged_campaign_spec(tuning: dict, variant: str = "textbook", *, steps: int = 50, bias=None,
                         integrator: str = "rk4", name: str | None = None,
                         make_controller=None, check_lyapunov: bool = True) -> CampaignSpec:
    """The campaign of :func:`merged_regulators` on the nonlinear plant (``bias``: a constant
    rotor-command bias; ``integrator``: "rk4" batched, or "rk45" the one-at-a-time
    ``solve_ivp`` reference path). ``make_controller`` (a picklable factory of a controller
    of the 12-state plant with rotor-command outputs, e.g. ``partial(merged_offset_free,
    ...)`` or a robust design's) replaces the merged regulators."""
    X, U = quad_constraint_sets()
    return CampaignSpec(make_controller or partial(merged_regulators, tuning, variant),
                        partial(nonlinear_plant, None, None if bias is None else np.asarray(bias, float),
                                integrator),
                        X, U, steps=steps, name=name or f"nonlinear/{variant}",
                        check_lyapunov=check_lyapunov)


def start_region(tuning: dict, region: str = "terminal", variant: str = "textbook",
                 scale: float = 1.5) -> dict[str, Polytope]:
    """The per-subsystem sets whose product is the start region ``region`` (module
    docstring); ``scale`` is the factor of the ``larger`` region."""
    if region not in REGIONS:
        raise InvalidInputError(f"unknown start region {region!r} (expected one of {REGIONS})")
    quad = Quadcopter()
    ctrls = regulator_controllers(quad, variant, tuning)
    if region == "terminal":
        return {name: c.Xf for name, c in ctrls.items()}
    if not scale > 1.0:
        raise InvalidInputError(f"the larger region needs a scale > 1, got {scale}")
    subs = quad.subsystems()
    return {s.name: ctrls[s.name].Xf.scale(scale) & subs[s.name].X for s in SUBSYSTEMS}


def start_states(sets: dict[str, Polytope], n: int, seed: int = 0) -> np.ndarray:
    """``n`` full 12-states uniform on the product of ``sets`` (one set per subsystem)."""
    missing = {s.name for s in SUBSYSTEMS} - set(sets)
    if missing:
        raise InvalidInputError(f"start region lacks subsystems {sorted(missing)}")
    if int(n) < 1:
        raise InvalidInputError(f"need at least one start state, got n = {n}")
    return product_samples(sets, int(n), seed)


def merged_campaign(tuning: dict, variant: str = "textbook", region: str | dict = "terminal",
                    n: int = 10_000,
                    *, steps: int = 50, seed: int = 0, workers: int = 1, scheduler=None,
                    chunk_size: int = 250, progress: bool = False, scale: float = 1.5,
                    integrator: str = "rk4", bias=None, make_controller=None,
                    check_lyapunov: bool = True) -> CampaignResult:
    """Run the merged regulators ``tuning`` (or ``make_controller``'s controller, see
    :func:`merged_campaign_spec`) on the nonlinear plant from ``n`` start states of
    ``region`` (a name of :data:`REGIONS`, sets of the ``variant`` regulators, or a dict of
    per-subsystem sets, e.g. a robust design's certified region). The result carries the
    failure counts, the 95 % Clopper–Pearson upper bounds (``upper_bound``), replayable
    counterexamples and, in ``settings``, the region, the integrator and its sub-steps."""
    from .quadcopter import RK4_SUBSTEPS

    sets = start_region(tuning, region, variant, scale) if isinstance(region, str) else region
    X0 = start_states(sets, n, seed)
    label = region if isinstance(region, str) else "user"
    spec = merged_campaign_spec(tuning, variant, steps=steps, integrator=integrator, bias=bias,
                                name=f"nonlinear/{variant}/{label}",
                                make_controller=make_controller, check_lyapunov=check_lyapunov)
    res = run_campaign(spec, X0, workers=workers, scheduler=scheduler, chunk_size=chunk_size,
                       progress=progress)
    res.settings.update({"start_region": label, "seed": seed, "integrator": integrator,
                         "rk4_substeps": RK4_SUBSTEPS if integrator == "rk4" else None,
                         **({"region_scale": scale} if label == "larger" else {})})
    return res


# ---------------------------------------------------------------- the robust design at scale
#: Half-widths of the sampling box for the coordinates the robust design's region ``R``
#: leaves free (m/s, m, rad): start states are uniform on (certified region) ∩ this box.
ROBUST_SAMPLING_BOX = {"velocity": 0.5, "position": 2.0, "yaw": float(np.pi / 4)}


def _robust_controller(design):
    return design.controller(Quadcopter())


def robust_sampling_box(design, scale: float = 1.0, box: dict | None = None):
    """``(lower, upper)`` 12-state bounds of the robust design's sampling box: the region's
    bounded coordinates (rad/s, rad; times ``scale``) and :data:`ROBUST_SAMPLING_BOX` (or
    ``box``'s entries) for the free ones (m/s, m, rad)."""
    unknown = set(box or {}) - set(ROBUST_SAMPLING_BOX)
    if unknown:
        raise InvalidInputError(f"unknown sampling-box keys {sorted(unknown)} (expected "
                                f"{sorted(ROBUST_SAMPLING_BOX)})")
    if not scale > 0:
        raise InvalidInputError(f"the sampling box needs a scale > 0, got {scale}")
    box = {**ROBUST_SAMPLING_BOX, **(box or {})}
    hi = np.zeros(12)
    hi[6:9], hi[9:12], hi[5] = box["velocity"], box["position"], box["yaw"]
    lo = -hi
    for i, (a, b) in design.spec.state_bounds().items():
        lo[i], hi[i] = scale * a, scale * b
    return lo, hi


def robust_start_states(design, n: int, seed: int = 0, *, region: str = "certified",
                        scale: float = 1.5, box: dict | None = None,
                        max_rounds: int = 200) -> np.ndarray:
    """``n`` start states for the robust design (:class:`controllers.tube.RobustQuadDesign`).

    ``certified``: uniform on the certified region — every subsystem part feasible for its
    robust MPC, where the design's certificate guarantees recursive feasibility and the
    constraints on the nonlinear plant — intersected with the box of the region's bounds and
    :data:`ROBUST_SAMPLING_BOX` (:func:`robust_sampling_box`; rejection sampling per
    subsystem: each part uniform on its feasible set ∩ box, so the product is uniform).

    ``larger``: uniform on that box with every half-width times ``scale`` (rates, velocities,
    positions, heading), within the plant's own state constraints (the tilt limit,
    :func:`~controllers.simulation.quad_state_bounds`), feasible or not. The certificate
    covers exactly the start states from which all four robust MPCs are feasible; about the
    others it says nothing, and a campaign counts them as initial infeasibility (the region
    the robust design gives up: a finding, not a contradiction).

    Raises :class:`InvalidInputError` when fewer than ``n`` feasible parts turn up in
    ``max_rounds`` rounds of ``n`` candidates.
    """
    if region not in REGIONS_ROBUST:
        raise InvalidInputError(f"unknown start region {region!r} (expected one of {REGIONS_ROBUST})")
    lo, hi = robust_sampling_box(design, 1.0, box)
    rng = np.random.default_rng(seed)
    if region == "larger":
        if not scale > 1.0:
            raise InvalidInputError(f"the larger region needs a scale > 1, got {scale}")
        x_lo, x_hi = quad_state_bounds()
        return rng.uniform(np.maximum(scale * lo, x_lo), np.minimum(scale * hi, x_hi), (int(n), 12))
    ctrl = _robust_controller(design)
    X0 = np.zeros((int(n), 12))
    for s in SUBSYSTEMS:
        idx = list(s.states)
        kept: list[np.ndarray] = []
        for _ in range(max_rounds):
            cand = rng.uniform(lo[idx], hi[idx], (int(n), len(idx)))
            kept += [c for c, r in zip(cand, ctrl.controllers[s.name].solve_many(cand)) if r.feasible]
            if len(kept) >= n:
                break
        if len(kept) < n:
            raise InvalidInputError(f"{s.name}: only {len(kept)} of {n} sampled states are feasible "
                                    "for the robust MPC in the sampling box")
        X0[:, idx] = np.array(kept[:n])
    return X0


REGIONS_ROBUST = ("certified", "larger")


def robust_campaign(design, n: int = 10_000, *, region: str = "certified", steps: int = 50,
                    seed: int = 0, workers: int = 1, scheduler=None, chunk_size: int = 250,
                    progress: bool = False, scale: float = 1.5) -> CampaignResult:
    """The merged robust design on the nonlinear plant (batched RK4) from ``n`` start states
    of ``region`` (:func:`robust_start_states`), in lockstep. The certificate claims
    recursive feasibility and the state and input constraints in the certified region; the
    value-decrease checks are not part of it and are skipped (a bounded disturbance is
    always present), convergence is judged as for every campaign."""
    X0 = robust_start_states(design, n, seed, region=region, scale=scale)
    X, U = quad_constraint_sets()
    spec = CampaignSpec(partial(_robust_controller, design), partial(nonlinear_plant, None, None),
                        X, U, steps=steps, name=f"nonlinear/robust/{region}", check_lyapunov=False)
    res = run_campaign(spec, X0, workers=workers, scheduler=scheduler, chunk_size=chunk_size,
                       progress=progress)
    res.settings.update({"start_region": region, "seed": seed, "integrator": "rk4",
                         "sampling_box": dict(ROBUST_SAMPLING_BOX),
                         **({"region_scale": scale} if region == "larger" else {})})
    return res
