"""Chapter 5's time-varying safe set and Q-functions against brute-force definitions."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linprog

from jlmpc.examples import dubins_obstacle
from jlmpc.examples import min_time_double_integrator as double_integrator
from jlmpc.examples import tv_dubins_first_trajectory as dubins_first_trajectory
from jlmpc.memory import add_iteration, empty_memory
from jlmpc.nlp import NLPStatus
from jlmpc.timevarying import (
    box_goal,
    indicator_cost,
    point_goal,
    shift_delta,
    solve_reach,
    tv_convex_q,
    tv_safe_set,
    tv_sampled_q,
)


def _random_memory(rng, lengths, n=2, m=1, goal=None):
    goal = goal or point_goal(jnp.zeros(n))
    mem = empty_memory(len(lengths) + 1, max(lengths), n, m)
    trajs = []
    for L in lengths:
        x = rng.normal(size=(L, n)) + 3.0
        x[-1] = 0.0                                   # only the last state in the goal
        u = rng.normal(size=(L - 1, m))
        mem = add_iteration(mem, indicator_cost(goal), x, u)
        trajs.append((x, np.concatenate([u, np.zeros((1, m))])))
    return mem, trajs


def _brute(trajs, t, P, num_iterations):
    """(5.5)/(5.21) by loops: {(i, k)} with k in delta_t^i .. delta_t^i + P - 1, k <= T^i
    (or k = T^i when the window starts past the end), over the last num_iterations."""
    T = [len(x) - 1 for x, _ in trajs]
    t_star = min(T)
    out = {}
    for i in range(len(trajs))[-num_iterations:]:
        d = max(t + T[i] - t_star, 0)
        ks = [k for k in range(d, d + P) if k <= T[i]] or [T[i]]
        for k in ks:
            out[(i, k)] = (trajs[i][0][k], T[i] - k)
    return out


# seeds 1, 2: the same checks on other random memories (~10 s each on 2 cores; CI budget)
@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow),
                                  pytest.param(2, marks=pytest.mark.slow)])
def test_safe_set_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    lengths = list(rng.integers(5, 14, size=4))
    mem, trajs = _random_memory(rng, lengths)
    for t in [0, 1, 3, 7, 20]:
        for P in [1, 3, 20]:
            for ni in [1, 2, 4]:
                ss = tv_safe_set(mem, t, P, ni)
                got = {(int(i), int(k)): (np.asarray(x), float(v)) for i, k, x, v, ok in
                       zip(ss.iteration, ss.time, ss.points, ss.values, ss.mask) if ok}
                want = _brute(trajs, t, P, ni)
                assert set(got) == set(want), (t, P, ni)
                assert int(np.sum(ss.mask)) == len(want)          # no duplicates
                for key, (x, v) in want.items():
                    np.testing.assert_allclose(got[key][0], x)
                    assert got[key][1] == v                         # (5.8): T^i - k


def test_shift_delta_is_eq_5_6():
    length = jnp.array([10, 7, 12])                    # T = 9, 6, 11; T* = 6
    np.testing.assert_array_equal(shift_delta(length, 0, 6), [3, 0, 5])
    np.testing.assert_array_equal(shift_delta(length, 2, 6), [5, 2, 7])


def test_sampled_and_convex_q_match_brute_force():
    rng = np.random.default_rng(5)
    mem, trajs = _random_memory(rng, [9, 6, 11])
    t, P, ni = 2, 4, 3
    ss = tv_safe_set(mem, t, P, ni)
    want = _brute(trajs, t, P, ni)
    pts = np.array([x for x, _ in want.values()])
    vals = np.array([v for _, v in want.values()], float)
    for x, v in want.values():                                  # (5.9)/(5.23)
        assert float(tv_sampled_q(ss, jnp.asarray(x))) == min(
            vv for xx, vv in want.values() if np.allclose(xx, x))
        del v
    assert np.isinf(float(tv_sampled_q(ss, jnp.array([100.0, 100.0]))))
    for _ in range(5):                                          # (5.11)/(5.24) vs linprog
        lam = rng.dirichlet(np.ones(len(pts)))
        x = lam @ pts
        ref = linprog(vals, A_eq=np.vstack([pts.T, np.ones(len(pts))]),
                      b_eq=np.concatenate([x, [1.0]]), bounds=(0, None))
        got = tv_convex_q(ss, jnp.asarray(x))
        assert abs(float(got.value) - ref.fun) <= 1e-6 * (1 + abs(ref.fun))
    assert np.isinf(float(tv_convex_q(ss, jnp.array([100.0, 100.0])).value))


def test_goal_set_vertices_enter_when_a_window_reaches_the_end():
    rng = np.random.default_rng(3)
    goal = box_goal(jnp.array([-0.5, 0.0]), jnp.array([0.5, 0.0]))
    mem, trajs = _random_memory(rng, [8, 8], goal=goal)
    early = tv_safe_set(mem, 0, 3, 2, goal)
    late = tv_safe_set(mem, 6, 3, 2, goal)
    assert not np.any(np.asarray(early.mask)[-2:])          # window k = 0..2: not the end
    assert np.all(np.asarray(late.mask)[-2:])               # window 6..7 reaches T = 7
    np.testing.assert_allclose(np.asarray(late.points)[-2:], [[-0.5, 0.0], [0.5, 0.0]])
    np.testing.assert_allclose(np.asarray(late.values)[-2:], 0.0)


def test_reach_problems_find_feasible_and_reject_infeasible_targets():
    p = double_integrator()
    x0 = jnp.array([-10.0, 0.0])
    # reachable in 3 steps: the state after 3 steps of a = 0.5; unreachable: 5 m away
    xa = x0
    for _ in range(3):
        xa = p.f(xa, jnp.array([0.5]))
    lo = jnp.stack([xa, jnp.array([-5.0, 0.0])])
    r = solve_reach(p, 4, x0, lo, lo, jnp.array([3, 3]), jnp.zeros((4, 1)))
    assert bool(r.feasible[0]) and not bool(r.feasible[1])
    # statuses are the toolkit's NLPStatus codes; the unreachable target ends at a stationary
    # point of the violation (locally infeasible)
    assert int(r.status[0]) == NLPStatus.CONVERGED
    assert int(r.status[1]) == NLPStatus.INFEASIBLE
    xs = [x0]
    for k in range(3):
        xs.append(p.f(xs[-1], r.u[0, k]))
    np.testing.assert_allclose(np.asarray(xs[-1]), np.asarray(xa), atol=1e-8)
    assert np.all(np.abs(np.asarray(r.u[0])) <= 1.0)


def test_reach_respects_the_obstacle():
    p = dubins_obstacle()
    x, u = dubins_first_trajectory(p)
    assert len(x) - 1 == 39 and np.allclose(x[-1], [54, 0, 0], atol=1e-9)
    # from the start, the stored state 6 steps ahead is reachable (the stored inputs)
    r = solve_reach(p, 6, jnp.asarray(x[0]), jnp.asarray(x[6:7]), jnp.asarray(x[6:7]),
                    jnp.array([6]), jnp.asarray(u[:6]))
    assert bool(r.feasible[0])
    # a target inside the ellipse is never feasible
    inside = jnp.array([[27.0, -1.0, 0.0]])
    r = solve_reach(p, 6, jnp.asarray(x[10]), inside, inside, jnp.array([6]), jnp.asarray(u[10:16]))
    assert not bool(r.feasible[0])
    assert int(r.status[0]) in (NLPStatus.INFEASIBLE, NLPStatus.MAX_ITER)


def test_mixed_integer_step_solves_only_unmasked_candidates():
    """(5.12) by the cost-ordered search, without the masked slots of SS_{t+N,P}^{j-1,l}: the
    same argmin (lowest index among equal costs), cost and inputs as solving every slot
    (masked ones included) in one batch and masking the costs; with lm_batch = 1 exactly the
    valid candidates up to the chosen one in (cost, index) order are solved, and any
    lm_batch gives the same plan."""
    from jlmpc.timevarying import TVLMPC, mixed_integer_step

    p = dataclasses.replace(dubins_obstacle(), reachable=None)    # every candidate solved
    x, u = dubins_first_trajectory(p)
    mem = add_iteration(empty_memory(3, len(x), p.n, p.m), indicator_cost(p.goal), x, u)
    N, pol = 6, TVLMPC(p, N=6, P=8, num_iterations=2)
    for t in (0, 30, 36):     # masked: the second iteration's slots (not stored); at 36 the
        ss = tv_safe_set(mem, t + N, 8, 2, p.goal)   # window past the end (x_T only)
        if t == 0:                                   # holes before the chosen candidate
            ss = ss._replace(mask=ss.mask.at[jnp.array([0, 2])].set(False))
        mask = np.asarray(ss.mask)
        assert 0 < mask.sum() <= 8
        guess = np.asarray(u[t:t + N]) if t + N <= len(u) else np.zeros((N, p.m))
        plan = mixed_integer_step(pol, ss, x[t], guess)
        lo = jnp.concatenate([jnp.broadcast_to(p.goal.lo, (N, p.n)), ss.points])
        hi = jnp.concatenate([jnp.broadcast_to(p.goal.hi, (N, p.n)), ss.points])
        arr = jnp.concatenate([jnp.arange(1, N + 1), jnp.full((len(mask),), N)])
        r = solve_reach(p, N, jnp.asarray(x[t]), lo, hi, arr, jnp.asarray(guess))
        cost = np.r_[np.arange(1, N + 1), N + np.asarray(ss.values)]
        valid = np.r_[np.ones(N, bool), mask]
        c = np.where(np.asarray(r.feasible) & valid, cost, np.inf)
        b = int(np.argmin(c))
        assert plan.feasible and plan.cost == c[b] and plan.detail == f"{plan.kind} {b}"
        want = np.asarray(r.u[b]) if b >= N else np.where(np.arange(N)[:, None] <= b,
                                                          np.asarray(r.u[b]), 0.0)
        np.testing.assert_allclose(plan.u, want, rtol=0, atol=1e-12)
        rank = np.lexsort((np.arange(len(cost)), cost))          # (cost, index) order
        before = rank[valid[rank]]
        assert plan.problems == int(np.flatnonzero(before == b)[0]) + 1
        assert plan.candidates == N + int(mask.sum())
        for batch in (3, 64):
            other = mixed_integer_step(dataclasses.replace(pol, lm_batch=batch), ss, x[t],
                                       guess)
            assert (other.cost, other.detail) == (plan.cost, plan.detail)
            np.testing.assert_allclose(other.u, plan.u, rtol=0, atol=1e-12)
            assert plan.problems <= other.problems <= plan.candidates
    with pytest.raises(ValueError, match="'lm_batch'"):
        TVLMPC(p, N=6, lm_batch=0)


def test_reachability_bound_leaves_the_mixed_integer_step_unchanged():
    """`MinTimeProblem.reachable` (the Dubins bound of (4.26b)) rules out only infeasible
    candidates: along a learned closed loop every step's plan (cost, choice, inputs) equals
    the plan that solves every candidate, with fewer FTOCPs solved; a state from which no
    candidate is reachable gives an infeasible plan with no problem solved."""
    from jlmpc.timevarying import TVLMPC, mixed_integer_step

    p = dubins_obstacle()
    p0 = dataclasses.replace(p, reachable=None)
    x, u = dubins_first_trajectory(p)
    mem = add_iteration(empty_memory(3, len(x), p.n, p.m), indicator_cost(p.goal), x, u)
    N = 6
    pol, pol0 = TVLMPC(p, N=N, P=8, num_iterations=1), TVLMPC(p0, N=N, P=8, num_iterations=1)
    fewer = 0
    for t in (0, 5, 12, 20, 30):
        ss = tv_safe_set(mem, t + N, 8, 1, p.goal)
        guess = np.asarray(u[t:t + N]) if t + N <= len(u) else np.zeros((N, p.m))
        a, b = mixed_integer_step(pol, ss, x[t], guess), mixed_integer_step(pol0, ss, x[t], guess)
        assert a.feasible and (a.cost, a.kind, a.detail) == (b.cost, b.kind, b.detail)
        np.testing.assert_array_equal(a.u, b.u)
        assert a.candidates == b.candidates and a.problems <= b.problems
        fewer += b.problems - a.problems
    assert fewer > 0
    ss = tv_safe_set(mem, N, 8, 1, p.goal)
    far = np.array([-500.0, 0.0, 0.0])                     # 554 m from everything: 6 steps
    plan = mixed_integer_step(pol, ss, far, np.zeros((N, p.m)))
    assert not plan.feasible and plan.problems == 0 and "unreachable" in plan.detail
