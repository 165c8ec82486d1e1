"""An example of formal checks in a user's own CI (run with pytest).

Each assertion passes silently or fails with the violated condition and a counterexample.
"""

from functools import partial

import numpy as np

from mpcverify import LinearSystem, controllable_set, lqr, lqr_terminal_set
from mpcverify.campaign import CampaignSpec, initial_states, linear_plant, run_campaign
from mpcverify.testing import (
    assert_invariant,
    assert_lyapunov_decrease,
    assert_recursively_feasible,
    assert_terminal_ingredients,
)
from polyset import Polytope

SYSTEM = LinearSystem(np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[1.0], [0.5]]),
                      Polytope.from_box([-5, -5], [5, 5]), Polytope.from_box([-1], [1]))
Q, R, N = np.eye(2), np.eye(1), 5
K, P = lqr(SYSTEM.A, SYSTEM.B, Q, R)
XF = lqr_terminal_set(SYSTEM, K).set


def make_controller():
    from controllers import LinearMPC

    return LinearMPC(SYSTEM, Q, R, N, terminal_cost=P, terminal_set=XF)


def test_terminal_set_is_invariant():
    assert_invariant(XF, SYSTEM.A - SYSTEM.B @ K, name="terminal set")


def test_terminal_ingredients():
    assert_terminal_ingredients(SYSTEM, Q, R, K, P, XF)


def test_closed_loop_campaign():
    spec = CampaignSpec(make_controller, partial(linear_plant, SYSTEM), SYSTEM.X, SYSTEM.U, steps=20)
    feasible_set = controllable_set(SYSTEM, XF, N).set   # X_N: where the MPC is defined
    result = run_campaign(spec, initial_states(feasible_set, 500, seed=0))
    assert_recursively_feasible(result)
    assert_lyapunov_decrease(result)
