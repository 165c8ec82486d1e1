"""The quadcopter and its MPC family against the reference model facts and a cvxpy oracle."""

import numpy as np
import pytest

from controllers import LinearMPC, OffsetFreeMPC, Quadcopter
from controllers.simulation import fly_merged, tracking_controllers
from reports.quadcopter_config import builtin_tunings

TUNINGS = builtin_tunings()  # the built-in TOML is the one source of truth
REGULATOR_TUNING, TRACKING_TUNING = TUNINGS["regulator"], TUNINGS["tracking"]

QUAD = Quadcopter()
SUBS = QUAD.subsystems()
g = 9.81


def test_linearization_matches_the_reference_matrices():
    Ac, Bc = QUAD.linearize()
    idx = [1, 4, 6, 9]
    assert np.allclose(Ac[np.ix_(idx, idx)], [[0, 0, 0, 0], [1, 0, 0, 0], [0, g, 0, 0], [0, 0, 1, 0]])
    assert np.allclose((Bc @ [-1, 0, 1, 0])[idx], [1.12, 0, 0, 0])
    idy = [0, 3, 7, 10]
    assert np.isclose(Ac[7, 3], -g) and np.allclose((Bc @ [0, 1, 0, -1])[idy], [1.12, 0, 0, 0])
    assert np.allclose((Bc @ [1, 1, 1, 1])[[8, 11]], [14, 0])
    assert np.allclose((Bc @ [-1, 1, -1, 1])[[2, 5]], [-44 / 15, 0])


def test_decomposition_checks():
    c = {k.id + k.subsystem: k for k in QUAD.check_decomposition()}
    assert c["decomposition.block_decoupledquadcopter"].verdict == "pass"
    assert c["decomposition.trim_independentquadcopter"].verdict == "pass"
    assert all(c[f"decomposition.controllable{s}"].verdict == "pass" for s in "x y z yaw".split())
    rot = c["decomposition.rotor_limitsquadcopter"]
    # 0.700714 + 0.3 + 0.3 + 0.2 = 1.500714 > 1.5 on rotor 1
    assert rot.verdict == "fail" and np.isclose(rot.margin, 1.5 - (QUAD.p.hover_input + 0.8))
    u = np.asarray(rot.counterexample["u"])
    assert np.max(u) > 1.5


def test_trim_is_an_equilibrium():
    x, u = QUAD.trim((1, 2, 3), 0.3)
    assert np.allclose(QUAD.f(x, u), 0, atol=1e-12)


@pytest.mark.parametrize("name", ["x", "z"])
def test_qp_agrees_with_a_cvxpy_oracle(name):
    import cvxpy as cp

    from controllers.oracle import cvxpy_regulator

    Q, R, N = REGULATOR_TUNING[name]
    s = SUBS[name]
    mpc = LinearMPC(s, Q, R, N, terminal_cost="textbook")
    rng = np.random.default_rng(1)
    lo, hi = mpc.Xf.bounding_box()
    agree = 0
    starts = np.vstack([mpc.Xf.sample(10, 2) * 1.5, rng.uniform(3 * lo, 3 * hi, size=(15, s.n))])
    for x0 in starts:
        res = mpc.solve(x0)
        prob, x0_param, u = cvxpy_regulator(mpc)
        x0_param.value = x0
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        oracle_feasible = prob.status == cp.OPTIMAL
        assert res.feasible == oracle_feasible
        if res.feasible:
            agree += 1
            assert np.max(np.abs(res.u_pred - u.value)) < 1e-6
            assert abs(res.value - prob.value) <= 1e-6 * max(1, abs(prob.value))
    assert agree > 0


@pytest.mark.parametrize("name", ["x", "y", "z", "yaw"])
def test_seed_regulators_are_feasible_from_the_task_start_states(name):
    Q, R, N = REGULATOR_TUNING[name]
    s = SUBS[name]
    for variant in ("seed", "textbook"):
        mpc = LinearMPC(s, Q, R, N, terminal_cost=variant)
        x = np.zeros(s.n)
        x[-1] = np.pi / 4 if name == "yaw" else 2.0
        for _ in range(75):
            r = mpc.solve(x)
            assert r.feasible
            x = s.A @ x + s.B @ r.u
        assert abs(x[-1]) < 0.05 * (np.pi / 4 if name == "yaw" else 2.0)


def test_offset_free_observer_has_the_requested_poles_and_the_seed_gain():
    of = OffsetFreeMPC(SUBS["z"], *TRACKING_TUNING["z"], output=1)
    assert np.allclose(of.observer_eigenvalues, [0.1, 0.2, 0.3])
    assert np.allclose(of.L.ravel(), [-8.29, -2.4, -0.9], atol=0.01)  # seed, Sec. 5.1


def test_offset_free_removes_a_constant_bias_on_a_step():
    of = OffsetFreeMPC(SUBS["z"], *TRACKING_TUNING["z"], output=1)
    ctrl = tracking_controllers(QUAD, TRACKING_TUNING)
    log = fly_merged(QUAD, ctrl, Tf=16.0, bias=np.full(4, -0.1), offset_free=of,
                     reference=lambda t: np.array([0.0, 0.0, 1.0, 0.0]))
    assert not np.any(~log.feasible)
    assert abs(log.x[-1, 11] - 1.0) < 1e-3
    plain = fly_merged(QUAD, ctrl, Tf=16.0, bias=np.full(4, -0.1),
                       reference=lambda t: np.array([0.0, 0.0, 1.0, 0.0]))
    assert abs(plain.x[-1, 11] - 1.0) > 1e-2  # without the observer an offset remains


def test_merged_tracking_flies_the_start_of_the_path():
    log = fly_merged(QUAD, tracking_controllers(QUAD, TRACKING_TUNING), Tf=6.0)
    m = log.metrics(QUAD)
    assert m["infeasible_steps"] == 0 and m["angle_limit_violations"] == 0


def test_nmpc_solves_and_reports_its_status():
    from controllers.nmpc import NonlinearMPC

    nm = NonlinearMPC(QUAD, N=10)
    r = nm.solve(np.zeros(12), [0.0, 1.0, 0.1, 0.0])
    assert r.feasible and r.status == "Solve_Succeeded"
    assert np.all(r.u >= 0) and np.all(r.u <= 1.5) and r.x_pred.shape == (11, 12)


@pytest.mark.parametrize("name,ref", [("x", -2.0), ("y", -2.0), ("z", -2.0), ("yaw", np.pi / 4)])
def test_tracking_with_table2_tunings_reaches_the_reference(name, ref):
    from controllers import SUBSYSTEMS, TrackingMPC

    sub = next(s for s in SUBSYSTEMS if s.name == name)
    s = SUBS[name]
    mpc = TrackingMPC(s, *TRACKING_TUNING[name], output=sub.output)
    x = np.zeros(s.n)
    for _ in range(60):  # 12 s
        r = mpc.solve(x, ref)
        assert r.feasible and r.info["target_exact"]
        assert s.U.contains(r.u) and s.X.contains(x)
        x = s.A @ x + s.B @ r.u
    assert abs(x[sub.output] - ref) < 0.02 * abs(ref)


def test_unreachable_reference_falls_back_to_the_closest_admissible_target():
    from controllers import steady_state_target
    from mpcverify import LinearSystem
    from polyset import Polytope

    # x+ = 0.5 x + u with |u| <= 1: steady states x = 2u, so |x_s| <= 2 only
    s = LinearSystem(np.array([[0.5]]), np.array([[1.0]]), Polytope.from_box([-10], [10]),
                     Polytope.from_box([-1], [1]))
    xs, us, exact = steady_state_target(s, [[1.0]], [5.0])
    assert not exact and np.isclose(xs[0], 2.0, atol=1e-6) and np.isclose(us[0], 1.0, atol=1e-6)
    xs, us, exact = steady_state_target(s, [[1.0]], [1.0])
    assert exact and np.isclose(xs[0], 1.0) and np.isclose(us[0], 0.5)


def test_seed_tasks_settling_times_and_constraints():
    """The seed asks for settling in about 8 s. Tracking (Table 2) and the textbook regulators
    meet it with every problem feasible and X, U respected; the regulators as the seed states
    them (terminal cost Q) are slower, and in x and y they miss it."""
    from controllers.simulation import regulation_steps, tracking_steps

    refs = {"x": -2.0, "y": -2.0, "z": -2.0, "yaw": np.pi / 4}
    for runs in (tracking_steps(QUAD, TRACKING_TUNING, refs),
                 regulation_steps(QUAD, "textbook", REGULATOR_TUNING)):
        for name, run in runs.items():
            assert run["feasible"] and run["in_X"] and run["in_U"], name
            assert run["settling_time_s"] <= 8.0, (name, run["settling_time_s"])
            assert run["final_error"] < 0.01  # 0.5% of the 2 m (or 45°) step after 15 s
    seed = regulation_steps(QUAD, "seed", REGULATOR_TUNING)
    textbook = regulation_steps(QUAD, "textbook", REGULATOR_TUNING)
    for name in ("x", "y"):
        assert seed[name]["settling_time_s"] > 8.0
    for name in seed:
        assert seed[name]["settling_time_s"] > textbook[name]["settling_time_s"]


def test_state_outside_X_is_reported_not_solved():
    """A start state that already violates X (pitch 0.05 > 0.035 rad) is infeasible before
    any QP is solved; well inside, the problem is solved."""
    Q, R, N = REGULATOR_TUNING["x"]
    mpc = LinearMPC(SUBS["x"], Q, R, N)
    x = np.zeros(4)
    x[1] = 0.05
    r = mpc.solve(x)
    assert not r.feasible and r.u is None and r.status == "infeasible_initial_state"
    x[1] = 0.02
    assert mpc.solve(x).feasible


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_state_is_a_typed_error_never_an_input(bad):
    """A NaN/Inf state raises InvalidInputError naming the entry; a wrong length raises
    DimensionError. Underneath, the QP layer itself never verifies a NaN answer."""
    from mpcverify.errors import DimensionError
    from polyset.errors import InvalidInputError

    Q, R, N = REGULATOR_TUNING["x"]
    mpc = LinearMPC(SUBS["x"], Q, R, N)
    x = np.zeros(4)
    x[2] = bad
    with pytest.raises(InvalidInputError, match=r"non-finite entries at \[2\]"):
        mpc.solve(x)
    with pytest.raises(DimensionError, match="3 entries"):
        mpc.solve(np.zeros(3))
    with np.errstate(invalid="ignore"):
        U, _, status, _ = mpc._qp.solve(x, mpc.F @ np.zeros(4))
    assert U is None and status != "optimal"


@pytest.mark.parametrize("reference", [None, "target"])
def test_solve_many_gives_what_solve_gives_row_by_row(reference):
    """The batched call is the same controller: the same statuses (feasible, infeasible
    start, infeasible problem), inputs, values and predictions as one call per state."""
    Q, R, N = REGULATOR_TUNING["x"]
    mpc = LinearMPC(SUBS["x"], Q, R, N)
    X0 = mpc.Xf.sample(300, 3) * 1.3
    X0[0, 1] = 0.05  # outside X: infeasible before any QP
    ref = None
    if reference == "target":
        ref = (np.array([0.0, 0.0, 0.0, -0.5]), np.zeros(1))
    many = mpc.solve_many(X0, ref)
    statuses = set()
    for x, rb in zip(X0, many):
        r1 = mpc.solve(x, ref)
        statuses.add(r1.status)
        assert (r1.feasible, r1.status) == (rb.feasible, rb.status)
        if r1.feasible:
            assert np.allclose(rb.u, r1.u, rtol=0, atol=1e-10)
            assert rb.value == pytest.approx(r1.value, rel=1e-10, abs=1e-12)
            assert np.allclose(rb.x_pred, r1.x_pred, atol=1e-10)
        else:
            assert rb.u is None
    assert {"optimal", "infeasible_initial_state", "infeasible"} <= statuses
    with pytest.raises(ValueError):
        mpc.solve_many(np.zeros((3, 2)))


def test_batched_qp_answers_inactive_rows_without_the_solver_and_active_rows_with_it(monkeypatch):
    """``CondensedQP.solve_many`` answers a row whose unconstrained minimizer is feasible by
    that point (the optimum of a strictly convex QP) and sends every other row to DAQP: deep
    inside the terminal set no DAQP call is made, near the constraints some are, and both
    give what one DAQP solve per row gives."""
    from controllers.qp import CondensedQP

    Q, R, N = REGULATOR_TUNING["x"]
    mpc = LinearMPC(SUBS["x"], Q, R, N)
    calls = []
    daqp = CondensedQP._daqp
    monkeypatch.setattr(CondensedQP, "_daqp", lambda self, f, up: calls.append(1) or daqp(self, f, up))
    for X0, expect_calls in ((mpc.Xf.sample(80, 5) * 0.5, False), (mpc.Xf.sample(80, 6) * 1.4, True)):
        calls.clear()
        many = mpc.solve_many(X0)
        assert bool(calls) == expect_calls and len(calls) < len(X0)
        for x, rb in zip(X0, many):
            r1 = mpc.solve(x)
            assert (r1.feasible, r1.status) == (rb.feasible, rb.status)
            if r1.feasible:
                assert np.allclose(rb.u_pred, r1.u_pred, rtol=0, atol=1e-10)
                assert rb.value == pytest.approx(r1.value, rel=1e-10, abs=1e-12)
    # per-row offsets: the QP's own offsets on every row give the same answers; a wrong
    # shape is a typed error
    from mpcverify.errors import DimensionError
    from mpcverify.sets import horizon_constraints

    G, E, w = horizon_constraints(SUBS["x"], mpc.Xf, N)
    qp, X0 = CondensedQP(mpc.H, G, w, E), mpc.Xf.sample(20, 7) * 1.2
    F = np.einsum("ij,kj->ki", mpc.F, X0)
    own = qp.solve_many(X0, F)
    again = qp.solve_many(X0, F, offsets=np.tile(w, (len(X0), 1)))
    assert own[2] == again[2] and np.allclose(own[0], again[0], atol=1e-12, equal_nan=True)
    with pytest.raises(DimensionError):
        qp.solve_many(X0, F, offsets=np.zeros((len(X0), len(w) + 1)))


def test_target_workspace_reused_across_references_and_disturbances_gives_fresh_targets():
    """One ``SteadyStateTarget`` per design (a DAQP workspace warm-started from the previous
    target) gives, for a sequence of references and disturbances that switches between exact,
    closest-admissible and no target, what a problem set up afresh each time gives."""
    from controllers.mpc import NoAdmissibleTarget, SteadyStateTarget, TrackingMPC, steady_state_target
    from mpcverify import LinearSystem
    from polyset import Polytope

    # x+ = 0.5 x + (u + d), |u| <= 1: steady states x = 2 (u + d); |x| <= 10
    scalar = LinearSystem(np.array([[0.5]]), np.array([[1.0]]), Polytope.from_box([-10], [10]),
                          Polytope.from_box([-1], [1]))
    z = TrackingMPC(SUBS["z"], *TRACKING_TUNING["z"], output=1)  # d beyond U: no target
    rng = np.random.default_rng(4)
    for system, C, target, d_max in ((scalar, [[1.0]], SteadyStateTarget(scalar, [[1.0]]), 0.5),
                                     (SUBS["z"], z.C, lambda r, d: z.target(r[0], d), 1.0)):
        kinds = []
        for r, d in zip(rng.uniform(-4, 4, 40), rng.uniform(-d_max, d_max, 40)):
            try:
                fresh = steady_state_target(system, C, [r], [d])
            except NoAdmissibleTarget:
                with pytest.raises(NoAdmissibleTarget):
                    target([r], [d])
                kinds.append("none")
                continue
            xs, us, exact = target([r], [d])
            kinds.append(exact)
            assert exact == fresh[2]
            assert np.allclose(xs, fresh[0], atol=1e-7) and np.allclose(us, fresh[1], atol=1e-7)
        assert len(set(kinds)) >= 2  # the sequence does switch kinds (warm start tested)
    with pytest.raises(ValueError):
        SteadyStateTarget(SUBS["z"], [[1.0, 0.0, 0.0]])


def test_tracking_solve_many_gives_what_solve_gives():
    """The tracking controller's batch: one target for the reference, then the same problems
    as one call per state (so a tracking campaign runs in lockstep with the same findings)."""
    from controllers.mpc import TrackingMPC

    ctrl = TrackingMPC(SUBS["z"], *TRACKING_TUNING["z"], output=1)
    X0 = ctrl.mpc.Xf.sample(60, 1) * 3.0
    many = ctrl.solve_many(X0, -2.0)
    assert any(r.feasible for r in many) and not all(r.feasible for r in many)
    for x, rb in zip(X0, many):
        r1 = ctrl.solve(x, -2.0)
        assert (r1.feasible, r1.status) == (rb.feasible, rb.status)
        if r1.feasible:
            assert np.allclose(rb.u, r1.u, atol=1e-10)
            assert rb.value == pytest.approx(r1.value, rel=1e-10, abs=1e-12)
            assert np.allclose(rb.info["x_s"], r1.info["x_s"])
    U = np.array([r.u for r in many if r.feasible])
    X = X0[[r.feasible for r in many]]
    xs, us, _ = ctrl.target(-2.0)
    batch = ctrl.stage_cost_many(X, U, (xs, us))
    assert np.allclose(batch, [ctrl.stage_cost(x, u, (xs, us)) for x, u in zip(X, U)])


def test_which_controllers_offer_the_batch_protocol():
    """Stateless controllers are BatchControllers; the offset-free one keeps an observer
    state per trajectory, so campaigns call it one state at a time (it has ``reset``)."""
    from controllers.mpc import TrackingMPC
    from mpcverify import BatchController, Controller

    Q, R, N = REGULATOR_TUNING["x"]
    assert isinstance(LinearMPC(SUBS["x"], Q, R, N), BatchController)
    assert isinstance(TrackingMPC(SUBS["z"], *TRACKING_TUNING["z"], output=1), BatchController)
    ofs = OffsetFreeMPC(SUBS["z"], *TRACKING_TUNING["z"], output=1)
    assert isinstance(ofs, Controller) and not isinstance(ofs, BatchController)
    assert hasattr(ofs, "reset")
