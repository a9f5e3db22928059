"""The example systems of the thesis, shared by experiments and benchmarks."""

from __future__ import annotations

import numpy as np

from jlmpc.costs import quadratic_cost
from jlmpc.learning import LinearProblem
from jlmpc.sets import box
from jlmpc.systems import linear_system


def double_integrator():
    """x+ = [[1, 1], [0, 1]] x + [0, 1]' u (3.3.1, 4.25b, 6.26)."""
    return linear_system(np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]]))


def clqr_problem() -> LinearProblem:
    """CLQR (4.25): h = |x|^2 + |u|^2, |x|_inf <= 15, |u| <= 5."""
    return LinearProblem(double_integrator(), quadratic_cost(np.eye(2), np.eye(1)),
                         box(-15.0, 15.0, dim=2), box(-5.0, 5.0, dim=1))
