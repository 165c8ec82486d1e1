"""The batched nonlinear quadcopter plant and the merged MPCs in lockstep on it.

Specification: the batched RK4 plant agrees with a tight-tolerance ``solve_ivp`` reference to
the error its docstring states, row by row whatever the batch; a state that becomes
non-finite ends its trajectory as a failure; the lockstep campaign finds what the
one-trajectory-at-a-time ``solve_ivp`` campaign finds; a dask cluster gives the same result
as one process.
"""

from functools import partial

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controllers.nonlinear_campaigns import (
    merged_campaign,
    merged_campaign_spec,
    merged_offset_free,
    merged_regulators,
    start_region,
    start_states,
)
from controllers.quadcopter import Quadcopter
from controllers.simulation import MergedController, nonlinear_plant, quad_constraint_sets
from mpcverify.campaign import CampaignSpec, run_campaign
from mpcverify.errors import DimensionError
from mpcverify.protocol import ControlResult
from polyset.errors import InvalidInputError
from reports.quadcopter_config import builtin_tunings

QUAD = Quadcopter()



TUNING = builtin_tunings()["regulator"]


def wide_states(k, seed=0):
    """States and commands wider than any campaign's: |ω| <= 1, |α|,|β| <= 0.1, |v| <= 2,
    commands beyond both rotor limits (saturated by the model)."""
    rng = np.random.default_rng(seed)
    X = np.zeros((k, 12))
    X[:, 0:3] = rng.uniform(-1, 1, (k, 3))
    X[:, 3:5] = rng.uniform(-0.1, 0.1, (k, 2))
    X[:, 5] = rng.uniform(-np.pi, np.pi, k)
    X[:, 6:9] = rng.uniform(-2, 2, (k, 3))
    X[:, 9:12] = rng.uniform(-3, 3, (k, 3))
    return X, rng.uniform(-0.2, 1.7, (k, 4))


def tight_reference(x, u):
    uu = np.clip(u, QUAD.p.u_min, QUAD.p.u_max)
    return solve_ivp(lambda t, y: QUAD.f(y, uu), (0.0, QUAD.p.Ts), x, method="DOP853",
                     rtol=1e-10, atol=1e-12).y[:, -1]


def test_batched_plant_agrees_with_the_tight_reference_to_the_stated_error():
    X, U = wide_states(24)
    ref = np.array([tight_reference(x, u) for x, u in zip(X, U)])
    err = np.abs(QUAD.step_many(X, U) - ref)
    assert err.max() <= 9e-9          # the docstring's bound, any entry
    assert err[:, [3, 4]].max() <= 3e-10  # roll/pitch, the constrained entries
    # and the current adaptive path agrees with both
    assert np.abs(np.array([QUAD.step(x, u) for x, u in zip(X, U)]) - ref).max() <= 2e-8


def test_batched_plant_rows_do_not_depend_on_the_batch_and_bias_is_applied_before_saturation():
    X, U = wide_states(9, seed=1)
    batch = QUAD.step_many(X, U, bias=np.full(4, -0.1))
    rows = np.array([QUAD.step_many(x[None], u[None], bias=np.full(4, -0.1))[0] for x, u in zip(X, U)])
    assert np.array_equal(batch, rows)  # bit for bit
    shifted = QUAD.step_many(X, np.clip(U - 0.1, -5, 5))
    assert np.array_equal(batch, shifted)


def test_batched_plant_rejects_wrong_shapes():
    with pytest.raises(DimensionError):
        QUAD.step_many(np.zeros((3, 11)), np.zeros((3, 4)))
    with pytest.raises(DimensionError):
        QUAD.step_many(np.zeros((3, 12)), np.zeros((2, 4)))
    with pytest.raises(InvalidInputError):
        QUAD.step_many(np.zeros((1, 12)), np.zeros((1, 4)), substeps=0)
    with pytest.raises(InvalidInputError):
        nonlinear_plant(QUAD, integrator="euler")


class Hover:
    """Hover commands whatever the state (feasible everywhere): the plant alone decides."""

    def solve(self, x, reference=None):
        return ControlResult(np.full(4, QUAD.p.hover_input), True, "optimal", 0.0)

    def solve_many(self, X, reference=None):
        return [self.solve(x) for x in X]


def test_a_state_that_overflows_ends_its_trajectory_as_a_failure():
    """Body rates of 1e160 rad/s overflow ``ω × Iω`` within one step: the plant returns a
    NaN row, the campaign records a ``state_constraints`` failure at step 1 and judges that
    trajectory no further; the trajectory at rest beside it is unaffected and passes."""
    X0 = np.zeros((2, 12))
    X0[1, :3] = [1e160, 1e160, 1e160]
    nxt = QUAD.step_many(X0, np.full((2, 4), QUAD.p.hover_input))
    assert np.isnan(nxt[1]).all() and np.array_equal(nxt[0], np.zeros(12))
    X, U = quad_constraint_sets()
    spec = CampaignSpec(Hover, nonlinear_plant, X, U, steps=5, check_lyapunov=False)
    res = run_campaign(spec, X0)
    assert res.failures["state_constraints"] == 1 and res.failures["convergence"] == 0
    (cex,) = [c for c in res.counterexamples if c["check"] == "state_constraints"]
    assert cex["value"] == "non-finite" and cex["step"] == 1 and cex["initial_state"][0] == 1e160


class OneAtATimeMerged(MergedController):
    """The merged regulators through ``solve`` only, one trajectory at a time."""

    def reset(self):
        pass


def _one_at_a_time(variant):
    return OneAtATimeMerged(QUAD, merged_regulators(TUNING, variant).controllers)


def _findings(res):
    return sorted((c["check"], tuple(np.round(c["initial_state"], 12)), c["step"])
                  for c in res.counterexamples)


@pytest.mark.parametrize("variant", ["seed", "textbook"])
def test_lockstep_campaign_finds_what_the_one_at_a_time_solve_ivp_campaign_finds(variant):
    X0 = start_states(start_region(TUNING, "terminal", variant), 10, seed=3)
    X0 = np.vstack([X0, start_states(start_region(TUNING, "larger", variant, 1.5), 6, seed=4)])
    lock = run_campaign(merged_campaign_spec(TUNING, variant, steps=12), X0, chunk_size=8)
    X, U = quad_constraint_sets()
    old = CampaignSpec(partial(_one_at_a_time, variant), partial(nonlinear_plant, None, None, "rk45"),
                       X, U, steps=12)
    ref = run_campaign(old, X0)
    assert lock.failures == ref.failures
    assert _findings(lock) == _findings(ref)
    assert sum(lock.failures.values()) > 0  # the sample does reach failures to compare


def test_merged_campaign_states_its_region_and_its_bound():
    res = merged_campaign(TUNING, "textbook", "terminal", 6, steps=4, seed=1)
    assert res.trajectories == 6 and res.settings["start_region"] == "terminal"
    assert res.settings["integrator"] == "rk4" and res.settings["rk4_substeps"] == 8
    assert 0 < res.upper_bound("recursive_feasibility") <= 1
    with pytest.raises(InvalidInputError):
        merged_campaign(TUNING, "textbook", "everywhere", 4)
    with pytest.raises(InvalidInputError):
        start_states({"x": None}, 3)


def run_locally_and_on_dask(spec, X0, chunk_size):
    """The campaign in this process and on a one-worker dask LocalCluster (processes)."""
    from dask.distributed import Client, LocalCluster

    local = run_campaign(spec, X0, chunk_size=chunk_size)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        return local, run_campaign(spec, X0, chunk_size=chunk_size, scheduler=client)


def test_nonlinear_campaign_is_identical_on_a_dask_cluster_and_in_one_process():
    X0 = start_states(start_region(TUNING, "larger", "textbook", 1.5), 12, seed=5)
    spec = merged_campaign_spec(TUNING, "textbook", steps=10)
    local, dist = run_locally_and_on_dask(spec, X0, chunk_size=6)
    assert dist.failures == local.failures and dist.worst_margins == local.worst_margins
    assert dist.counterexamples == local.counterexamples


class NoBatchObserver:
    """An ObserverController seen without ``reset_many``: one trajectory at a time."""

    def __init__(self, inner):
        self.inner = inner

    def reset(self):
        self.inner.reset()

    def solve(self, x, reference=None):
        return self.inner.solve(x, reference)


def _merged_offset_free(lockstep: bool):
    t = builtin_tunings()
    ctrl = merged_offset_free(t["regulator"], t["tracking"])
    if not lockstep:
        ctrl = MergedController(ctrl.quad, ctrl.controllers, NoBatchObserver(ctrl.z_controller))
    return ctrl


def test_offset_free_design_with_its_observers_runs_in_lockstep_with_the_same_results():
    """The merged design with the offset-free z-controller (an observer per trajectory) under a
    -0.1 rotor bias: lockstep (one observer state per trajectory, restored per row) and one
    trajectory at a time give the same failures, margins and counterexamples."""
    X0 = start_states(start_region(TUNING, "terminal", "textbook"), 8, seed=2)
    X, U = quad_constraint_sets()

    def spec(lockstep):
        return CampaignSpec(partial(_merged_offset_free, lockstep),
                            partial(nonlinear_plant, None, np.full(4, -0.1)), X, U, steps=15,
                            check_lyapunov=False)

    assert hasattr(_merged_offset_free(True), "reset_many")
    assert not hasattr(_merged_offset_free(False), "reset_many")
    lock = run_campaign(spec(True), X0, chunk_size=8)
    one = run_campaign(spec(False), X0, chunk_size=8)
    assert lock.failures == one.failures and lock.steps == one.steps
    # the stateless subsystems' batched solves equal their one-by-one solves up to rounding
    for c, m in one.worst_margins.items():
        if np.isnan(m):  # a check that judged nothing (skipped) has no margin
            assert np.isnan(lock.worst_margins[c])
            continue
        assert lock.worst_margins[c] == pytest.approx(m, rel=1e-9, abs=1e-12)
    assert _findings(lock) == _findings(one)


def test_offset_free_qp_from_the_offset_map_is_the_qp_rebuilt_for_each_estimate():
    """One QP workspace serves every disturbance estimate: from random estimates (x̂, d̂) and
    references, the offset-free solve equals a LinearMPC built afresh on ``U + d̂`` around the
    same target (same feasibility, inputs and values to rounding)."""
    from controllers.mpc import LinearMPC, OffsetFreeMPC

    sub = QUAD.subsystems()["z"]
    of = OffsetFreeMPC(sub, *builtin_tunings()["tracking"]["z"], output=1)
    mpc = of.tracking.mpc
    rng = np.random.default_rng(7)
    feasible = 0
    for _ in range(12):
        z = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-0.15, 0.15)]
        r = rng.uniform(-2, 2)
        of.reset(z[:2], z[2:])
        res = of.solve(None, r)
        xs, us, _ = of.tracking.target(r, z[2:])
        fresh = LinearMPC(sub.with_sets(U=sub.U.translate(z[2:])), mpc.Q, mpc.R, mpc.N,
                          terminal_cost=mpc.P, terminal_set=mpc.Xf)
        ref = fresh.solve(z[:2], (xs, us + z[2:]))
        assert res.feasible == ref.feasible
        if ref.feasible:
            feasible += 1
            assert res.u == pytest.approx(ref.u - z[2:], abs=1e-9)
            assert res.value == pytest.approx(ref.value, rel=1e-9)
    assert feasible >= 6


def test_samples_override_reaches_the_nonlinear_campaigns_of_the_report():
    """``run_analysis(samples=n)`` (the CLI's ``--samples``) sets every campaign's start-state
    count, the nonlinear-plant ones included, which the config otherwise sets on their own;
    the textbook design is also flown from the larger region, with ids of its own."""
    from reports.analysis import run_analysis
    from reports.config import load_config

    res = run_analysis(load_config(), quick=True, sections=["nonlinear_campaigns"], samples=3,
                       log=lambda m: None)
    section = res.section("nonlinear_campaigns")
    labels = [label for label, _ in section.results]
    assert len(labels) == 4 and any("larger region" in label for label in labels)
    assert all(camp.trajectories == 3 for _, camp in section.results)
    ids = [e.check.id for e in section.entries]
    assert len(ids) == len(set(ids)) and any("larger_region" in i for i in ids)


@pytest.mark.slow
def test_robust_design_in_its_certified_region_has_no_failure_on_the_nonlinear_plant():
    """The certificate's claim, sampled: from start states uniform on the certified region
    (every subsystem part feasible for its robust MPC, within the sampling box) the merged
    robust design on the nonlinear plant keeps feasibility and the constraints (about a
    minute: the rigorous mismatch bound is computed first)."""
    from controllers.mismatch import RegionSpec, mismatch_bound
    from controllers.nonlinear_campaigns import robust_campaign, robust_start_states
    from controllers.tube import robust_design

    design = robust_design(QUAD, mismatch=mismatch_bound(QUAD, RegionSpec(), max_boxes=1000,
                                                         samples=100))
    assert design.verdict == "pass"
    X0 = robust_start_states(design, 30, seed=1)
    ctrl = design.controller(QUAD)
    assert all(r.feasible for r in ctrl.solve_many(X0))
    res = robust_campaign(design, 30, steps=30, seed=1)
    for c in ("initial_feasibility", "recursive_feasibility", "state_constraints",
              "input_constraints"):
        assert res.failures[c] == 0, (c, res.counterexamples[:1])
    with pytest.raises(InvalidInputError):
        robust_start_states(design, 3, region="anywhere")


def test_offset_free_campaign_is_identical_on_a_dask_cluster_and_in_one_process():
    """The stateful lockstep campaign (one observer per trajectory) under the rotor bias."""
    t = builtin_tunings()
    X0 = start_states(start_region(TUNING, "terminal", "textbook"), 8, seed=6)
    spec = merged_campaign_spec(TUNING, "textbook", steps=10, bias=np.full(4, -0.1),
                                check_lyapunov=False,
                                make_controller=partial(merged_offset_free, t["regulator"],
                                                        t["tracking"]))
    local, dist = run_locally_and_on_dask(spec, X0, chunk_size=4)
    assert dist.failures == local.failures and dist.steps == local.steps
    assert dist.worst_margins == local.worst_margins
    assert dist.counterexamples == local.counterexamples
