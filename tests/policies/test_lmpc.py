"""MPC (3.2) against the closed-form LQR; LMPC (4.16), (4.19) properties (Theorems 1-2)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from jlmpc.costs import quadratic_cost
from jlmpc.examples import clqr_problem
from jlmpc.ftocp import TerminalHull, TerminalSet, build_ftocp
from jlmpc.learning import LinearProblem, learn, run_closed_loop
from jlmpc.policies import MPC, ConvexLMPC, MixedIntegerLMPC
from jlmpc.sets import box
from jlmpc.solvers import Status, solve_qp
from jlmpc.systems import linear_system
from jlmpc.terminals import terminal_hull

CLQR = clqr_problem()                  # (4.25)
DI = CLQR.system


def first_feasible(problem, x0, N=10, q_scale=0.01, backend="clarabel", goal_tol=1e-8):
    cost = quadratic_cost(q_scale * np.asarray(problem.cost.Q), problem.cost.R)
    mpc = MPC(problem.system, cost, problem.state_set, problem.input_set, N,
              TerminalSet(box(0.0, 0.0, dim=problem.system.n)))
    return run_closed_loop(mpc.host(backend).solve, problem, x0, goal_tol, 300)


@pytest.mark.parametrize("backend", ["clarabel", "osqp"])
def test_mpc_with_dare_terminal_cost_is_lqr(backend):
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 2))
    Q, R = np.diag([1.0, 2.0, 0.5]), np.diag([0.3, 1.0])
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    sys_ = linear_system(A, B)
    mpc = MPC(sys_, quadratic_cost(Q, R), box(-1e3, 1e3, dim=3), box(-1e3, 1e3, dim=2), 5,
              TerminalSet(box(-np.inf, np.inf, dim=3), P))
    host = mpc.host(backend)
    for x in rng.normal(size=(4, 3)):
        sol = host.solve(x)
        assert sol.ok
        np.testing.assert_allclose(sol.u0, -K @ x, atol=1e-7)
        # the QP value is the LQR cost-to-go x'Px (4.5 solved in closed form)
        assert sol.obj == pytest.approx(x @ P @ x, rel=1e-7)


def test_pure_mpc_policy_under_jit_and_vmap_equals_host():
    mpc = MPC(DI, CLQR.cost, CLQR.state_set, CLQR.input_set, 4)
    xs = np.array([[-10.0, 2.0], [3.0, -1.0], [14.0, 0.5]])
    host = mpc.host("clarabel")
    u, info = jax.jit(jax.vmap(lambda x: mpc(x, backend="clarabel")))(jnp.asarray(xs))
    for k, x in enumerate(xs):
        np.testing.assert_allclose(u[k], host.solve(x).u0, atol=1e-8)
        assert int(info[0][k]) == Status.SOLVED


def test_ftocp_solution_satisfies_its_constraints():
    mem_x0 = np.array([-15.0, 1.0])
    traj, _, fail = first_feasible(CLQR, mem_x0)
    assert fail is None
    res = learn(CLQR, mem_x0, traj, 3, 0)
    hull = terminal_hull(res.memory, goal=np.zeros(2), prune=False)
    qp, lay = build_ftocp(DI, CLQR.cost, CLQR.state_set, CLQR.input_set, 3,
                          jnp.array([-12.0, 2.0]), hull)
    r = solve_qp(*qp, backend="clarabel")
    assert r.status == Status.SOLVED
    X, U, lam = lay.states(r.x), lay.inputs(r.x), lay.multipliers(r.x)
    np.testing.assert_allclose(X[0], [-12.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(X[1:], X[:-1] @ np.asarray(DI.A).T + U @ np.asarray(DI.B).T,
                               atol=1e-8)
    assert np.abs(U).max() <= 5 + 1e-8 and np.abs(X).max() <= 15 + 1e-8
    mask = np.asarray(hull.mask)
    assert lam.min() > -1e-9 and abs(lam.sum() - 1) < 1e-9 and np.abs(lam[~mask]).max() < 1e-9
    np.testing.assert_allclose(lam @ np.asarray(hull.points), X[-1], atol=1e-8)


@pytest.mark.parametrize("x0", [[-15.0, 1.0], [-15.0, 0.0]])
def test_convex_lmpc_on_clqr_improves_and_converges(x0):
    x0 = np.array(x0)
    traj, _, fail = first_feasible(CLQR, x0)
    assert fail is None
    res = learn(CLQR, x0, traj, 3, 6)
    assert res.ok, res.failure
    J = res.iteration_cost
    assert np.all(np.diff(J) <= 1e-9 * J[:-1])
    assert J[-1] < J[0]
    # pruning the hull is exact: from every state of the last closed loop, the FTOCP with
    # the pruned hull has the same value and first input as with every stored state
    lmpc = ConvexLMPC(DI, CLQR.cost, CLQR.state_set, CLQR.input_set, 3)
    pruned = lmpc.host(terminal_hull(res.memory, goal=np.zeros(2), prune=True), "clarabel")
    full = lmpc.host(terminal_hull(res.memory, goal=np.zeros(2), prune=False), "clarabel")
    assert int(np.asarray(pruned.layout.K)) < int(np.asarray(full.layout.K))
    scale = float(J[0])      # qhull's precision is relative to the extent of the data
    for x in res.trajectories[-1].x[:-1]:
        a, b = pruned.solve(x), full.solve(x)
        assert a.ok and b.ok
        assert a.obj == pytest.approx(b.obj, rel=1e-8, abs=1e-10 * scale)
        # inputs move with the value at near-degenerate states; a wrongly dropped vertex
        # would move them by O(0.1)
        np.testing.assert_allclose(a.u0, b.u0, atol=1e-5)


def stabilisable_systems():
    @st.composite
    def draw(draw_):
        a = draw_(st.lists(st.floats(-1.2, 1.2), min_size=4, max_size=4))
        b = draw_(st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2))
        x0 = draw_(st.lists(st.floats(-4.0, 4.0), min_size=2, max_size=2))
        return np.array(a).reshape(2, 2), np.array(b).reshape(2, 1), np.array(x0)
    return draw()


#: Found by this test on 2026-12-18 (random examples): a controllable, open-loop unstable
#: system whose second closed loop (N = 2) stalls at |x| = 1.03e-3, just outside the goal
#: |x|^2 <= 1e-6, and never reaches it. The stored closed loops end within the goal
#: tolerance, not at x_F: the last stored state x_L has no stored successor, and with this A
#: its rest successor A x_L leaves CS^j, so the tail of CS^j is not control invariant and
#: Theorems 1-2's proof (every stored trajectory continues to x_F) does not apply. With
#: goal_tol 1e-10, or N = 4, the same system passes. docs/ARCHITECTURE.md, "The goal is a
#: safe point of cost 0".
STALLS = (np.array([[0.0, 1.0], [0.875, -0.5]]), np.array([[-0.125], [-0.4375]]),
          np.array([0.0, 1.0]))


# derandomize: the same examples in every run (CI included); a new system found by a random
# run belongs in an @example, as STALLS
@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(stabilisable_systems())
@example(STALLS).xfail(raises=AssertionError, reason="the stored tail is not control "
                       "invariant (STALLS); the loop stalls outside the goal")
def test_convex_lmpc_recursive_feasibility_and_non_increasing_cost(data):
    A, B, x0 = data
    ctrb = np.column_stack([B, A @ B])
    assume(abs(np.linalg.det(ctrb)) > 0.2)              # controllable, not ill-conditioned
    assume(np.linalg.norm(x0) > 0.5)
    problem = LinearProblem(linear_system(A, B), quadratic_cost(np.eye(2), np.eye(1)),
                            box(-10.0, 10.0, dim=2), box(-2.0, 2.0, dim=1))
    traj, _, fail = first_feasible(problem, x0, N=8, q_scale=0.05, goal_tol=1e-6)
    assume(fail is None)
    res = learn(problem, x0, traj, 2, 2, max_steps=400, goal_tol=1e-6)
    assert res.ok, res.failure                            # Theorem 1: feasible at every step
    J = res.iteration_cost
    assert np.all(np.diff(J) <= 1e-7 * J[:-1]), J        # Theorem 2: non-increasing


def test_mixed_integer_lmpc_is_exact_and_improves():
    problem = CLQR
    x0 = np.array([-6.0, 1.0])
    traj, _, fail = first_feasible(problem, x0, N=6)
    res = learn(problem, x0, traj, 2, 3, method="mixed-integer", goal_tol=1e-6)
    assert res.ok, res.failure
    J = res.iteration_cost
    assert np.all(np.diff(J) <= 1e-9 * J[:-1])
    # at one state: the MI value is the least, over stored states s_i, of the FTOCP with
    # x_N = s_i plus J_i (brute force with Clarabel); and at least the convex LMPC value
    mi = MixedIntegerLMPC(problem.system, problem.cost, problem.state_set, problem.input_set, 2)
    host = mi.host(res.memory, goal=np.zeros(2), backend="clarabel")
    x = np.array([-4.0, 2.0])
    sol = host.solve(x)
    best = np.inf
    for p, v in zip(host.points, host.values):
        from jlmpc.ftocp import TerminalPoint
        qp, _ = build_ftocp(DI, problem.cost, problem.state_set, problem.input_set, 2,
                            jnp.asarray(x), TerminalPoint(jnp.asarray(p)))
        r = solve_qp(*qp, backend="clarabel")
        if r.status == Status.SOLVED:
            best = min(best, r.obj + v)
    assert sol.obj == pytest.approx(best, rel=1e-7)
    cvx = ConvexLMPC(problem.system, problem.cost, problem.state_set, problem.input_set, 2)
    hull = terminal_hull(res.memory, goal=np.zeros(2))
    assert cvx.host(hull, "clarabel").solve(x).obj <= sol.obj + 1e-9


def test_terminal_hull_masks_padding():
    traj, _, _ = first_feasible(CLQR, np.array([-15.0, 1.0]))
    res = learn(CLQR, np.array([-15.0, 1.0]), traj, 3, 0)
    h = terminal_hull(res.memory, goal=np.zeros(2), prune=True)
    assert isinstance(h, TerminalHull)
    K = h.points.shape[0]
    assert K & (K - 1) == 0 and int(np.asarray(h.mask).sum()) <= traj.x.shape[0] + 1


def test_mixed_integer_reports_an_uncertified_minimum():
    """A candidate that fails (not infeasible) must not be silently skipped."""
    from jlmpc.solvers import ClarabelSettings

    x0 = np.array([-6.0, 1.0])
    traj, _, _ = first_feasible(CLQR, x0, N=6)
    res = learn(CLQR, x0, traj, 2, 0, goal_tol=1e-6)
    mi = MixedIntegerLMPC(CLQR.system, CLQR.cost, CLQR.state_set, CLQR.input_set, 2)
    host = mi.host(res.memory, goal=np.zeros(2), backend="clarabel",
                   settings=ClarabelSettings(max_iter=2))
    sol = host.solve(np.array([-4.0, 2.0]))
    assert sol.status in (Status.MAX_ITER, Status.SOLVED_INACCURATE) and not sol.ok
