"""Mismatch bound, constraint-tightening MPC and the robust certificate (issue 15, items 1-2).

Specification:
* the rigorous mismatch bound W over the region R is never exceeded: not at dense samples of
  R, not by the tight-tolerance simulator (solve_ivp, rtol 1e-12), not at states with any
  heading/velocity/position (the coordinates shown not to matter);
* the robust sets satisfy the recursive-feasibility inclusions when re-checked with the
  suite's exact set operations (Minkowski sums and containment), independently of the
  support-function checks of the certificate;
* the certificate passes on the design against the rigorous W, and a planted fault (W shrunk
  below the sampled mismatch) fails with a counterexample trajectory of the nonlinear plant;
* the merged robust controller flies the nonlinear plant from feasible states of the region
  without losing feasibility or leaving the constraints.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from controllers.mismatch import (
    RegionSpec,
    decomposed_model,
    direction_matrix,
    mismatch_bound,
    plant_step,
)
from controllers.quadcopter import SUBSYSTEMS, Quadcopter
from controllers.tube import TighteningMPC, closed_loop_counterexample, robust_design
from mpcverify.mismatch import OperatingRegion, bound_mismatch, invariant_coordinates
from mpcverify.robust import ConstraintTightening, certify_tightening, design_tightening
from mpcverify.system import LinearSystem
from polyset import Polytope

QUAD = Quadcopter()


@pytest.fixture(scope="module")
def bound():
    return mismatch_bound(QUAD, RegionSpec(), max_boxes=1000, samples=100)


@pytest.fixture(scope="module")
def design(bound):
    return robust_design(QUAD, mismatch=bound)


def _region_samples(spec: RegionSpec, k: int, rng, free_scale=5.0):
    """Points of R: every bounded coordinate uniform in its range (corners included), the free
    ones (heading, velocities, positions) at random values."""
    reg = spec.region()
    lo = np.where(np.isfinite(reg.lower), reg.lower, -free_scale)
    hi = np.where(np.isfinite(reg.upper), reg.upper, free_scale)
    Z = lo + rng.random((k, lo.size)) * (hi - lo)
    corners = np.where(rng.random((k // 4, lo.size)) < 0.5, lo, hi)
    return np.vstack([Z, corners])


def test_the_mismatch_does_not_depend_on_heading_velocity_position():
    A, _ = decomposed_model(QUAD)
    from controllers.mismatch import subsystem_field

    S = invariant_coordinates(subsystem_field(QUAD), 12, A, QUAD.p.Ts)
    assert S == (5, 6, 7, 8, 9, 10, 11)
    # with scipy's expm (1 ulp off on the velocity->position entries) the exact check refuses
    Az, _ = QUAD.discretize()
    S_expm = invariant_coordinates(subsystem_field(QUAD), 12, Az, QUAD.p.Ts)
    assert 6 not in S_expm and 9 in S_expm


def test_mismatch_bound_is_never_exceeded_by_the_tight_simulation(bound):
    rng = np.random.default_rng(0)
    A, B = decomposed_model(QUAD)
    step = plant_step(QUAD)
    Z = _region_samples(RegionSpec(), 120, rng)
    W = np.array([step(z) - A @ z[:12] - B @ z[12:] for z in Z])
    scale = np.maximum(np.abs(bound.upper), np.abs(bound.lower))
    assert np.all(W <= bound.upper + 1e-9 * scale + 1e-13), np.max(W - bound.upper)
    assert np.all(W >= bound.lower - 1e-9 * scale - 1e-13), np.max(bound.lower - W)
    # and the bound is not vacuous: where the plant shows a mismatch at all, the sampled
    # extremes reach a good part of the bound (the yaw rows: w = 0 since I_x = I_y)
    seen = (bound.sampled_upper - bound.sampled_lower) > 1e-9
    assert seen.sum() >= 9
    sampled, rigorous = bound.sampled_upper - bound.sampled_lower, bound.upper - bound.lower
    assert np.all(sampled[seen] >= 0.3 * rigorous[seen])


def test_mismatch_bound_against_dense_sampling_of_the_taylor_map(bound):
    """The sampled extremes lie inside the bound, and the bound's remainder is stated."""
    assert np.all(bound.sampled_lower >= bound.lower) and np.all(bound.sampled_upper <= bound.upper)
    assert np.all(bound.remainder > 0) and bound.order == 4
    assert bound.invariant == (5, 6, 7, 8, 9, 10, 11)


def test_generic_engine_on_a_pendulum_against_scipy():
    """θ̈ = −(g/l) sin θ + v against its linearization at θ = 0, h = 0.1 s."""
    from scipy.integrate import solve_ivp
    from scipy.linalg import expm

    z = ca.SX.sym("z", 3)
    field = ca.Function("pend", [z], [ca.vertcat(z[1], -9.81 * ca.sin(z[0]) + z[2])])
    Ac = np.array([[0.0, 1.0], [-9.81, 0.0]])
    M = expm(np.block([[Ac, np.array([[0.0], [1.0]])], [np.zeros((1, 3))]]) * 0.1)
    A, B = M[:2, :2], M[:2, 2:]
    region = OperatingRegion(np.array([-0.5, -1.0, -1.0]), np.array([0.5, 1.0, 1.0]),
                             ("theta", "omega", "v"), ("rad", "rad/s", "rad/s²"))
    res = bound_mismatch(field, A, B, region, 0.1, max_boxes=1500)
    assert res.invariant == ()
    rng = np.random.default_rng(1)
    for zz in region.lower + rng.random((200, 3)) * (region.upper - region.lower):
        sol = solve_ivp(lambda t, y, v=zz[2]: [y[1], -9.81 * np.sin(y[0]) + v], (0, 0.1), zz[:2],
                        rtol=1e-12, atol=1e-14)
        w = sol.y[:, -1] - A @ zz[:2] - B @ zz[2:]
        assert np.all(w <= res.upper + 1e-12) and np.all(w >= res.lower - 1e-12)
    # the cubic term of sin: |w_omega| ≈ h·(g/6)·θ³ = 0.1·1.635·0.125 ≈ 0.02
    assert 0.01 < res.upper[1] < 0.05


def test_unbounded_coordinates_that_matter_are_refused():
    from mpcverify.bounds import BoxError

    z = ca.SX.sym("z", 2)
    field = ca.Function("f", [z], [ca.vertcat(-ca.sin(z[0]) + z[1])])
    region = OperatingRegion(np.array([-np.inf, -1.0]), np.array([np.inf, 1.0]), ("x", "v"), ("", ""))
    with pytest.raises(BoxError, match="x"):
        bound_mismatch(field, np.eye(1), np.ones((1, 1)), region, 0.1)


# ---------------------------------------------------------------------------- the robust sets
def _double_integrator(W_half=0.02):
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.5], [1.0]])
    sysd = LinearSystem(A, B, Polytope.from_box([-5, -2], [5, 2]), Polytope.from_box([-1], [1]))
    return sysd, Polytope.from_box([-W_half, -W_half], [W_half, W_half])


def test_tightening_on_a_double_integrator_passes_and_is_exact():
    sysd, W = _double_integrator()
    d = design_tightening(sysd, W, np.eye(2), np.eye(1), 8)
    checks = certify_tightening(d)
    assert all(c.verdict == "pass" for c in checks), [c.describe() for c in checks]
    _exact_recheck(d)


def _exact_recheck(d: ConstraintTightening):
    """The inclusions of the module docstring with Minkowski sums and set containment."""
    A_K = d.A_K
    Ak = np.eye(d.system.n)
    for k in range(d.N):
        assert d.X_k[k].contains(d.X_k[k + 1] + d.W.affine_map(Ak))
        assert d.U_k[k].contains(d.U_k[k + 1] + d.W.affine_map(-d.K @ Ak))
        Ak = A_K @ Ak
    assert d.X_f.contains(d.X_f.affine_map(A_K) + d.W.affine_map(Ak))
    assert d.X_k[-1].contains(d.X_f)
    assert d.U_k[-1].contains(d.X_f.affine_map(-d.K))


def test_a_planted_wrong_tightening_is_caught_with_a_counterexample():
    from dataclasses import replace

    sysd, W = _double_integrator()
    d = design_tightening(sysd, W, np.eye(2), np.eye(1), 8)
    untightened = replace(d, X_k=tuple(sysd.X for _ in d.X_k))   # forget the tightening
    bad = {c.id: c for c in certify_tightening(untightened)}
    c = bad["tightening.state_sets"]
    assert c.verdict == "fail" and not sysd.X.contains(c.counterexample["image"])


def test_robust_sets_of_the_quadcopter_recheck_exactly(design):
    for s in SUBSYSTEMS:
        _exact_recheck(design.designs[s.name])


def test_robust_certificate_passes_and_closes_the_argument(design):
    assert design.verdict == "pass", [c.describe() for c in design.checks if c.verdict != "pass"]
    ids = {c.id for c in design.checks}
    assert {"mismatch.covered", "tightening.terminal_rpi", "region.closure", "region.rotors"} <= ids


def test_a_region_the_controllers_do_not_guarantee_fails_the_closure(bound, design):
    """A yaw-rate bound that the yaw design does not enforce: the argument does not close."""
    from mpcverify.robust import check_region_closure

    spec = RegionSpec()
    reg = spec.region()
    guaranteed = {f"X_{s.name}": (design.designs[s.name].system.X, list(s.states))
                  for s in SUBSYSTEMS if s.name != "yaw"}
    c = check_region_closure(reg.lower, reg.upper, reg.names, guaranteed, free=bound.invariant)
    assert c.verdict == "fail" and c.counterexample["guaranteed_by"] == "nothing"


def test_planted_fault_fails_with_a_nonlinear_counterexample_trajectory(bound):
    faulty = robust_design(QUAD, mismatch=bound, W_scale=0.5)
    assert faulty.verdict == "fail"
    fails = [c for c in faulty.checks if c.verdict == "fail"]
    assert fails and all(c.id == "mismatch.covered" for c in fails)
    A, B = decomposed_model(QUAD)
    for c in fails:
        cex = c.counterexample
        z = np.asarray(cex["point"], float)
        assert RegionSpec().region().contains(z, tol=1e-12)
        x0, x1 = (np.asarray(v, float) for v in cex["trajectory"])
        u = QUAD.p.hover_input + direction_matrix() @ z[12:]
        x1_replay = QUAD.step(x0, u, rtol=1e-12, atol=1e-14)   # replay in the user's units
        np.testing.assert_allclose(x1_replay, x1, atol=1e-12)
        s = next(s for s in SUBSYSTEMS if s.name == c.subsystem)
        w = (x1_replay - A @ x0 - B @ z[12:])[list(s.states)]
        assert not faulty.W[s.name].contains(w)


def test_tightening_mpc_matches_its_prediction_and_constraints(design):
    ctrl = TighteningMPC(design.designs["x"], output=3)
    d = design.designs["x"]
    res = ctrl.solve(np.array([0.02, 0.005, 0.05, 0.3]))
    assert res.feasible
    for k in range(d.N):
        assert d.X_k[k].contains(res.x_pred[k]) and d.U_k[k].contains(res.u_pred[k])
    assert d.X_f.contains(res.x_pred[-1])
    shifted = ctrl.solve(np.array([0.02, 0.005, 0.05, 0.3 + 3.0]), reference=3.0)
    np.testing.assert_allclose(shifted.u, res.u, atol=1e-9)


def test_merged_robust_design_flies_the_nonlinear_plant(design):
    """Closed loop on the nonlinear plant (solve_ivp) from feasible states of the region."""
    ctrl = design.controller(QUAD)
    rng = np.random.default_rng(3)
    flown = 0
    for _ in range(40):
        x = np.zeros(12)
        for s in SUBSYSTEMS:
            spread = {0: 0.05, 1: 0.05, 2: 0.1, 3: 0.01, 4: 0.01}
            x[list(s.states)] = rng.uniform(-1, 1, len(s.states)) * np.array(
                [spread.get(i, 0.3) for i in s.states])
        if not ctrl.solve(x).feasible:
            continue
        flown += 1
        for _ in range(25):
            r = ctrl.solve(x)
            assert r.feasible, f"lost feasibility at {x}"
            for s in SUBSYSTEMS:
                assert design.designs[s.name].system.X.contains(x[list(s.states)])
                assert design.designs[s.name].system.U.contains(r.info["v"][s.name])
            x = QUAD.step(x, r.u)
        if flown >= 6:
            break
    assert flown >= 6


@pytest.mark.slow
def test_planted_fault_has_a_closed_loop_counterexample_on_the_nonlinear_plant(bound):
    """Designed against W/5, the merged robust design leaves its constraints on the plant."""
    faulty = robust_design(QUAD, mismatch=bound, W_scale=0.2)
    assert faulty.verdict == "fail"
    x0 = np.zeros(12)
    x0[[9, 10, 11]] = [2.9, 2.9, 2.0]
    x0[5] = np.pi / 4
    rng = np.random.default_rng(0)
    starts = [x0] + [np.r_[rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.02, 0.02, 2), rng.uniform(-0.8, 0.8),
                           rng.uniform(-0.3, 0.3, 3), rng.uniform(-3, 3, 3)] for _ in range(20)]
    cex = closed_loop_counterexample(faulty, QUAD, starts, steps=40)
    assert cex is not None and "outside X" in cex["failure"]
    x = cex["initial_state"]
    for u in cex["rotor_commands"]:   # replay the trajectory in the user's units
        x = QUAD.step(x, u, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(x, cex["states"][-1], atol=1e-9)
    s = next(s for s in SUBSYSTEMS if cex["failure"].endswith(s.name))
    assert not faulty.designs[s.name].system.X.contains(x[list(s.states)])
    # the same search finds nothing against the rigorous W (a campaign, not a proof)
    sound = robust_design(QUAD, mismatch=bound)
    assert closed_loop_counterexample(sound, QUAD, starts, steps=40) is None


def test_solve_many_equals_solve_row_by_row(design):
    ctrl = design.controller(QUAD)
    rng = np.random.default_rng(7)
    X = np.zeros((12, 12))
    X[:, :5] = rng.uniform(-1, 1, (12, 5)) * np.array([0.05, 0.05, 0.1, 0.01, 0.01])
    X[:, 9:] = rng.uniform(-1.5, 1.5, (12, 3))
    X[0, 4] = 0.05   # outside X: infeasible in both
    many = ctrl.solve_many(X)
    for x, r in zip(X, many):
        one = ctrl.solve(x)
        assert one.feasible == r.feasible
        if one.feasible:
            np.testing.assert_allclose(one.u, r.u, atol=1e-12)
    assert not many[0].feasible


def test_solve_many_with_a_reference_equals_solve_shifted(design):
    """The batched robust MPC tracks a set point by the same shift as ``solve``."""
    ctrl = TighteningMPC(design.designs["x"], output=3)
    rng = np.random.default_rng(11)
    X = rng.uniform(-1, 1, (10, 4)) * np.array([0.05, 0.01, 0.2, 0.5]) + np.array([0, 0, 0, 1.5])
    for x, r in zip(X, ctrl.solve_many(X, reference=1.5)):
        one = ctrl.solve(x, reference=1.5)
        assert one.feasible == r.feasible
        if one.feasible:
            np.testing.assert_allclose(r.u, one.u, atol=1e-12)
            assert r.value == pytest.approx(one.value, rel=1e-9, abs=1e-14)


def test_robust_campaign_is_identical_on_a_dask_cluster_and_in_one_process(design):
    """Both regions of the report's robust campaigns: the same counts, margins and
    counterexamples from a dask LocalCluster as from one process (same chunks)."""
    from dask.distributed import Client, LocalCluster

    from controllers.nonlinear_campaigns import robust_campaign

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        for region in ("certified", "larger"):
            local = robust_campaign(design, 10, region=region, steps=8, seed=2, chunk_size=5)
            dist = robust_campaign(design, 10, region=region, steps=8, seed=2, chunk_size=5,
                                   scheduler=client)
            assert dist.failures == local.failures
            assert dist.worst_margins == local.worst_margins
            assert dist.counterexamples == local.counterexamples
            if region == "larger":   # the larger region does reach failures to compare
                assert sum(local.failures.values()) > 0


def test_report_section_shows_both_regions_the_nominal_counterexample_and_the_price():
    """The robust-design section (quick, 12 start states per region): a campaign from the
    certified region without a failure of what the certificate claims, one from the larger
    region labelled as such, the nominal merged design's counterexample as a replayable
    record that names the failing subsystem and the constraint at its limit, and the price
    side by side (reach, feasible share of the same box, settling)."""
    from reports.analysis import run_analysis
    from reports.config import load_config
    from reports.sections.quad_robust import CERTIFIED_CRITERIA

    res = run_analysis(load_config(), quick=True, sections=["nonlinear_campaigns", "robust_design"],
                       samples=12, log=lambda m: None)
    sec = res.section("robust_design")
    cert, larger = sec.campaigns["certified"], sec.campaigns["larger"]
    assert cert.trajectories == larger.trajectories == 12
    assert cert.settings["start_region"] == "certified" and larger.settings["start_region"] == "larger"
    assert all(cert.failures[c] == 0 for c in CERTIFIED_CRITERIA)
    cases = {e.case for e in sec.entries if e.assumption.startswith("robust_campaign.")}
    assert cases == {None, "larger_region"}
    f = sec.nominal_failure
    assert f is not None and f["step"] >= 1 and len(f["initial_state"]) == 12
    assert f["infeasible_subsystems"] or f["failure"].startswith("the state")
    c = f["closest_constraint"]
    assert c["state"] in ("α", "β") and c["unit"] == "rad" and abs(c["limit"]) == 0.035
    # replay: the merged regulators from the recorded start state fail at the recorded step
    from controllers.quadcopter import Quadcopter
    from controllers.simulation import MergedController, regulator_controllers
    from reports.quadcopter_config import builtin_tunings
    from reports.sections.quad_robust import _fly

    quad = Quadcopter()
    ctrl = MergedController(quad, regulator_controllers(quad, "textbook", builtin_tunings()["regulator"]))
    traj, lost = _fly(ctrl, quad, f["initial_state"], f["step"] + 1)
    assert lost == f["step"] or abs(traj[f["step"], [3, 4]]).max() > 0.035
    for p in sec.price:
        assert p["reach_robust"] > 0 and p["reach_nominal"] > 0
        assert 0 <= p["feasible_robust"] <= p["candidates"] and p["feasible_nominal"] <= p["candidates"]
    data = sec.data()
    assert set(data["campaigns"]) == {"certified", "larger"} and data["nominal_counterexample"] == f
