"""Shared small systems for the set and campaign tests."""

import numpy as np

from mpcverify import LinearSystem
from polyset import Polytope


def double_integrator(W=None):
    """MPT3's double integrator (mpt3 ``LTISystem`` demos and test suite; also Borrelli,
    Bemporad & Morari 2017, Example 10.4 / 11.x): x+ = [[1,1],[0,1]] x + [[1],[0.5]] u,
    |x_i| <= 5, |u| <= 1."""
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[1.0], [0.5]])
    X = Polytope.from_box([-5, -5], [5, 5])
    U = Polytope.from_box([-1], [1])
    return LinearSystem(A, B, X, U, W=W, name="double_integrator")
