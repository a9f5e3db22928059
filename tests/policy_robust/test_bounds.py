"""The w = 0 lower bound on the iteration cost of Section 7.5.1 (jlmpc.policy_robust.bounds):
it is a feasible trajectory whose cost is the problem's h, and under the typeset
h = 10 |x|_O + |u|_KO it sits ~4x below Table 7.1 (docs/POLICY_ROBUST.md, "Table 7.1 gap")."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.policy_robust.bounds import nominal_optimum
from jlmpc.policy_robust.problem import section_7_5

jax.config.update("jax_enable_x64", True)
X0 = np.array([5.656, 0.0])


@pytest.fixture(scope="module")
def problem():
    return section_7_5()


def test_lower_bound_is_a_feasible_trajectory_with_that_cost(problem):
    r = nominal_optimum(problem, X0)
    x, u = r.x, r.u
    np.testing.assert_allclose(x[0], X0, atol=1e-7)
    np.testing.assert_allclose(x[1:], x[:-1] @ problem.A.T + u @ problem.B.T, atol=1e-7)
    assert np.all(x @ problem.Hx.T <= problem.hx + 1e-7)
    assert np.all(u @ problem.Hu.T <= problem.hu + 1e-7)
    assert problem.in_goal(x[-1], 1e-7)
    h = sum(float(problem.stage_cost(jnp.asarray(a), jnp.asarray(b))) for a, b in zip(x, u))
    assert h == pytest.approx(r.cost, abs=1e-5)


def test_typeset_cost_cannot_reach_table_7_1(problem):
    """Every certainty-equivalent closed loop costs >= this; Table 7.1 converges to 827.9371."""
    lower = nominal_optimum(problem, X0).cost
    assert lower == pytest.approx(213.0004, abs=1e-3)
    assert 827.9371 / lower > 3.8
    squared = nominal_optimum(problem, X0, squared=True).cost      # 10 |x|_O,2^2 + |u|_KO^2
    assert squared == pytest.approx(792.6358, abs=1e-3)
    assert squared < 827.9371


def test_infeasible_horizon_raises(problem):
    with pytest.raises(ValueError, match="nominal_optimum"):
        nominal_optimum(problem, X0, horizon=3)
