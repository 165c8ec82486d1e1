"""N-step feasible sets X_N by segment sums, their facet certificates and mRPI/RPI sets of
the quadcopter's 4-state loops.

The membership test is the specification: a state is in X_N iff the LP over the horizon's
inputs (``feasible_set_contains``) is feasible. Points just inside and just outside the
computed boundary, along random directions from an interior point, must get the same answer.
"""

import numpy as np
import pytest
from conftest_systems import double_integrator

from controllers.quadcopter import Quadcopter
from mpcverify import (
    LinearSystem,
    certify_pre_set_facets,
    controllable_set,
    feasible_set_contains,
    lqr,
    lqr_terminal_set,
    mrpi_outer,
    mrpi_zonotope,
    pre_set,
    rpi_outer,
)
from polyset import NumericalError, Polytope


def _x_subsystem(Q, R):
    s = Quadcopter().subsystems()["x"]
    K, _ = lqr(s.A, s.B, Q, R)
    return s, K, lqr_terminal_set(s, K).set


SEED_TUNING = (np.diag([0.0, 0.0, 0.0, 1.0]), np.array([[50.0]]))
UNIT_TUNING = (np.eye(4), np.eye(1))


def _boundary_agreement(system, target, N, XN, n_dirs, seed=0, rel=1e-4):
    """Along random directions from the Chebyshev centre, the boundary point of XN scaled by
    1 -/+ rel: the horizon LP must say inside/outside."""
    c = XN.interior_point()
    D = np.random.default_rng(seed).normal(size=(n_dirs, system.n))
    for d in D:
        # largest t with c + t d in XN
        Ad = XN.A @ d
        t = np.min((XN.b - XN.A @ c)[Ad > 0] / Ad[Ad > 0])
        inside, u = feasible_set_contains(system, target, N, c + (1 - rel) * t * d)
        assert inside, f"c + {1 - rel} t d is in the computed X_{N} but the LP finds no inputs"
        outside, _ = feasible_set_contains(system, target, N, c + (1 + rel) * t * d)
        assert not outside, f"c + {1 + rel} t d is outside the computed X_{N} but feasible"


@pytest.mark.parametrize("method", ["vertex", "projection"])
def test_segment_sum_pre_set_equals_the_other_methods(method):
    SYS = double_integrator()
    K, _ = lqr(SYS.A, SYS.B, np.eye(2), np.eye(1))
    S = lqr_terminal_set(SYS, K).set
    assert pre_set(SYS, S, method="segment-sum") == pre_set(SYS, S, method=method)


def test_segment_sums_handle_several_box_inputs_and_a_singular_A():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    A[:, 0] = A[:, 1]  # singular: the pre-set is a pre-image, no inverse needed
    B = rng.normal(size=(3, 2))
    X = Polytope.from_box(-np.ones(3), np.ones(3))
    U = Polytope.from_box([-0.5, -0.2], [0.3, 0.4])
    sys = LinearSystem(A, B, X, U)
    S = Polytope.from_box(-0.5 * np.ones(3), 0.5 * np.ones(3))
    ours = pre_set(sys, S, method="segment-sum") & X
    assert ours == pre_set(sys, S, method="projection") & X


def test_x_subsystem_feasible_sets_are_certified_and_agree_with_the_horizon_lp():
    s, K, T = _x_subsystem(*UNIT_TUNING)
    res = controllable_set(s, T, 4, keep_intermediates=True)
    assert res.converged and res.details["nested"]
    assert res.details["methods"] == ["segment-sum"] * 4
    for cert in res.details["certificates"]:
        assert cert["certified"] == cert["facets"]
    assert res.details["facets"][:3] == [30, 96, 190]  # the growth the vertex method gave
    _boundary_agreement(s, T, 4, res.set, 12)
    for small, big in zip(res.intermediates, res.intermediates[1:]):
        assert big.contains(small)


def test_a_wrong_facet_fails_its_certificate():
    s, K, T = _x_subsystem(*UNIT_TUNING)
    K0 = T & s.X
    good = pre_set(s, K0) & s.X
    A, b = good.A, good.b.copy()
    b[0] -= 1e-3  # cuts states that can reach the target
    cert = certify_pre_set_facets(s, K0, Polytope(A, b))
    assert cert["certified"] == cert["facets"] - 1 and cert["failures"][0][0] == 0
    assert cert["max_excess"] == pytest.approx(1e-3, rel=1e-3)  # the row cuts feasible states


def test_a_step_that_cannot_be_completed_says_what_is_returned():
    s, K, T = _x_subsystem(*UNIT_TUNING)
    res = controllable_set(s, T, 6, max_facets=200)
    assert not res.converged and res.iterations == 2
    assert "inner approximation of X_6" in res.details["returned"]
    assert "max_facets" in res.details["reason"]


@pytest.fixture(scope="module", params=[SEED_TUNING, UNIT_TUNING], ids=["seed", "unit"])
def x15(request):
    s, K, T = _x_subsystem(*request.param)
    return s, T, controllable_set(s, T, 15)


@pytest.mark.slow
def test_x_subsystem_X15_every_facet_certified(x15):
    s, T, res = x15
    assert res.converged and res.iterations == 15
    assert all(c["certified"] == c["facets"] for c in res.details["certificates"])
    _boundary_agreement(s, T, 15, res.set, 20)


@pytest.mark.slow
def test_x_subsystem_X15_volume_lies_in_the_monte_carlo_interval(x15):
    """The facet decomposition's volume of X_15 (thousands of facets, no vertex enumeration)
    inside a 99.9 % Clopper–Pearson interval of 4·10^5 hit-or-miss samples in its box."""
    from polyset import monte_carlo_volume, volume

    _, _, res = x15
    v = volume(res.set)
    assert v.method == "facets" and v.details["failed_facets"] == 0
    assert v.relative_error < 1e-6
    est, lo, hi = monte_carlo_volume(res.set, 400_000, rng=0, confidence=0.999)
    assert lo <= v.value <= hi and hi - lo < 0.05 * est


def test_z_and_yaw_feasible_sets_reach_the_seed_horizon():
    q = Quadcopter()
    for name, R in (("z", 400.0), ("yaw", 20.0)):
        s = q.subsystems()[name]
        K, _ = lqr(s.A, s.B, np.diag([0.0, 1.0]), np.array([[R]]))
        T = lqr_terminal_set(s, K).set
        res = controllable_set(s, T, 15)
        assert res.converged and all(c["certified"] == c["facets"]
                                     for c in res.details["certificates"])
        _boundary_agreement(s, T, 15, res.set, 8)


def test_rpi_outer_of_the_x_ancillary_loop_in_4d():
    """x-subsystem LQR loop (Q = I, R = 1), unit box W, ε = 1e-3: RPI with a bounded number
    of facets, containing the Raković zonotope F(α, s) (hence F∞); invariance re-checked
    by polytope operations, independently of the template iteration."""
    s = Quadcopter().subsystems()["x"]
    K, _ = lqr(s.A, s.B, np.eye(4), np.eye(1))
    Acl = s.A - s.B @ K
    W = Polytope.from_box(-np.ones(4), np.ones(4))
    res = rpi_outer(Acl, W, 1e-3, max_facets=200)
    assert res.converged and res.set.n_constraints <= 200
    O = res.set
    assert O.contains(O.affine_map(Acl) + W)
    F, s_, alpha = mrpi_zonotope(Acl, W, 1e-3)
    assert F.is_subset_of(O) and s_ == res.details["s"]
    assert res.details["relative_template_gap"] < 0.2


def test_mrpi_outer_in_4d_returns_the_template_rpi_set_and_says_so():
    """The same loop through ``mrpi_outer``: F(α, s) has millions of candidate facets, so the
    RPI template set is returned, marked as not the ε-approximation; ``too_large="raise"``
    keeps the old behaviour."""
    s = Quadcopter().subsystems()["x"]
    K, _ = lqr(s.A, s.B, np.eye(4), np.eye(1))
    Acl = s.A - s.B @ K
    W = Polytope.from_box(-np.ones(4), np.ones(4))
    res = mrpi_outer(Acl, W, 1e-3)
    assert res.converged and res.details["representation"] == "template"
    assert res.details["exact"] is False and "not F(α, s)" in res.details["reason"]
    O = res.set
    assert O.n_constraints <= 200 and O.contains(O.affine_map(Acl) + W)
    F, s_, _ = mrpi_zonotope(Acl, W, 1e-3)
    assert F.is_subset_of(O) and res.details["s"] == s_
    with pytest.raises(NumericalError, match="max_facets"):
        mrpi_outer(Acl, W, 1e-3, too_large="raise")


def test_rpi_outer_closes_by_one_scaling_where_the_plain_iteration_stalls():
    """Two masses between walls (unit springs, light damping, a force on each, Ts = 0.1 s),
    LQR loop, W = 0.1 box: the template iteration h <- max(h, h_Ω(A'D) + h_W(D)) only
    approaches its fixed point (margin -2e-6 after 200 rounds); one scaling by λ <= 1.001
    closes it, and the invariance is re-checked by polytope operations."""
    from scipy.linalg import expm

    L = np.array([[2.0, -1.0], [-1.0, 2.0]])
    Ac = np.block([[np.zeros((2, 2)), np.eye(2)], [-L, -0.1 * np.eye(2)]])
    M = expm(np.block([[Ac, np.vstack([np.zeros((2, 2)), np.eye(2)])], [np.zeros((2, 6))]]) * 0.1)
    A, B = M[:4, :4], M[:4, 4:]
    K, _ = lqr(A, B, np.eye(4), np.eye(2))
    Acl = A - B @ K
    W = Polytope.from_box(-0.1 * np.ones(4), 0.1 * np.ones(4))
    res = rpi_outer(Acl, W, 1e-3, max_facets=200)
    assert res.converged and 1.0 < res.details["closing_scale"] <= 1.001 + 1e-9
    O = res.set
    assert O.contains(O.affine_map(Acl) + W)
    F, _, _ = mrpi_zonotope(Acl, W, 1e-3)
    assert F.is_subset_of(O)
