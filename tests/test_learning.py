"""The learning loop's input checks and its behaviour on solver failure."""

import numpy as np
import pytest

from jlmpc.costs import quadratic_cost
from jlmpc.examples import clqr_first_trajectory, clqr_problem
from jlmpc.learning import LinearProblem, Trajectory, check_trajectory, learn
from jlmpc.sets import box
from jlmpc.solvers import ClarabelSettings
from jlmpc.systems import linear_system

PROB = clqr_problem()                  # (4.25)
DI = PROB.system
X0 = np.array([-3.0, 1.0])


def deadbeat(x0):
    """Two-step deadbeat to the origin for the double integrator: feasible for small x0."""
    A, B = np.asarray(DI.A), np.asarray(DI.B)
    K = np.array([[1.0, 2.0]])          # A - B K is nilpotent
    xs, us = [x0], []
    for _ in range(2):
        us.append(-K @ xs[-1])
        xs.append(A @ xs[-1] + B @ us[-1])
    return Trajectory(np.array(xs), np.array(us))


def test_deadbeat_trajectory_is_accepted():
    check_trajectory(PROB, deadbeat(X0), X0, 1e-8)


@pytest.mark.parametrize("mutate,match", [
    (lambda t: Trajectory(t.x[:, :1], t.u), "shape"),
    (lambda t: Trajectory(t.x, t.u[:1]), "inputs must have shape"),
    (lambda t: Trajectory(t.x + np.array([1.0, 0.0]), t.u), "must start at"),
    (lambda t: Trajectory(t.x, t.u + 0.1), "dynamics"),
    (lambda t: Trajectory(t.x[:2], t.u[:1]), "does not reach the goal"),
    (lambda t: Trajectory(t.x * np.nan, t.u), "NaN"),
])
def test_bad_first_trajectory_is_named(mutate, match):
    with pytest.raises(ValueError, match=match) as e:
        learn(PROB, X0, mutate(deadbeat(X0)), 3, 1)
    assert "first_trajectory" in str(e.value)


def test_infeasible_first_trajectory_is_rejected():
    x0 = np.array([-3.0, 5.0])       # deadbeat needs |u_0| = 7 > 5 here
    t = deadbeat(x0)
    assert np.abs(t.u).max() > 5
    with pytest.raises(ValueError, match="outside the input constraint set"):
        learn(PROB, x0, t, 3, 1)
    big = Trajectory(np.array([[-16.0, 1.0]]), np.zeros((0, 1)))
    with pytest.raises(ValueError, match="outside the state constraint set"):
        check_trajectory(PROB, big, big.x[0], 1e3)


def test_bad_problem_definitions():
    with pytest.raises(ValueError, match="'input_set' must have dimension 1"):
        LinearProblem(DI, PROB.cost, PROB.state_set, box(-1.0, 1.0, dim=2))
    with pytest.raises(ValueError, match="not an equilibrium"):
        LinearProblem(DI, quadratic_cost(np.eye(2), np.eye(1), x_ref=[0.0, 1.0]),
                      PROB.state_set, PROB.input_set)
    with pytest.raises(ValueError, match="positive definite"):
        quadratic_cost(np.eye(2), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="positive semidefinite"):
        quadratic_cost(-np.eye(2), np.eye(1))
    with pytest.raises(ValueError, match="'B' must be a matrix"):
        linear_system(np.eye(2), np.ones(2))
    with pytest.raises(ValueError, match="floating"):
        linear_system(np.eye(2, dtype=int), np.ones((2, 1)))
    with pytest.raises(ValueError, match="'lower' must be <= 'upper'"):
        box(1.0, -1.0, dim=2)
    with pytest.raises(ValueError, match="'method'"):
        learn(PROB, X0, deadbeat(X0), 3, 1, method="exact")


def test_solver_failure_stops_the_loop_and_keeps_earlier_iterations():
    ok = learn(PROB, X0, deadbeat(X0), 2, 1, backend="clarabel")
    assert ok.ok and len(ok.trajectories) == 2
    # a solver that cannot converge: one interior-point iteration allowed
    with pytest.warns(RuntimeWarning, match="not stored"):
        bad = learn(PROB, X0, deadbeat(X0), 2, 2, backend="clarabel",
                    settings=ClarabelSettings(max_iter=1))
    assert not bad.ok
    assert "MAX_ITER" in bad.failure and "iteration 1" in bad.failure
    assert len(bad.trajectories) == 1 and int(bad.memory.count) == 1
    assert bad.iteration_cost.shape == (1,)


def test_max_steps_is_reported():
    with pytest.warns(RuntimeWarning, match="max_steps"):
        res = learn(PROB, X0, deadbeat(X0), 2, 1, max_steps=1)
    assert not res.ok and "max_steps = 1" in res.failure


def test_learn_resumed_from_a_checkpoint_equals_an_uninterrupted_run():
    """`start=` the result given to `checkpoint` after iteration 1: the later iterations, the
    memory and the costs are those of the run that never stopped, bit for bit."""
    first = clqr_first_trajectory(PROB, X0, 10, 0.01, 1e-8)
    states = []
    full = learn(PROB, X0, first, 3, 3, checkpoint=states.append)
    assert len(states) == 3 and full.ok
    again = []
    resumed = learn(PROB, X0, first, 3, 3, start=states[0], checkpoint=again.append)
    assert len(again) == 2                                 # iterations 2 and 3 only
    assert resumed.stats[0] is states[0].stats[0]          # iteration 1 not run again
    assert np.array_equal(resumed.iteration_cost, full.iteration_cost)
    for a, b in zip(full.trajectories, resumed.trajectories, strict=True):
        assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    for a, b in zip(full.memory, resumed.memory):
        assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="capacity"):
        learn(PROB, X0, first, 3, 4, start=states[0])
