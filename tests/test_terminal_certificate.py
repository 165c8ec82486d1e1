"""Terminal-ingredient certificate: a correct design passes, planted faults fail with
counterexamples that really violate the condition."""

import numpy as np
import pytest
from conftest_systems import double_integrator

from mpcverify import check_terminal_ingredients, lqr, lqr_terminal_set
from mpcverify.terminal import max_quadratic_on_polytope
from mpcverify.testing import VerificationFailure, assert_invariant, assert_terminal_ingredients
from polyset import Polytope

SYS = double_integrator()
Q, R = np.eye(2), np.eye(1)
K, P = lqr(SYS.A, SYS.B, Q, R)
XF = lqr_terminal_set(SYS, K).set
ACL = SYS.A - SYS.B @ K


def by_id(checks):
    return {c.id: c for c in checks}


def test_textbook_design_passes_every_check():
    checks = check_terminal_ingredients(SYS, Q, R, K, P, XF)
    assert all(c.verdict == "pass" for c in checks), [c.describe() for c in checks if not c.passed]
    assert_terminal_ingredients(SYS, Q, R, K, P, XF)


def test_enlarged_terminal_set_fails_with_a_real_counterexample():
    big = XF.scale(1.05)
    c = by_id(check_terminal_ingredients(SYS, Q, R, K, P, big))
    bad = [c[k] for k in ("terminal.invariance", "terminal.input_admissible", "terminal.set_in_X")
           if c[k].verdict == "fail"]
    assert bad
    for chk in bad:
        x = np.asarray(chk.counterexample["x"])
        assert big.contains(x)
        if chk.id == "terminal.invariance":
            assert not big.contains(ACL @ x)
        if chk.id == "terminal.input_admissible":
            assert not SYS.U.contains(-K @ x)


def test_terminal_cost_that_is_not_a_lyapunov_function_fails():
    c = by_id(check_terminal_ingredients(SYS, Q, R, K, Q, XF))  # Vf = x'Qx (the seed's choice)
    chk = c["terminal.lyapunov_decrease"]
    assert chk.verdict == "fail" and chk.margin < 0
    x = np.asarray(chk.counterexample["x"])
    assert XF.contains(x)
    decrease = (ACL @ x) @ Q @ (ACL @ x) - x @ Q @ x
    stage = x @ Q @ x + (K @ x) @ R @ (K @ x)
    assert decrease > -stage  # the condition Vf(A_K x) - Vf(x) <= -l(x) is violated at x


def test_gain_violating_the_input_constraint_fails():
    c = by_id(check_terminal_ingredients(SYS, Q, R, 1.6 * K, P, XF))
    chk = c["terminal.input_admissible"]
    assert chk.verdict == "fail"
    assert not SYS.U.contains(-1.6 * K @ np.asarray(chk.counterexample["x"]))


def test_worst_quadratic_is_exact_on_a_box():
    box = Polytope.from_box([-1, -2], [1, 2])
    M = np.array([[1.0, 0.0], [0.0, -1.0]])   # indefinite: max 1 at x = (±1, 0)
    val, x = max_quadratic_on_polytope(M, box)
    assert np.isclose(val, 1.0) and np.isclose(abs(x[0]), 1.0) and np.isclose(x[1], 0.0)
    val, x = max_quadratic_on_polytope(-np.eye(2), box)  # concave: max 0 at the origin
    assert np.isclose(val, 0.0) and np.allclose(x, 0.0)


def test_shifted_target_off_equilibrium_is_reported():
    c = by_id(check_terminal_ingredients(SYS, Q, R, K, P, XF, target=([1.0, 1.0], [0.0])))
    assert c["target.steady_state"].verdict == "fail"


def test_shifted_target_near_the_state_bound_breaks_admissibility():
    c = by_id(check_terminal_ingredients(SYS, Q, R, K, P, XF, target=([4.9, 0.0], [0.0])))
    assert c["target.steady_state"].verdict == "pass"
    assert c["terminal.set_in_X"].verdict == "fail"


def test_assertion_helpers_name_the_violation():
    assert_invariant(XF, ACL)
    # (a scaled invariant set would still be invariant: take a thin slab that A_cl rotates out)
    box = Polytope.from_box([-1, -0.01], [1, 0.01])
    assert not box.contains(box.affine_map(ACL))
    try:
        assert_invariant(box, ACL, name="box")
    except VerificationFailure as exc:
        assert "box is not invariant" in str(exc)
    else:
        raise AssertionError("assert_invariant accepted a non-invariant set")
    try:
        assert_terminal_ingredients(SYS, Q, R, K, Q, XF)
    except VerificationFailure as exc:
        assert "terminal.lyapunov_decrease" in str(exc) and "counterexample" in str(exc)
    else:
        raise AssertionError("assert_terminal_ingredients accepted Vf = x'Qx")


def test_reference_range_is_certified_for_every_target_or_refuted_at_its_end():
    """Double integrator: steady states are x_s = (c, 0), u_s = 0, so the shifted terminal
    set stays in X = [-5, 5]^2 exactly for |c| <= 5 - max_{Xf} x1."""
    from mpcverify import check_reference_range

    C = np.array([[1.0, 0.0]])
    reach = 5.0 - XF.support(np.array([1.0, 0.0]))
    ok = check_reference_range(SYS, K, XF, C, -0.9 * reach, 0.9 * reach)
    assert ok.verdict == "pass"
    assert np.allclose(ok.details["admissible_range"], [-reach, reach], atol=1e-9)
    for target in ok.details["targets"]:  # the extreme targets really are admissible
        xs, us = np.array(target[:2]), np.array(target[2:])
        assert np.allclose(SYS.A @ xs + SYS.B @ us, xs, atol=1e-9)
        assert SYS.X.contains(XF.translate(xs))
    bad = check_reference_range(SYS, K, XF, C, -1.0, 5.0)
    assert bad.verdict == "fail"
    assert bad.counterexample["reference"] == 5.0
    assert bad.margin == pytest.approx(reach - 5.0, abs=1e-9)


def test_a_failure_message_keeps_integers_booleans_and_small_numbers_as_they_are():
    """What a user's CI log shows: ``step = 3``, not ``3.0``; a 1e-9 violation keeps its
    digits instead of rounding to 0; the campaign's name is quoted once."""
    from mpcverify.results import CheckResult

    c = CheckResult("campaign.state_constraints", "plant", "fail", -1e-9, 1e-12,
                    {"step": 3, "confirmed": True, "x": [1e-9, 2.5], "quantity": "x1"}, {})
    text = c.describe()
    assert "step = 3," in text and "confirmed = True" in text
    assert "x = [1e-09, 2.5]" in text and "quantity = x1" in text
    with pytest.raises(VerificationFailure, match=r"^terminal ingredients: 1 condition"):
        from mpcverify.testing import assert_checks_pass

        assert_checks_pass([c], "terminal ingredients")
