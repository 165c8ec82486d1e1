"""Invariant, controllable and feasible sets: defining properties on reference systems.

Algorithms: Gilbert & Tan, IEEE TAC 36(9) 1991 (O_inf, finite determination); Borrelli,
Bemporad & Morari, Predictive Control for Linear and Hybrid Systems, 2017, ch. 10 (pre-sets,
C_inf, K_N); Rakovic, Kerrigan, Kouramas & Mayne, IEEE TAC 50(3) 2005 (mRPI outer bound).
"""

from fractions import Fraction

import numpy as np
import pytest
from conftest_systems import double_integrator

from mpcverify import (
    controllable_set,
    feasible_set_contains,
    lqr,
    lqr_terminal_set,
    max_control_invariant,
    max_positive_invariant,
    mrpi_outer,
    pre_set,
)
from mpcverify.errors import NotStabilizableError, UnstableClosedLoopError
from polyset import Polytope, lp
from polyset.exact import exact_vertices, to_fractions

SYS = double_integrator()
K, P = lqr(SYS.A, SYS.B, np.eye(2), np.eye(1))
ACL = SYS.A - SYS.B @ K
OINF = lqr_terminal_set(SYS, K)


def test_lqr_follows_python_control_convention():
    import control

    Kc, Sc, _ = control.dlqr(SYS.A, SYS.B, np.eye(2), np.eye(1))
    assert np.allclose(K, Kc) and np.allclose(P, Sc)
    assert max(abs(np.linalg.eigvals(ACL))) < 1


def test_lqr_rejects_unstabilizable_pairs():
    with pytest.raises(NotStabilizableError, match="not stabilizable"):
        lqr(np.diag([2.0, 0.5]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1))


def test_oinf_is_invariant_and_admissible():
    O = OINF.set
    assert OINF.converged and OINF.details["certificate_margin"] >= -1e-8
    assert O.contains(O.affine_map(ACL))
    Xk = SYS.X & SYS.U.inverse_affine_map(-K)
    assert Xk.contains(O)


def test_oinf_is_maximal_states_outside_leave_the_constraints():
    O = OINF.set
    Xk = SYS.X & SYS.U.inverse_affine_map(-K)
    inside = O.sample(200, 3)
    for x in inside:
        for _ in range(60):
            assert Xk.contains(x)
            x = ACL @ x
    c = O.interior_point()
    outside = c + 1.02 * (O.vertices - c)
    for x in outside:
        left = False
        for _ in range(200):
            if not Xk.contains(x):
                left = True
                break
            x = ACL @ x
        assert left, "a state outside O_inf stayed admissible forever"


def test_oinf_invariance_verdict_agrees_with_exact_arithmetic():
    O = OINF.set
    V = exact_vertices(O.A, O.b)
    Aq = to_fractions(ACL)
    Hq, hq = to_fractions(O.A), to_fractions(O.b)
    tol = Fraction(1, 10**7)
    for v in V:
        img = [sum(a * x for a, x in zip(row, v)) for row in Aq]
        assert all(sum(a * y for a, y in zip(r, img)) <= h + tol for r, h in zip(Hq, hq))


def test_unstable_closed_loop_is_a_typed_error():
    with pytest.raises(UnstableClosedLoopError, match="spectral radius"):
        max_positive_invariant(SYS.A, SYS.X)


def test_iteration_limit_is_reported_not_hidden():
    res = max_positive_invariant(ACL, SYS.X & SYS.U.inverse_affine_map(-K), max_iter=1)
    assert not res.converged and "iteration limit" in res.details["reason"]


def test_control_invariant_set_vertices_have_admissible_inputs():
    res = max_control_invariant(SYS, max_iter=60)
    assert res.converged
    C = res.set
    for v in C.vertices:
        # exists u in U with A v + B u in C: one LP over u
        A, b = C.A, C.b
        G = np.vstack([A @ SYS.B, SYS.U.A])
        h = np.r_[b - A @ SYS.A @ v, SYS.U.b]
        assert lp.maximize(np.zeros(1), G, h).status == lp.OPTIMAL
    assert C.contains(OINF.set)


def test_controllable_sets_grow_when_the_target_is_control_invariant():
    res = controllable_set(SYS, OINF.set, 4, keep_intermediates=True)
    sets = res.intermediates
    for small, big in zip(sets, sets[1:]):
        assert big.contains(small)
    assert sets[-1].volume() > sets[0].volume()


def test_feasible_set_membership_lp_agrees_with_the_set():
    res = controllable_set(SYS, OINF.set, 3)
    lo, hi = res.set.bounding_box()
    X0 = np.random.default_rng(0).uniform(lo - 1, hi + 1, size=(60, 2))
    for x in X0:
        inside, u = feasible_set_contains(SYS, OINF.set, 3, x)
        margin = np.min(res.set.b - res.set.A @ x)
        if abs(margin) > 1e-6:
            assert inside == (margin > 0)
        if inside:
            assert u.shape == (3, 1) and np.all(np.abs(u) <= 1 + 1e-9)


def test_pre_set_methods_agree():
    """Vertex method (invertible A) and lifted projection give the same set."""
    S = OINF.set
    via_vertices = pre_set(SYS, S)
    from polyset import project

    n = 2
    lifted = Polytope(np.vstack([S.A @ np.hstack([SYS.A, SYS.B]),
                                 np.c_[np.zeros((2, n)), SYS.U.A]]), np.r_[S.b, SYS.U.b])
    assert via_vertices == project(lifted, [0, 1], method="fourier-motzkin")


def test_mrpi_outer_is_robust_invariant_and_reports_s_alpha():
    W = Polytope.from_box([-0.1, -0.1], [0.1, 0.1])
    res = mrpi_outer(ACL, W, eps=1e-3)
    F = res.set
    assert res.converged and res.details["s"] >= 1 and 0 <= res.details["alpha"] < 1
    assert F.contains(F.affine_map(ACL) + W)
    assert F.contains(W)


def test_robust_oinf_absorbs_the_disturbance():
    W = Polytope.from_box([-0.05, -0.05], [0.05, 0.05])
    Xk = SYS.X & SYS.U.inverse_affine_map(-K)
    res = max_positive_invariant(ACL, Xk, W)
    O = res.set
    assert res.converged and Xk.contains(O)
    assert O.contains(O.affine_map(ACL) + W)
    assert OINF.set.contains(O)


def test_successor_and_admissible_targets():
    from mpcverify import admissible_target_set, successor_set
    from mpcverify.sets import pre_set_autonomous

    S = OINF.set
    suc = successor_set(SYS, S)
    for x in S.vertices:
        for u in (-1.0, 1.0):
            assert suc.contains(SYS.A @ x + SYS.B @ [u])
    assert pre_set_autonomous(S, ACL).contains(S)
    T = admissible_target_set(SYS, K, S)
    # the double integrator's only equilibria are x = (c, 0), u = 0: at most a segment
    assert not T.is_full_dimensional and T.contains([0.0, 0.0, 0.0])
    assert not T.contains([0.0, 1.0, 0.0])
