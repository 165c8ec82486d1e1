"""The nonlinear MPC and its certified Chen–Allgöwer terminal ingredients, as specifications.

The certificate is judged against the model itself: its rigorous bound is never below what
dense sampling of Ω_α finds, and planted faults (α doubled, P halved) are caught with states
that violate the condition when replayed on the nonlinear RK4 model.
"""

import numpy as np
import pytest

from controllers.nmpc import (
    NonlinearMPC,
    StateConstraints,
    nmpc_campaign_spec,
    nmpc_start_states,
    rk4_model,
    terminal_design,
)
from controllers.quadcopter import Quadcopter, mpc_reference
from mpcverify.campaign import run_campaign
from mpcverify.nonlinear_terminal import (
    DecreaseBound,
    check_nonlinear_terminal,
    replay_terminal_counterexample,
    sampled_decrease,
)

QUAD = Quadcopter()
MODEL = rk4_model(QUAD)


@pytest.fixture(scope="module")
def design():
    # one Lyapunov margin and a short bisection keep this under a minute; the default design
    # also searches the margin (examples/nmpc_terminal.py)
    xs, us = QUAD.trim()
    from mpcverify.lqr import lqr
    from mpcverify.nonlinear_terminal import linearize

    A, B = linearize(MODEL, xs, us)
    K, _ = lqr(A, B, np.diag([0, 0, 0, 0, 0, 1, 0, 0, 0, 100, 100, 10000.0]), 3 * np.eye(4))
    rho = max(abs(np.linalg.eigvals(A - B @ K)))
    return terminal_design(QUAD, epsilon=0.9 * (1 - rho ** 2), bisection_steps=3)


def by_id(checks):
    return {c.id: c for c in checks}


def test_nmpc_matches_a_tight_ipopt_reference():
    ours = NonlinearMPC(QUAD, N=20)
    ref = NonlinearMPC(QUAD, N=20, solver="ipopt")
    x = np.zeros(12)
    for k in range(6):
        r = mpc_reference(0.2 * k)
        a, b = ours.solve(x, r), ref.solve(x, r)
        assert a.feasible and b.feasible and a.status == "Solve_Succeeded"
        assert np.max(np.abs(a.u - b.u)) < 1e-5
        assert abs(a.value - b.value) <= 1e-6 * max(1.0, abs(b.value))
        x = QUAD.step(x, a.u)


def test_the_compiled_solver_gives_the_uncompiled_answers_and_leaves_no_files(tmp_path, monkeypatch):
    import shutil

    from controllers import nmpc

    if shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr(nmpc, "_COMPILED", {})
    monkeypatch.setattr(nmpc, "_COMPILER_BROKEN", [])
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    fast = NonlinearMPC(QUAD, N=6, compiled=True)
    assert fast.compiled and fast.solver_label == "fatrop (compiled)"
    plain = NonlinearMPC(QUAD, N=6)
    assert not plain.compiled
    x = np.zeros(12)
    for k in range(4):
        r = mpc_reference(0.2 * k)
        a, b = fast.solve(x, r), plain.solve(x, r)
        assert a.feasible and b.feasible
        assert np.max(np.abs(a.u - b.u)) < 1e-9 and abs(a.value - b.value) <= 1e-9 * abs(b.value)
        x = QUAD.step(x, a.u)
    monkeypatch.setattr(nmpc, "_COMPILED", {})   # another process: loads the build, no compile
    again = NonlinearMPC(QUAD, N=6, compiled=True)
    fast.reset()   # both cold
    assert again.compiled and np.array_equal(again.solve(np.zeros(12)).u, fast.solve(np.zeros(12)).u)
    assert list(work.iterdir()) == []    # CasADi's generated source went to the cache


def test_without_a_working_compiler_the_nmpc_runs_uncompiled(tmp_path, monkeypatch):
    from controllers import nmpc

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setattr(nmpc, "_COMPILED", {})
    monkeypatch.setattr(nmpc, "_COMPILER_BROKEN", [])
    nm = NonlinearMPC(QUAD, N=4, compiled=True)
    assert not nm.compiled and nm.solver_label == "fatrop"
    assert nm.solve(np.zeros(12), [0.1, 0, 0, 0]).feasible


def test_a_solver_failure_is_never_reported_as_infeasible():
    nm = NonlinearMPC(QUAD, N=20, max_iter=1, fallback=False)
    res = nm.solve(np.r_[np.zeros(9), 0.5, -0.5, 0.3], [0, 0, 0, 0])
    assert not res.feasible and res.solver_failure and res.u is None
    spec = nmpc_campaign_spec(QUAD, steps=2)
    spec.make_controller = lambda: NonlinearMPC(QUAD, N=20, max_iter=1, fallback=False)
    camp = run_campaign(spec, nmpc_start_states(2, seed=3))
    checks = by_id(camp.checks())
    assert checks["campaign.solver_failure"].verdict == "inconclusive"
    assert camp.failures["initial_feasibility"] == 0 and camp.failures["recursive_feasibility"] == 0


def test_an_answer_that_does_not_verify_goes_to_the_fallback_and_never_to_infeasible():
    x = np.r_[np.zeros(9), 0.3, -0.2, 0.1]
    for fallback in (True, False):
        nm = NonlinearMPC(QUAD, N=10, fallback=fallback)
        real = nm._verify
        calls = []

        def first_fails(x0, U, xs, calls=calls, real=real):
            found, X = real(x0, U, xs)
            calls.append(1)
            if len(calls) == 1:   # the first answer (FATROP's) "misses" a bound on the model
                found = {**found, "violations": ["planted: terminal constraint violated"]}
            return found, X

        nm._verify = first_fails
        res = nm.solve(x)
        if fallback:
            assert res.feasible and res.info["solver"].startswith(
                "ipopt (fallback after fatrop: verification_failed)")
        else:
            assert not res.feasible and res.solver_failure and res.status == "verification_failed"


def test_state_constraints_are_kept_along_the_prediction():
    sc = StateConstraints.box({3: (-0.05, 0.05), 4: (-0.05, 0.05)})
    nm = NonlinearMPC(QUAD, N=20, state_constraints=sc)
    res = nm.solve(np.zeros(12), [1.0, 1.0, 0.0, 0.0])
    assert res.feasible
    assert np.all(np.abs(res.x_pred[1:, 3:5]) <= 0.05 + 1e-6)
    free = NonlinearMPC(QUAD, N=20).solve(np.zeros(12), [1.0, 1.0, 0.0, 0.0])
    assert np.max(np.abs(free.x_pred[:, 3:5])) > 0.05   # the rows are active, not decorative


def test_certified_region_passes_and_its_bound_is_never_below_dense_sampling(design):
    ing, cons = design
    assert ing.alpha > 0 and ing.details["alpha_constraints"] >= ing.alpha
    checks = by_id(check_nonlinear_terminal(MODEL, ing, cons, samples=4000))
    assert checks["terminal.input_admissible"].verdict == "pass"
    dec = checks["terminal.lyapunov_decrease"]
    assert dec.verdict == "pass" and dec.details["sampled_max"] <= -dec.margin
    bound = DecreaseBound(MODEL, ing)
    for factor in (0.5, 1.0, 2.0, 8.0):   # certified or not, the bound is an upper bound
        a = factor * ing.alpha
        samp = sampled_decrease(MODEL, ing, a, samples=20000, local_starts=2, seed=int(factor * 10))
        assert samp["max_ratio"] <= bound.upper(a)["upper"]
    # inputs of dense samples of Ω_α stay inside the exact input margin
    from mpcverify.nonlinear_terminal import _sample_ellipsoid

    Z = _sample_ellipsoid(ing, ing.alpha, 20000, 7)
    U = ing.control(ing.x_s + Z)
    slack = np.minimum(U - cons.u_min, cons.u_max - U).min()
    assert slack >= checks["terminal.input_admissible"].margin - 1e-12


def test_planted_fault_alpha_doubled_is_not_certified(design):
    ing, cons = design
    dec = by_id(check_nonlinear_terminal(MODEL, ing.with_changes(alpha=2 * ing.alpha), cons,
                                         samples=4000))["terminal.lyapunov_decrease"]
    assert dec.verdict != "pass"
    if dec.verdict == "inconclusive":   # the bound is conservative: no state violates it
        assert "not tight" in dec.details["reason"] and dec.details["sampled_max"] <= 0


def test_planted_fault_alpha_doubled_beyond_the_rotor_limit_fails_with_a_counterexample(design):
    ing, cons = design
    bad = ing.with_changes(alpha=2 * ing.details["alpha_constraints"])
    chk = by_id(check_nonlinear_terminal(MODEL, bad, cons, samples=4000))["terminal.input_admissible"]
    assert chk.verdict == "fail"
    x = np.asarray(chk.counterexample["state"])
    u = bad.control(x)
    assert bad.contains(x) and (np.any(u < cons.u_min - 1e-9) or np.any(u > cons.u_max + 1e-9))


def test_planted_fault_P_halved_fails_with_a_replayable_violation(design):
    ing, cons = design
    bad = ing.with_changes(P=ing.P / 2)
    dec = by_id(check_nonlinear_terminal(MODEL, bad, cons, samples=4000))["terminal.lyapunov_decrease"]
    assert dec.verdict == "fail"
    rep = replay_terminal_counterexample(MODEL, bad, dec.counterexample)
    assert rep["in_region"] and rep["decrease"] > 0   # V_f(x+) - V_f(x) + l(x, κ(x)) > 0


def test_nmpc_with_terminal_set_lands_in_it_and_its_value_decreases(design):
    ing, _ = design
    nm = NonlinearMPC(QUAD, N=20, terminal=ing)
    x = np.r_[np.zeros(9), 0.4, -0.3, 0.2]
    prev = None
    for _ in range(5):
        res = nm.solve(x, [0, 0, 0, 0])
        assert res.feasible and res.info["terminal_value"] <= ing.alpha * (1 + 1e-6)
        if prev is not None:   # nominal loop: V(x+) <= V(x) - l(x, u)
            assert res.value - prev[0] + prev[1] <= 1e-6 * max(1.0, prev[0])
        prev = (res.value, nm.stage_cost(x, res.u))
        x = np.array(MODEL(x, res.u), float).ravel()


def _same_campaign(a, b):
    """Every number a campaign reports, and its counterexamples, bit for bit."""
    da, db = a.to_dict(), b.to_dict()
    for key in ("seconds", "settings"):
        da.pop(key)
        db.pop(key)
    assert da == db


@pytest.mark.slow
def test_nmpc_campaign_is_identical_in_one_process_in_a_pool_and_on_dask(design):
    from dask.distributed import Client, LocalCluster

    ing, _ = design
    X0 = nmpc_start_states(8, seed=5)
    for term in (None, ing):   # the seed NMPC fails its decrease: counterexamples are compared too
        spec = nmpc_campaign_spec(QUAD, term, steps=6)
        alone = run_campaign(spec, X0, workers=1, chunk_size=8)
        pooled = run_campaign(spec, X0, workers=2, chunk_size=3)
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True) as cl, Client(cl) as c:
            remote = run_campaign(spec, X0, scheduler=c, chunk_size=3)
        assert alone.trajectories == 8 and sum(alone.judged.values()) > 0
        _same_campaign(alone, pooled)
        _same_campaign(alone, remote)
