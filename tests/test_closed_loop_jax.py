"""Fully jitted, vmapped closed loops on the JAX QP backend (jlmpc.closed_loop) against the
same closed loops run one by one on the host with Clarabel."""

from __future__ import annotations

import ast
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jlmpc import closed_loop as cl
from jlmpc.costs import quadratic_cost
from jlmpc.policies import MPC
from jlmpc.sets import box
from jlmpc.solvers import Status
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
    policy, factor = cl.mpc_policy(mpc, calibration_states=X0[:4])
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


def test_rollouts_does_not_import_jlmpc():
    for path in Path("rollouts").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                assert not any(a.name.split(".")[0] == "jlmpc" for a in node.names), path
            elif isinstance(node, ast.ImportFrom):
                assert (node.module or "").split(".")[0] != "jlmpc", path


def test_policy_argument_validation():
    system = LinearSystem(np.eye(2), np.ones((2, 1)))
    mpc = MPC(system, quadratic_cost(np.eye(2), np.eye(1)), box(-1.0, 1.0, dim=2),
              box(-1.0, 1.0, dim=1), 3)
    import pytest

    with pytest.raises(ValueError, match="'calibration_states'"):
        cl.mpc_policy(mpc, calibration_states=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="'steps'"):
        cl.batched_closed_loop(system, lambda x: (jnp.zeros(1), None), 0)
