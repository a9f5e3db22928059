"""ch10-double-integrator's host closed loop from a start already in the goal ball (a random
state of CS^M near the origin): no step, Q^M(x0) from the policy at x0, no crash."""

import numpy as np

from experiments import ch10_double_integrator as ch10


def test_closed_loop_from_a_start_in_the_goal_ball():
    from jlmpc.databased import HostDataPolicy, policy_data
    from jlmpc.examples import DATABASED_START, clqr_trajectory, databased_problem

    problem = databased_problem()
    x_opt, u_opt, _ = clqr_trajectory(problem, DATABASED_START, 100, ch10.EPS)
    data = policy_data(ch10._memory(problem, [(x_opt, u_opt)]))
    x0 = np.array([1e-6, -1e-6])                       # |x0|^2 = 2e-12 <= EPS = 1e-10
    x, u, q0, status, times, stop = ch10.closed_loop(problem, data, x0, 200)
    assert stop == "goal" and len(u) == 0 and status.size == 0 and len(times) == 0
    np.testing.assert_array_equal(x, x0[None])
    assert q0 == float(HostDataPolicy(data)(x0).value) and np.isfinite(q0) and q0 >= 0
    # a start outside the ball takes steps: Q^M(x0) is the first step's value
    x1, u1, q1, status1, _, stop1 = ch10.closed_loop(problem, data, np.asarray(DATABASED_START,
                                                                               float), 200)
    assert stop1 == "goal" and len(u1) > 0 and status1.size == len(u1)
    assert q1 == float(HostDataPolicy(data)(np.asarray(DATABASED_START, float)).value)
