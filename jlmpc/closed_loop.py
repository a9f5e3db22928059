"""Fully jitted, batched closed loops with the JAX QP backend (issue 3, item 4).

The policy is a pure function x [n] -> (u [m], info) that solves the FTOCP with the JAX
ADMM from a factor computed ONCE (P and A of the FTOCP do not depend on the state: only the
initial-state rows of l, u do), so under `vmap` over initial states every closed loop of the
batch shares the scaled KKT matrices and the explicit x-update (see docs/JAX_QP.md). The
closed loop itself is `rollouts.rollout` (one `lax.scan` with a done mask); `rollouts` does
not import `jlmpc`, the policy closure is built here.

    policy, factor = lmpc_policy(ConvexLMPC(...), hull, calibration_states=X0[:8])
    run = batched_closed_loop(system, policy, steps=50, goal=goal_test(x_F, 1e-8))
    rollouts = run(X0)        # X0 [B, n]: Rollout with leading axis B, one jitted call
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.ftocp import Layout, TerminalHull
from jlmpc.solvers import _jax_backend as jb
from rollouts.deterministic import Rollout, rollout, trajectory_cost

__all__ = ["PolicyInfo", "batched_closed_loop", "goal_test", "iteration_costs",
           "lmpc_policy", "mpc_policy"]


class PolicyInfo(NamedTuple):
    """Per step: QP status [] int32, iterations [] int32, QP objective []."""

    status: jax.Array
    iterations: jax.Array
    obj: jax.Array


def _policy_from_qp(qp, lay: Layout, settings, calibration_states):
    n = lay.n
    P, q, A, l, u = qp
    settings = settings or jb.JaxQPSettings()
    Pn, An, ln, un = (np.asarray(jax.device_get(a)) for a in (P, A, l, u))
    structure = jb.qp_structure(Pn, An, ln, un)
    if calibration_states is None:
        calibration_states = np.zeros((1, n))
    Xc = jnp.asarray(calibration_states, jnp.result_type(P))
    if Xc.ndim != 2 or Xc.shape[1] != n:
        raise ValueError(f"argument 'calibration_states' must have shape (k, {n}), "
                         f"got {tuple(Xc.shape)}")
    Lc = jnp.broadcast_to(l, (Xc.shape[0], l.shape[0])).at[:, :n].set(Xc)
    Uc = jnp.broadcast_to(u, (Xc.shape[0], u.shape[0])).at[:, :n].set(Xc)
    factor = jb.factorize(P, A, Lc, Uc, settings, structure, q=q)

    def policy(x):
        lx = l.at[:n].set(x)
        ux = u.at[:n].set(x)
        r = jb.solve(factor, q, lx, ux)
        return lay.inputs(r.x)[0], PolicyInfo(r.status, r.iterations, r.obj)

    return policy, factor


def lmpc_policy(lmpc, terminal: TerminalHull, settings: jb.JaxQPSettings | None = None,
                calibration_states=None):
    """The convex LMPC (4.19) policy on the JAX backend, for a fixed terminal hull.

    lmpc: `jlmpc.policies.ConvexLMPC`; terminal: `TerminalHull` (fixed padded shape, e.g.
    `terminal_hull(memory, goal, prune=False)`); calibration_states [k, n]: states whose
    FTOCPs choose the shared rho (default: the origin). Returns (policy, factor) with
    policy(x [n]) -> (u [m], PolicyInfo): pure, runs under jit/vmap/scan; u is NaN where
    the QP was not solved."""
    qp, lay = lmpc.qp(jnp.zeros(lmpc.system.n), terminal)
    return _policy_from_qp(qp, lay, settings, calibration_states)


def mpc_policy(mpc, settings: jb.JaxQPSettings | None = None, calibration_states=None):
    """The MPC (3.2)-(3.3) policy on the JAX backend (see `lmpc_policy`)."""
    qp, lay = mpc.qp(jnp.zeros(mpc.system.n))
    return _policy_from_qp(qp, lay, settings, calibration_states)


def goal_test(goal, tol: float) -> Callable:
    """x -> |x - goal|_2^2 <= tol (task completion, Section 4.6.1)."""
    goal = jnp.asarray(goal)

    def reached(x):
        d = x - goal.astype(x.dtype)
        return d @ d <= tol

    return reached


def batched_closed_loop(system, policy: Callable, steps: int,
                        goal: Callable | None = None) -> Callable:
    """A jitted function X0 [B, n] -> Rollout (leading axis B): `steps` steps of
    x+ = system.step(x, u) under `policy`, one `lax.scan` per closed loop, vmapped."""
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"batched_closed_loop: argument 'steps' must be a positive int, "
                         f"got {steps!r}")

    def one(x0):
        return rollout(system.step, policy, x0, steps, goal)

    return jax.jit(jax.vmap(one))


def iteration_costs(stage_cost: Callable, r: Rollout):
    """[B]: the realised cost of each closed loop of a batched Rollout (`trajectory_cost`)."""
    return jax.vmap(lambda rr: trajectory_cost(stage_cost, rr))(r)
