"""Fully jitted, vmapped closed loops on the JAX QP backend (jlmpc.closed_loop) against the
same closed loops run one by one on the host with Clarabel."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc import closed_loop as cl
from jlmpc.costs import quadratic_cost
from jlmpc.policies import MPC
from jlmpc.sets import box
from jlmpc.solvers import EqualityEliminated, Status
from jlmpc.systems import LinearSystem


def _host_cost(solve, A, B, Q, R, x0, steps, tol):
    x, J = np.asarray(x0, float), 0.0
    for _ in range(steps):
        if x @ x <= tol:
            break
        sol = solve(x)
        assert sol.status == Status.SOLVED
        u = np.asarray(sol.u0, float)
        J += x @ Q @ x + u @ R @ u
        x = A @ x + B @ u
    if x @ x <= tol:
        J += x @ Q @ x
    return J


def test_batched_mpc_closed_loop_matches_clarabel_loop():
    """vmap over initial states of one lax.scan, shared factor: the realised cost of every
    closed loop equals the host Clarabel loop's within 1e-6 (relative), with input bounds
    active along the way."""
    A, B = np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]])
    Q, R = np.eye(2), np.eye(1)
    system = LinearSystem(A, B)
    mpc = MPC(system, quadratic_cost(Q, R), box(-10.0, 10.0, dim=2), box(-1.0, 1.0, dim=1), 6)
    X0 = np.random.default_rng(0).uniform([-4.0, -1.5], [4.0, 1.5], (8, 2))
    policy, _ = cl.mpc_policy(mpc, calibration_states=X0[:4])
    steps, tol = 20, 1e-8
    run = cl.batched_closed_loop(system, policy, steps, cl.goal_test(np.zeros(2), tol))
    r = run(jnp.asarray(X0))
    assert r.x.shape == (8, steps + 1, 2) and r.info.status.shape == (8, steps)
    active = ~np.asarray(r.done[:, :-1])
    assert np.all(np.asarray(r.info.status)[active] == Status.SOLVED)
    assert np.any(np.abs(np.asarray(r.u)[active]) > 1.0 - 1e-9)  # an input saturates
    J = np.asarray(cl.iteration_costs(mpc.cost, r))
    host = mpc.host("clarabel")
    for b in range(X0.shape[0]):
        Jh = _host_cost(host.solve, A, B, Q, R, X0[b], steps, tol)
        assert abs(J[b] - Jh) <= 1e-6 * max(1.0, abs(Jh)), (b, J[b], Jh)
    # the whole batch is one compiled program: a second call with new states does not retrace
    size = run._cache_size()
    run(jnp.asarray(X0 * 0.5))
    assert run._cache_size() == size


def test_policy_argument_validation():
    system = LinearSystem(np.eye(2), np.ones((2, 1)))
    mpc = MPC(system, quadratic_cost(np.eye(2), np.eye(1)), box(-1.0, 1.0, dim=2),
              box(-1.0, 1.0, dim=1), 3)
    import pytest

    with pytest.raises(ValueError, match="'calibration_states'"):
        cl.mpc_policy(mpc, calibration_states=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="'steps'"):
        cl.batched_closed_loop(system, lambda x: (jnp.zeros(1), None), 0)


def _clqr_memory():
    """Three saturated linear-feedback closed loops of the CLQR double integrator to the
    origin (feasible, so their states and cost-to-go define a valid convex safe set (4.8)
    and Q-function (4.14))."""
    from jlmpc.memory import add_iteration, empty_memory

    A, B = np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]])
    K = np.array([[0.4, 1.1]])
    cost = quadratic_cost(np.eye(2), np.eye(1))
    mem = empty_memory(3, 80, 2, 1, dtype=jnp.float64)
    for x0 in ([-12.0, 1.0], [10.0, -2.0], [-4.0, 3.5]):
        xs, us = [np.array(x0)], []
        for _ in range(79):
            u = np.clip(-K @ xs[-1], -5.0, 5.0)
            us.append(u)
            xs.append(A @ xs[-1] + B @ u)
        assert np.all(np.abs(xs) <= 15.0) and xs[-1] @ xs[-1] < 1e-8
        mem = add_iteration(mem, cost, np.array(xs), np.array(us))
    return mem, cost


def test_epigraph_terminal_is_the_hull_terminal():
    """(4.19) with the hull in facet form (TerminalEpigraph) has the K-multiplier form's
    optimal value and first input (Clarabel on both), and the batched JAX closed loops on it
    (the reduced interior point; engine "batch" and "vmap" alike) reproduce the host
    Clarabel loops on the hull form."""
    from jlmpc.policies import ConvexLMPC
    from jlmpc.terminals import terminal_epigraph, terminal_hull

    mem, cost = _clqr_memory()
    system = LinearSystem(np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]]))
    lmpc = ConvexLMPC(system, cost, box(-15.0, 15.0, dim=2), box(-5.0, 5.0, dim=1), 3)
    hull = terminal_hull(mem, np.zeros(2))
    epi = terminal_epigraph(hull)
    assert epi.G.shape[0] >= 3 and epi.H.shape[0] >= 3
    host_hull, host_epi = lmpc.host(hull, "clarabel"), lmpc.host(epi, "clarabel")
    pts = np.asarray(mem.flat()[0])[np.asarray(mem.flat()[2])]
    rng = np.random.default_rng(0)
    X0 = np.einsum("bk,bkn->bn", rng.dirichlet(np.ones(3), 12), pts[rng.integers(0, len(pts),
                                                                              (12, 3))])
    for x in X0:
        a, b = host_hull.solve(x), host_epi.solve(x)
        assert a.status == b.status == Status.SOLVED
        assert abs(a.obj - b.obj) <= 1e-7 * max(1.0, abs(a.obj)), (a.obj, b.obj)
        # the inputs are fixed by the objective only to ~sqrt(Clarabel's gap tolerance 1e-10)
        np.testing.assert_allclose(b.u0, a.u0, atol=3e-5)
    steps, tol = 40, 1e-8
    policy, state = cl.lmpc_policy(lmpc, epi, backend="jax-ipm")
    assert isinstance(state.solver, EqualityEliminated)  # the dynamics and x0 rows eliminated
    assert state.data.red.Z.shape[1] == 4  # the interior point iterates on u_0..u_2 and t
    goal = cl.goal_test(np.zeros(2), tol)
    rb = cl.batched_closed_loop(system, policy, steps, goal)(jnp.asarray(X0))
    rv = cl.batched_closed_loop(system, policy, steps, goal, engine="vmap")(jnp.asarray(X0))
    np.testing.assert_allclose(rb.x, rv.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(rb.info.iterations, rv.info.iterations)
    J = np.asarray(cl.iteration_costs(cost, rb))
    A, B = np.asarray(system.A), np.asarray(system.B)
    for b in range(X0.shape[0]):
        Jh = _host_cost(host_hull.solve, A, B, np.eye(2), np.eye(1), X0[b], steps, tol)
        assert abs(J[b] - Jh) <= 1e-6 * max(1.0, abs(Jh)), (b, J[b], Jh)


def test_engine_validation():
    import pytest

    system = LinearSystem(np.eye(2), np.ones((2, 1)))
    with pytest.raises(ValueError, match="'engine'"):
        cl.batched_closed_loop(system, lambda x: (x[:1], None), 3, engine="fast")
    with pytest.raises(ValueError, match="batched form"):
        cl.batched_closed_loop(system, lambda x: (x[:1], None), 3, engine="batch")


@pytest.mark.slow  # ~17 s (CI budget): `chunk=` is an option; the engine itself is checked by
# default against the host Clarabel loop above
def test_chunked_batch_engine_equals_full_batch():
    """Solving only the unfinished loops' FTOCPs, a few at a time, gives the same loops."""
    A, B = np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]])
    system = LinearSystem(A, B)
    mpc = MPC(system, quadratic_cost(np.eye(2), np.eye(1)), box(-10.0, 10.0, dim=2),
              box(-1.0, 1.0, dim=1), 5)
    X0 = np.random.default_rng(1).uniform([-3.0, -1.0], [3.0, 1.0], (11, 2))
    X0[:3] = 0.0  # already at the goal: never solved with chunks
    policy, _ = cl.mpc_policy(mpc, calibration_states=X0[3:6])
    goal = cl.goal_test(np.zeros(2), 1e-6)
    full = cl.batched_closed_loop(system, policy, 25, goal)(jnp.asarray(X0))
    part = cl.batched_closed_loop(system, policy, 25, goal, chunk=4)(jnp.asarray(X0))
    np.testing.assert_allclose(part.x, full.x, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(part.done, full.done)
    active = ~np.asarray(full.done[:, :-1])
    np.testing.assert_array_equal(np.asarray(part.info.iterations)[active],
                                  np.asarray(full.info.iterations)[active])
    assert np.all(np.asarray(part.info.iterations)[:3] == 0)  # finished loops not solved
