"""The local LMPC (4.21)-(4.23) on the minimum-time Dubins car (Section 4.6.2, the library's
`jlmpc.examples`): one iteration, the exact cheapest-first search, the frozen controller
state, the learning loop `learn_local`, and bad input."""

import dataclasses

import numpy as np
import pytest

from jlmpc.examples import DUBINS_GOAL as GOAL
from jlmpc.examples import DUBINS_OBSTACLE, dubins_first_trajectory, dubins_task
from jlmpc.memory import add_iteration, empty_memory
from jlmpc.nlp import SQPSettings
from jlmpc.nlp.dubins import dubins_step, ellipse_violation
from jlmpc.policies.local_lmpc import (
    LocalLMPC,
    NonlinearTask,
    learn_local,
    run_local_iteration,
    trajectory_violation,
)

OBS = np.asarray(DUBINS_OBSTACLE)


def _task(**kw):
    return dubins_task(**kw)


def _slow_feasible(task, steps=39):
    x, u = dubins_first_trajectory(steps)
    assert trajectory_violation(task, x, u, np.zeros(3)) is None
    return x, u


def test_first_trajectory_with_the_tasks_compiled_step():
    """ch4-dubins builds iteration 0 with the task's `step_host` (one compiled function for
    every host step): the same trajectory as with `dubins_step`, bit for bit; step_host of
    one state is the dynamics."""
    task = _task()
    x, u = dubins_first_trajectory(39)
    xs, us = dubins_first_trajectory(39, step=task.step_host)
    np.testing.assert_array_equal(xs, x)
    np.testing.assert_array_equal(us, u)
    np.testing.assert_allclose(task.step_host(x[5], u[5]), np.asarray(dubins_step(x[5], u[5])),
                               rtol=1e-15, atol=1e-15)


def test_local_lmpc_iteration_improves_and_stays_feasible():
    task = _task()
    x0, u0 = _slow_feasible(task)
    mem = add_iteration(empty_memory(3, 60, 3, 2), task.cost, x0, u0)
    assert float(mem.iteration_cost()[0]) == 39.0
    pol = LocalLMPC(task, N=6, K=10, num_iterations=2, settings=SQPSettings(max_iter=30),
                    batch_size=4)
    it = run_local_iteration(pol, mem, np.zeros(3), max_steps=80)
    assert it.failure is None
    L = len(it.u)
    assert L < 39                                   # Theorem 8 (strict here: 39 -> ~20)
    # Theorem 8's argument: the planned cost (4.21a) drops by at least one per step
    assert np.all(np.diff(it.planned_cost) <= -1 + 1e-9)
    assert it.planned_cost[-1] == 1.0
    # closed loop feasible: (4.26b)-(4.26d), ends at x_F
    for t in range(L):
        np.testing.assert_allclose(it.x[t + 1], dubins_step(it.x[t], it.u[t]), atol=1e-12)
        assert float(ellipse_violation(it.x[t + 1], OBS)[0]) <= 1e-7
    assert np.all(np.abs(it.u[:, 0]) <= np.pi / 2 + 1e-9) and np.all(np.abs(it.u[:, 1]) <= 1 + 1e-9)
    assert task.at_goal(it.x[-1])
    # the stored iteration's cost is its duration
    mem2 = add_iteration(mem, task.cost, it.x, it.u)
    assert float(mem2.iteration_cost()[1]) == L


@pytest.mark.slow  # ~25 s: two full closed-loop iterations
def test_batch_size_does_not_change_the_exact_argmin():
    """The cheapest-first search is exact: chunks of 1, 4 or all give the same first-step
    cost (the step that only differs by which candidates were solved together)."""
    task = _task()
    x0, u0 = _slow_feasible(task)
    mem = add_iteration(empty_memory(2, 60, 3, 2), task.cost, x0, u0)
    costs = []
    for bs in (1, 4, None):
        pol = LocalLMPC(task, N=6, K=10, num_iterations=2, batch_size=bs)
        state = pol.init(mem)
        u, _, info = pol.step(state, np.zeros(3))
        costs.append(info.cost)
        cands = pol.candidates(state)
        assert [c.cost for c in cands] == sorted(c.cost for c in cands)
    assert costs[0] == costs[1] == costs[2]


def test_bad_inputs_name_the_argument():
    task = _task()
    with pytest.raises(ValueError, match=r"argument 'memory' holds no iteration"):
        LocalLMPC(task, 6, 10, 2).init(empty_memory(2, 10, 3, 2))
    with pytest.raises(ValueError, match=r"argument 'batch_size' must be a positive int"):
        LocalLMPC(task, 6, 10, 2, batch_size=0)
    with pytest.raises(ValueError, match=r"goal .* is not an equilibrium"):
        NonlinearTask(dynamics=dubins_step, n=3, m=2, goal=np.array([54.0, 0.0, 1.0]),
                      u_lb=np.zeros(2), u_ub=np.ones(2))
    with pytest.raises(ValueError, match=r"argument 'u_lb' must have shape \(2,\), got \(3,\)"):
        NonlinearTask(dynamics=dubins_step, n=3, m=2, goal=GOAL, u_lb=np.zeros(3),
                      u_ub=np.ones(2))


def test_step_is_frozen_and_deterministic():
    """The controller state is a value: stepping twice from the same state gives the same
    input and next state, and leaves the first state as it was."""
    task = _task()
    x0, u0 = _slow_feasible(task)
    mem = add_iteration(empty_memory(2, 60, 3, 2), task.cost, x0, u0)
    pol = LocalLMPC(task, N=6, K=10, num_iterations=2, batch_size=4)
    s0 = pol.init(mem)
    z0 = s0.z.copy()
    u1, s1, i1 = pol.step(s0, np.zeros(3))
    u2, s2, i2 = pol.step(s0, np.zeros(3))
    np.testing.assert_array_equal(u1, u2)
    np.testing.assert_array_equal(s1.z, s2.z)
    assert i1.cost == i2.cost and s1.last_cost == i1.cost
    np.testing.assert_array_equal(s0.z, z0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        pol.N = 3


def test_learn_local_two_iterations_improve(tmp_path):
    """The learning loop of Section 4.3 in the library: two iterations from the first
    trajectory, each checked against the constraints and Theorem 8 by `learn_local`, and
    re-checked here from the returned arrays."""
    task = _task()
    x0, u0 = _slow_feasible(task)
    pol = LocalLMPC(task, N=6, K=10, num_iterations=2, settings=SQPSettings(max_iter=30),
                    batch_size=4)
    res = learn_local(pol, np.zeros(3), x0, u0, 2)
    assert res.ok, (res.failures, res.theorem8_violations)
    assert res.durations[0] == 39 and len(res.durations) == 3
    assert all(b <= a for a, b in zip(res.durations, res.durations[1:]))
    assert res.iteration_cost == [float(d) for d in res.durations]
    assert int(res.memory.count) == 3
    for x, u in res.trajectories[1:]:
        for t in range(len(u)):
            np.testing.assert_allclose(x[t + 1], dubins_step(x[t], u[t]), atol=1e-12)
            assert float(ellipse_violation(x[t + 1], OBS)[0]) <= 1e-7
        assert np.linalg.norm(x[-1] - GOAL) <= task.goal_tol
    with pytest.raises(ValueError, match="first feasible trajectory"):
        learn_local(pol, np.zeros(3), x0[:-1], u0[:-1], 1)


def test_progress_tie_breaker_reaches_16_steps():
    """`NonlinearTask(progress=1e-2)`: same exact search, but the applied plan of the chosen
    candidate is the one advancing towards x_F earliest; 39 -> 17 -> 16 (Table 4.1's 16;
    without it the loop stays at 17, docs/NLP.md)."""
    base = _task()
    task = _task(progress=1e-2)
    x0, u0 = _slow_feasible(task)
    mem = add_iteration(empty_memory(3, 60, 3, 2), task.cost, x0, u0)
    pol = LocalLMPC(task, N=6, K=10, num_iterations=2, settings=SQPSettings(max_iter=30),
                    batch_size=4)
    durations = []
    for _ in range(2):
        it = run_local_iteration(pol, mem, np.zeros(3), max_steps=80)
        assert it.failure is None
        assert np.all(np.diff(it.planned_cost) <= -1 + 1e-9)       # Theorem 8
        for t in range(len(it.u)):
            np.testing.assert_allclose(it.x[t + 1], dubins_step(it.x[t], it.u[t]), atol=1e-12)
            assert float(ellipse_violation(it.x[t + 1], OBS)[0]) <= 1e-7
        assert task.at_goal(it.x[-1])
        mem = add_iteration(mem, task.cost, it.x, it.u)
        durations.append(len(it.u))
    assert durations == [17, 16]
    with pytest.raises(ValueError, match=r"argument 'progress' must be a number >= 0"):
        NonlinearTask(dynamics=dubins_step, n=3, m=2, goal=GOAL, u_lb=base.u_lb,
                      u_ub=base.u_ub, progress=-1.0)


def test_dubins_reachable_never_rules_out_a_reached_point():
    """`dubins_reachable` is a necessary condition: every point that random admissible input
    sequences (a in [-1, 1], |theta| <= pi/2, and full acceleration along a line, the extreme
    case) reach in k steps is kept; points beyond the speed or distance bound are ruled out."""
    from jlmpc.examples import DUBINS_A_MAX, DUBINS_THETA_MAX
    from jlmpc.nlp.dubins import dubins_reachable, dubins_step

    rng = np.random.default_rng(0)
    for _ in range(200):
        x0 = rng.uniform([-5.0, -5.0, -3.0], [5.0, 5.0, 3.0])
        k = int(rng.integers(1, 8))
        a = rng.choice([-1.0, 1.0], k) if rng.random() < 0.3 else rng.uniform(-1.0, 1.0, k)
        th = rng.uniform(-DUBINS_THETA_MAX, DUBINS_THETA_MAX, k)
        x = x0
        for t in range(k):
            x = np.asarray(dubins_step(x, np.array([th[t], DUBINS_A_MAX * a[t]])))
        assert dubins_reachable(x0, x, k, -DUBINS_A_MAX, DUBINS_A_MAX)
    x0 = np.array([0.0, 0.0, 1.0])
    # 3 steps from speed 1 with |a| <= 1: speeds 1, 2, 3 at most, so a distance of 6
    assert dubins_reachable(x0, np.array([6.0, 0.0, 4.0]), 3, -1.0, 1.0)
    assert not dubins_reachable(x0, np.array([6.1, 0.0, 4.0]), 3, -1.0, 1.0)
    assert not dubins_reachable(x0, np.array([1.0, 0.0, 4.5]), 3, -1.0, 1.0)   # speed


def test_reachability_pruning_keeps_the_step():
    """With the task's `reachable` the search skips certainly infeasible candidates: the
    same input, cost and next state as without it, with fewer FTOCPs solved."""
    task = _task()
    assert task.reachable is not None and task.reachable_many is not None
    x0, u0 = _slow_feasible(task)
    mem = add_iteration(empty_memory(2, 60, 3, 2), task.cost, x0, u0)
    plain = dataclasses.replace(task, reachable=None, reachable_many=None)
    single = dataclasses.replace(task, reachable_many=None)   # one call per candidate
    out = []
    for t in (task, plain, single):
        pol = LocalLMPC(t, N=6, K=10, num_iterations=2, batch_size=4)
        s = pol.init(mem)
        for x in (np.zeros(3), x0[5]):
            out.append(pol.step(s, x))
    for (u1, s1, i1), (u2, s2, i2) in zip(out[:2], out[2:4]):
        np.testing.assert_array_equal(u1, u2)
        np.testing.assert_array_equal(s1.z, s2.z)
        assert i1.cost == i2.cost and i1.solved <= i2.solved
    assert sum(i.solved for _, _, i in out[:2]) < sum(i.solved for _, _, i in out[2:4])
    for (u1, s1, i1), (u3, s3, i3) in zip(out[:2], out[4:]):   # the same candidates left
        np.testing.assert_array_equal(u1, u3)
        np.testing.assert_array_equal(s1.z, s3.z)
        assert (i1.cost, i1.solved) == (i3.cost, i3.solved)
    # every candidate ruled out: no FTOCP is solved and the step has no input
    for ruled_out in ({"reachable": lambda x, p, k: False, "reachable_many": None},
                      {"reachable_many": lambda x, p, k: np.zeros(len(p), bool)}):
        none = LocalLMPC(dataclasses.replace(task, **ruled_out), N=6, K=10, num_iterations=2)
        u, _, info = none.step(none.init(mem), np.zeros(3))
        assert u is None and info.solved == 0
    bad = LocalLMPC(dataclasses.replace(task, reachable_many=lambda x, p, k: True), N=6, K=10,
                    num_iterations=2)
    with pytest.raises(ValueError, match="reachable_many: expected .* bools"):
        bad.step(bad.init(mem), np.zeros(3))


def test_applied_input_is_in_U_when_the_plan_is_not(monkeypatch):
    """A QP backend with a tolerance (OSQP) can leave the plan's inputs up to its eps outside
    the box (seen: a = 1 + 9.2e-6 from the progress re-solve, which failed the closed loop's
    check): the applied input is the plan's first input projected onto U; the plan itself is
    reported as solved."""
    task = _task(progress=1e-2)
    x0, u0 = _slow_feasible(task)
    mem = add_iteration(empty_memory(2, 60, 3, 2), task.cost, x0, u0)
    pol = LocalLMPC(task, N=6, K=10, num_iterations=2, batch_size=1)
    refine = LocalLMPC._refine
    over = np.array([task.u_ub[0] + 1e-5, task.u_lb[1] - 1e-5])

    def outside(self, *args):
        xp, up, its = refine(self, *args)
        up = np.array(up)
        up[0] = over
        return xp, up, its

    monkeypatch.setattr(LocalLMPC, "_refine", outside)
    u, _, info = pol.step(pol.init(mem), np.zeros(3))
    np.testing.assert_array_equal(u, [task.u_ub[0], task.u_lb[1]])
    np.testing.assert_array_equal(info.u_plan[0], over)


def test_trajectory_violation_names_the_first_violated_step():
    task = _task()
    x, u = dubins_first_trajectory(39)
    xb = x.copy()
    xb[5, 0] += 1e-3                                     # x_5 no longer f(x_4, u_4)
    assert trajectory_violation(task, xb, u, np.zeros(3)) == "dynamics violated at t = 4"
    ub = u.copy()
    ub[7, 1] = 1.5                                       # |a| <= 1
    got = trajectory_violation(task, x, ub, np.zeros(3))
    assert got == "dynamics violated at t = 7"           # the state after it no longer follows
    # an input out of bounds whose successor is consistent: rebuild the states after it
    xs = [x[0]]
    for t in range(len(ub)):
        xs.append(np.asarray(dubins_step(xs[-1], ub[t])))
    got = trajectory_violation(task, np.array(xs), ub, np.zeros(3))
    assert got.startswith("input bound violated at t = 7")
    # a state inside the obstacle ellipse
    xo = np.tile(np.asarray(OBS[:2].tolist() + [0.0]), (3, 1))
    uo = np.zeros((2, 2))
    bad = trajectory_violation(task, xo, uo, xo[0])
    assert bad.startswith("state constraint violated at t = 0")
    np.testing.assert_allclose(task.dynamics_host(x[:-1], u), x[1:], atol=1e-12)
    # every trajectory length (the host functions pad to a few compiled shapes)
    for L in (1, 15, 16, 17, len(u)):
        np.testing.assert_array_equal(task.dynamics_host(x[:L], u[:L]),
                                      [task.step_host(x[t], u[t]) for t in range(L)])
        h = task.state_ineq_host(x[:L])
        assert h.shape == (L, 1)
        np.testing.assert_allclose(h[:, 0], [float(ellipse_violation(x[t], OBS)[0])
                                             for t in range(L)], rtol=1e-12)
