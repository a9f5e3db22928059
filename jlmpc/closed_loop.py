"""Fully jitted, batched closed loops with the JAX QP backend (issue 3, item 4).

The policy is a pure function x [n] -> (u [m], info) that solves the FTOCP with a JAX solver
from a state (`jlmpc.solvers.init`: scaling, factor, rho) computed ONCE (P and A of the
FTOCP do not depend on the state: only the initial-state rows of l, u do), so under `vmap`
over initial states every closed loop of the batch shares the scaled KKT matrices and the
explicit x-update (see docs/JAX_QP.md). The
closed loop itself is `rollouts.rollout` (one `lax.scan` with a done mask); `rollouts` does
not import `jlmpc`, the policy closure is built here.

    policy, state = lmpc_policy(ConvexLMPC(...), hull, calibration_states=X0[:8])
    run = batched_closed_loop(system, policy, steps=50, goal=goal_test(x_F, 1e-8))
    rollouts = run(X0)        # X0 [B, n]: Rollout with leading axis B, one jitted call

The policies built here also have a batched form, `policy.batch(X [B, n])`, which solves the
B FTOCPs of a time step with `solve_batch` (batch-last, slow problems compacted); by default
`batched_closed_loop` then runs ONE `lax.scan` over time whose body is that batched solve
(`rollouts.rollout_batch`) instead of a `vmap` of per-loop scans, so a step costs the sum of
its problems' iterations, not B x the slowest. The two give the same closed loops.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.ftocp import Layout, TerminalHull, set_initial_state
from jlmpc.solvers import (
    IPM,
    EqualityEliminated,
    IPMSettings,
    JaxQPSettings,
    init,
    qp_structure,
    solve,
    solve_batch,
    usable,
)
from rollouts.deterministic import Rollout, rollout, rollout_batch, trajectory_cost

__all__ = ["PolicyInfo", "QPPolicy", "batched_closed_loop", "goal_test", "iteration_costs",
           "lmpc_policy", "mpc_policy"]


class PolicyInfo(NamedTuple):
    """Per step: QP status [] int32, iterations [] int32, QP objective []."""

    status: jax.Array
    iterations: jax.Array
    obj: jax.Array


class QPPolicy:
    """x [n] -> (u [m], PolicyInfo): the FTOCP solved from the shared solver `state` (pure;
    runs under jit/vmap/scan); `batch(X [B, n])` -> (U [B, m], PolicyInfo [B]) solves B of
    them with `solve_batch`. u is NaN where the QP's status is not `usable`."""

    def __init__(self, state, q, l, u, lay: Layout):
        self.state, self.q, self.l, self.u, self.lay = state, q, l, u, lay

    def _input(self, r, first):
        u0 = first(self.lay.inputs(r.x))
        ok = usable(r.status)
        return jnp.where(ok[..., None] if jnp.ndim(ok) else ok, u0, jnp.nan)

    def __call__(self, x):
        r = solve(self.state, self.q, *set_initial_state(self.l, self.u, x))
        return self._input(r, lambda U: U[0]), PolicyInfo(r.status, r.iterations, r.obj)

    def batch(self, X):
        L, U = set_initial_state(self.l, self.u, X)
        r = solve_batch(self.state, self.q, L, U)
        return self._input(r, lambda U: U[:, 0]), PolicyInfo(r.status, r.iterations, r.obj)


_BACKENDS = ("jax", "jax-ipm")


def _policy_from_qp(qp, lay: Layout, settings, calibration_states, backend="jax"):
    n = lay.n
    P, q, A, l, u = qp
    if backend not in _BACKENDS:
        raise ValueError(f"argument 'backend' must be one of {_BACKENDS}, got {backend!r}")
    Pn, An, ln, un = (np.asarray(jax.device_get(a)) for a in (P, A, l, u))
    if calibration_states is None:
        calibration_states = np.zeros((1, n))
    Xc = jnp.asarray(calibration_states, jnp.result_type(P))
    if Xc.ndim != 2 or Xc.shape[1] != n:
        raise ValueError(f"argument 'calibration_states' must have shape (k, {n}), "
                         f"got {tuple(Xc.shape)}")
    structure = qp_structure(Pn, An, ln, un)     # the x0 rows: l = u, equalities
    if backend == "jax-ipm":
        # the interior point on the null space of the equalities; without them in the normal
        # equations only the tiny primal regularisation is left, and refinement changed the
        # ch4-clqr closed-loop costs by 1e-9 while costing 40% of the time
        ipm = IPM(settings or IPMSettings(refine_iters=0))
        solver = EqualityEliminated(ipm) if structure.eq_full_rank else ipm
        state = init(solver, P, A, structure=structure)  # no calibration: nothing to tune
        return QPPolicy(state, q, l, u, lay), state
    Lc, Uc = set_initial_state(l, u, Xc)
    state = init("jax", P, A, Lc, Uc, q, settings=settings or JaxQPSettings(),
                 structure=structure)
    return QPPolicy(state, q, l, u, lay), state


def lmpc_policy(lmpc, terminal: TerminalHull, settings=None, calibration_states=None,
                backend: str = "jax"):
    """The convex LMPC (4.19) policy on the JAX backend, for a fixed terminal hull.

    lmpc: `jlmpc.policies.ConvexLMPC`; terminal: `TerminalHull` (fixed padded shape, e.g.
    `terminal_hull(memory, goal, prune=False)`) or its facet form `TerminalEpigraph`
    (`terminal_epigraph(hull)`: the same policy, a much smaller QP); calibration_states
    [k, n]: states whose FTOCPs choose the shared rho (default: the origin); backend "jax"
    (the ADMM, settings a `JaxQPSettings`) or "jax-ipm" (the interior point on the null
    space of the equality rows, `EqualityEliminated(IPM(...))`, settings an `IPMSettings`:
    accurate on the LP-like hull QPs where the ADMM is not). Returns (policy, state), policy a
    `QPPolicy`, state the `SolverState` it shares."""
    qp, lay = lmpc.qp(jnp.zeros(lmpc.system.n, jnp.result_type(lmpc.system.A)), terminal)
    return _policy_from_qp(qp, lay, settings, calibration_states, backend)


def mpc_policy(mpc, settings=None, calibration_states=None, backend: str = "jax"):
    """The MPC (3.2)-(3.3) policy on a JAX backend (see `lmpc_policy`)."""
    qp, lay = mpc.qp(jnp.zeros(mpc.system.n, jnp.result_type(mpc.system.A)))
    return _policy_from_qp(qp, lay, settings, calibration_states, backend)


def goal_test(goal, tol: float) -> Callable:
    """x -> |x - goal|_2^2 <= tol (task completion, Section 4.6.1)."""
    goal = jnp.asarray(goal)

    def reached(x):
        d = x - goal.astype(x.dtype)
        return d @ d <= tol

    return reached


def batched_closed_loop(system, policy: Callable, steps: int,
                        goal: Callable | None = None, engine: str = "auto",
                        chunk: int | None = None) -> Callable:
    """A jitted function X0 [B, n] -> Rollout (leading axis B): `steps` steps of
    x+ = system.step(x, u) under `policy`.

    engine: "batch" (one `lax.scan` over time around `policy.batch`, see the module
    docstring), "vmap" (`vmap` of one `lax.scan` per closed loop; any pure policy), or "auto"
    ("batch" when the policy has a batched form). chunk (engine "batch"): solve only the
    unfinished loops' FTOCPs, `chunk` at a time (`rollouts.rollout_batch`); finished loops'
    info entries are then zeros (masked by `done`)."""
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"batched_closed_loop: argument 'steps' must be a positive int, "
                         f"got {steps!r}")
    if engine not in ("auto", "batch", "vmap"):
        raise ValueError(f"batched_closed_loop: argument 'engine' must be 'auto', 'batch' or "
                         f"'vmap', got {engine!r}")
    has_batch = callable(getattr(policy, "batch", None))
    if engine == "batch" and not has_batch:
        raise ValueError("batched_closed_loop: engine 'batch' needs a policy with a batched "
                         f"form (policy.batch), got {type(policy).__name__}")
    if engine == "batch" or (engine == "auto" and has_batch):
        return jax.jit(lambda X0: rollout_batch(system.step, policy.batch, X0, steps, goal,
                                                chunk))

    def one(x0):
        return rollout(system.step, policy, x0, steps, goal)

    return jax.jit(jax.vmap(one))


def iteration_costs(stage_cost: Callable, r: Rollout):
    """[B]: the realised cost of each closed loop of a batched Rollout (`trajectory_cost`)."""
    return jax.vmap(lambda rr: trajectory_cost(stage_cost, rr))(r)
