"""No single LP answer aborts a computation: retries, refinement, and a typed error naming
the cause when nothing can be certified (issue 14 item 4, issue 13 item 4)."""

import numpy as np
import pytest

from polyset import Tolerance, UncertifiedLPError, lp

TIGHT = Tolerance(absolute=1e-10, relative=1e-12, lp=1e-11)
# max x1 over a row tilted by 1.72e-10 (a C_inf iterate of BBM Example 10.6 has one): the
# optimum (10 + 6.9e-10, 4) has multipliers (1, 1.72e-10). HiGHS drops the small one below
# its dual tolerance: at TIGHT its answer fails the certificate (stationarity off by
# 1.7e-10 > 1e-10); so did DAQP's, until its proximal iterations were asked to converge to
# the LP tolerance (eta_prox; DAQP's default 1e-6 left optima 1e-6 short).
TILTED = (np.array([1.0, 0.0]), np.array([[1, -1.72e-10], [0, 1], [0, -1], [-1, 0]]),
          np.array([10.0, 4.0, 4.0, 10.0]))


def test_daqp_answers_the_tilted_lp_at_a_tight_tolerance():
    c, A, b = TILTED
    res = lp.maximize(c, A, b, tol=TIGHT)
    assert res.status == lp.OPTIMAL and res.solver == "daqp"
    assert res.value == pytest.approx(10 + 4 * 1.72e-10, abs=1e-13)


def test_an_answer_missing_the_certificate_by_a_hair_is_refined_to_a_certified_vertex(monkeypatch):
    """HiGHS's answer (DAQP out of the way) fails the certificate; the vertex refinement
    from its point certifies the optimum without a second HiGHS call."""
    monkeypatch.setattr(lp, "_try_daqp", lambda *args, **kwargs: None)
    c, A, b = TILTED
    lp.stats.reset()
    res = lp.maximize(c, A, b, tol=TIGHT)
    assert res.status == lp.OPTIMAL and res.solver == "highs-refined"
    assert lp.stats.highs == 1
    assert res.value == pytest.approx(10 + 4 * 1.72e-10, abs=1e-13)
    assert np.all(A @ res.x - b <= TIGHT.bound(b))
    assert np.all(res.y >= 0) and np.linalg.norm(A.T @ res.y - c) <= TIGHT.absolute
    assert lp.stats.refined == 1


def test_the_exact_refinement_certifies_in_rational_arithmetic():
    rng = np.random.default_rng(1)
    A, b, c = rng.normal(size=(30, 3)), np.ones(30), rng.normal(size=3)
    ref = lp.maximize(c, A, b)
    exact = lp._vertex_refined(c, A, b, np.zeros((0, 3)), np.zeros(0), ref.x + 1e-3,
                               lp.resolve(None), exact=True)
    assert exact.solver == "exact" and exact.value == pytest.approx(ref.value, rel=1e-12)


def test_an_lp_nothing_certifies_raises_a_typed_error_naming_the_cause(monkeypatch):
    """Every certificate refused (as if the solvers' answers were all off): the error is an
    UncertifiedLPError (a SolverError) whose message names what was measured, not
    "HiGHS reported Optimal"."""
    monkeypatch.setattr(lp, "_dual_certified", lambda *args, **kwargs: None)
    monkeypatch.setattr(lp, "_vertex_refined", lambda *args, **kwargs: None)
    c, A, b = TILTED
    with pytest.raises(UncertifiedLPError) as info:
        lp.maximize(c, A, b, tol=TIGHT)
    message = str(info.value)
    assert "no certified optimum" in message and "stationarity" in message
    assert "1e-10" in message


def test_a_point_inside_a_face_is_purified_to_an_optimal_vertex():
    """A proximal method can stop inside a face (DAQP with its default eta_prox did, on O_inf
    LPs of the spring-mass chain); the refinement moves along the face without losing
    feasibility, then pivots to the optimum: here from the middle of a facet of the cube."""
    A = np.vstack([np.eye(3), -np.eye(3)])
    b = np.ones(6)
    c = np.array([1.0, 2.0, 3.0])
    for start in ([1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-1.0, 0.5, -0.2]):
        res = lp._vertex_refined(c, A, b, np.zeros((0, 3)), np.zeros(0), np.array(start),
                                 lp.resolve(None))
        assert res is not None and np.allclose(res.x, 1.0) and res.value == pytest.approx(6.0)


def test_constraint_generation_finds_the_lp_optimum_over_all_rows():
    """maximize_on_working_set over 2000 random rows in 8-D equals the LP over all rows."""
    from polyset.tolerance import DEFAULT

    rng = np.random.default_rng(5)
    A = rng.normal(size=(2000, 8))
    A /= np.linalg.norm(A, axis=1, keepdims=True)
    b = rng.uniform(0.5, 1.5, size=2000)
    for c in rng.normal(size=(10, 8)):
        full = lp.maximize(c, A, b)
        ws = lp.maximize_on_working_set(c, A, b, np.arange(2000), [], DEFAULT)
        assert ws is not None and ws.status == lp.OPTIMAL
        assert abs(ws.value - full.value) <= 1e-8 * max(1.0, abs(full.value))
        assert np.all(A @ ws.x <= b + 1e-8)
