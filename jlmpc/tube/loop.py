"""Closed loops of the robust LMPC (8.16) with Algorithm 2, and the learning loop.

* `HostTube`: the QP of one iteration set up once on a host solver (Clarabel); `step` is
  Algorithm 2 at one time step.
* `host_tube_loop`: one closed loop of (8.1) under (8.16) for a given disturbance sequence,
  storing the nominal trajectory (8.17)-(8.18); stops when the nominal state reaches the goal
  (or after `steps` steps when `stop_at_goal=False`).
* `learn_tube`: Section 8.4's learning loop: iteration 0 is a given nominal trajectory
  (Assumption 16, checked before any solve); each iteration rebuilds CS^j, Q^j from the
  stored nominal trajectories and runs one disturbed closed loop.
* `batched_tube_loop`: B closed loops on the JAX interior point, one `solve_batch` per time
  step inside one `lax.scan` (the Monte Carlo of Figure 8.3); the same closed loops as the
  host loop (tested).

A solve whose status is not `usable` is a failure: the host loops stop and report it; the
batched loop carries NaN from that member on and returns its statuses.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.learning import LinearProblem, Trajectory
from jlmpc.memory import Memory, add_iteration, empty_memory
from jlmpc.solvers import IPM, IPMSettings, Status, init, solve, solve_batch, usable
from jlmpc.tube.lmpc import TubeLMPC, feedback, tube_bounds
from jlmpc.tube.nominal import check_nominal_trajectory, nominal_terminal
from jlmpc.tube.tightening import TubeSets

__all__ = ["BatchedTubeLoops", "HostTube", "TubeLearning", "TubeLoop", "batched_tube_loop",
           "host_tube_loop", "learn_tube"]


class HostTube:
    """(8.14)/(8.15) with a fixed terminal block on a host solver (set up once)."""

    def __init__(self, lmpc: TubeLMPC, terminal, backend: str = "clarabel", settings=None):
        self.lmpc = lmpc
        self.qp, self.layout, self.bounds = lmpc.qp(terminal)
        self.state = init(backend, self.qp.P, self.qp.A, settings=settings)
        self.K = np.asarray(lmpc.sets.K)

    def solve(self, x, xbar_prev, ubar_prev, first: bool):
        """One QP: returns (Solution, xbar_{t|t} [n], ubar_{t|t} [m], ubar_{t-1|t} [m])."""
        n, m = self.lmpc.system.n, self.lmpc.system.m
        x = np.asarray(x, dtype=np.float64)
        xp = np.zeros(n) if xbar_prev is None else np.asarray(xbar_prev, dtype=np.float64)
        up = np.zeros(m) if ubar_prev is None else np.asarray(ubar_prev, dtype=np.float64)
        l, u = tube_bounds(self.bounds, x, xp, up, bool(first), xp=np)
        res = solve(self.state, self.qp.q, l, u)
        z = np.asarray(res.x)
        lay = self.layout
        return res, lay.states(z)[0], lay.inputs(z)[0], lay.previous_input(z)


class TubeLoop(NamedTuple):
    """One closed loop: the real states x [L+1, n] and inputs u [L, m] of (8.1); the nominal
    trajectory (8.17)-(8.18) xbar [L+1, n], ubar [L, m]; per-step QP status [L+1] (the QP
    at t = L gives xbar_L) and solve seconds [L+1]; failure (None or a message)."""

    x: np.ndarray
    u: np.ndarray
    xbar: np.ndarray
    ubar: np.ndarray
    status: np.ndarray
    solve_time: np.ndarray
    failure: str | None

    @property
    def nominal(self) -> Trajectory:
        return Trajectory(self.xbar, self.ubar)


def host_tube_loop(tube: HostTube, x_start, disturbances, goal=None, goal_tol: float = 1e-8,
                   stop_at_goal: bool = True) -> TubeLoop:
    """Algorithm 2 in closed loop with x+ = A x + B u + w_t, w_t = disturbances[t] ([T, n]).
    At most T steps; with stop_at_goal, stops at the first t with |xbar_t - x_F|^2 <=
    goal_tol (the QP at that t is solved: it chooses xbar_t)."""
    sysA = np.asarray(tube.lmpc.system.A, dtype=np.float64)
    sysB = np.asarray(tube.lmpc.system.B, dtype=np.float64)
    W = np.asarray(disturbances, dtype=np.float64)
    T, n = W.shape
    m = sysB.shape[1]
    goal = np.zeros(n) if goal is None else np.asarray(goal, dtype=np.float64)
    x = np.zeros((T + 1, n))
    u = np.zeros((T, m))
    xbar = np.zeros((T + 1, n))
    ubar = np.zeros((T, m))
    status = np.full(T + 1, int(Status.NOT_RUN), np.int32)
    stime = np.zeros(T + 1)
    x[0] = np.asarray(x_start, dtype=np.float64)
    xb_prev = ub_prev = None
    failure = None
    L = T
    for t in range(T + 1):
        t0 = time.perf_counter()
        res, xb, ub, u_prev = tube.solve(x[t], xb_prev, ub_prev, first=(t == 0))
        stime[t] = time.perf_counter() - t0
        status[t] = int(res.status)
        if not usable(res.status):
            failure = (f"host_tube_loop: the QP at t = {t} (x_t = {x[t]}) returned "
                       f"{Status(int(res.status)).name}")
            L = max(t - 1, 0)
            break
        xbar[t] = xb
        if t > 0:
            ubar[t - 1] = u_prev                           # (8.18)
        d = xb - goal
        if (stop_at_goal and float(d @ d) <= goal_tol) or t == T:
            L = t
            break
        u[t] = feedback(tube.K, x[t], xb, ub)               # (8.16)
        x[t + 1] = sysA @ x[t] + sysB @ u[t] + W[t]
        xb_prev, ub_prev = xb, ub
    return TubeLoop(x[: L + 1], u[:L], xbar[: L + 1], ubar[:L], status[: L + 1],
                    stime[: L + 1], failure)


@dataclass(frozen=True)
class TubeLearning:
    """What `learn_tube` returns: the stored nominal trajectories (iteration 0 first), their
    iteration costs J^j_{0->inf}(xbar_S^j) (Theorem 21), the real closed loops of iterations
    1.., the memory and `failure` (None or why the loop stopped early)."""

    nominal: list[Trajectory]
    iteration_cost: np.ndarray
    loops: list[TubeLoop]
    memory: Memory
    failure: str | None = None
    step_time: list[np.ndarray] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.failure is None


def learn_tube(problem: LinearProblem, sets: TubeSets, x_start, first_trajectory: Trajectory,
               N: int, iterations: int, disturbances, goal_tol: float = 1e-8,
               backend: str = "clarabel", settings=None, callback=None) -> TubeLearning:
    """Section 8.4: `iterations` LMPC iterations from x_S. disturbances [iterations, T, n]:
    the disturbance sequence of each iteration's closed loop (T bounds its length). The first
    trajectory is checked against Assumption 16 (tightened sets) before any solve.
    callback(j, TubeLoop) after each iteration."""
    n = problem.system.n
    check_nominal_trajectory(problem, sets, first_trajectory, x_start, goal_tol)
    W = np.asarray(disturbances, dtype=float)
    if W.ndim != 3 or W.shape[0] < iterations or W.shape[2] != n:
        raise ValueError(f"learn_tube: argument 'disturbances' must have shape "
                         f"({iterations}, T, {n}), got {W.shape}")
    if not np.all(np.asarray(sets.W.contains(W.reshape(-1, n), 1e-12))):
        raise ValueError("learn_tube: argument 'disturbances' has samples outside W")
    T = max(W.shape[1], len(first_trajectory.x)) + 1
    memory = empty_memory(iterations + 1, T, n, problem.system.m)
    memory = add_iteration(memory, problem.cost, first_trajectory.x, first_trajectory.u)
    lmpc = TubeLMPC(problem.system, problem.cost, sets, N)
    nominal, loops, times = [first_trajectory], [], []
    failure = None
    for j in range(1, iterations + 1):
        tube = HostTube(lmpc, nominal_terminal(memory, problem.goal), backend, settings)
        loop = host_tube_loop(tube, x_start, W[j - 1], problem.goal, goal_tol)
        if loop.failure is None and float(np.sum((loop.xbar[-1] - np.asarray(problem.goal))
                                                 ** 2)) > goal_tol:
            loop = loop._replace(failure=f"learn_tube: iteration {j}: the nominal state does "
                                         f"not reach the goal in {W.shape[1]} steps")
        if loop.failure is not None:
            failure = f"iteration {j}: {loop.failure}"
            warnings.warn(f"learn_tube stopped: {failure}", stacklevel=2)
            break
        memory = add_iteration(memory, problem.cost, loop.xbar, loop.ubar)
        nominal.append(loop.nominal)
        loops.append(loop)
        times.append(loop.solve_time)
        if callback is not None:
            callback(j, loop)
    J = np.asarray(memory.iteration_cost())[: len(nominal)]
    return TubeLearning(nominal, J, loops, memory, failure, times)


class BatchedTubeLoops(NamedTuple):
    """B closed loops of `steps` steps: x [B, steps+1, n], u [B, steps, m], xbar [B,
    steps+1, n], ubar [B, steps, m] (8.18), status [B, steps+1] and IPM iterations."""

    x: jax.Array
    u: jax.Array
    xbar: jax.Array
    ubar: jax.Array
    status: jax.Array
    iterations: jax.Array


def batched_tube_loop(lmpc: TubeLMPC, terminal, settings: IPMSettings | None = None):
    """A jitted function (X0 [B, n], W [B, steps, n]) -> BatchedTubeLoops: Algorithm 2 and
    (8.16) for B closed loops at once on the JAX interior point (one `solve_batch` per step,
    P and A shared: only the bounds depend on (x_t, xbar_{t-1}, ubar_{t-1|t-1})). The plain
    interior point classifies rows by l == u per solve, so (8.14) and (8.15) share one state.
    terminal: the facet form (`nominal_terminal(..., facets=True)`) keeps the QP small."""
    qp, lay, tb = lmpc.qp(terminal)
    state = init(IPM(settings or IPMSettings()), jnp.asarray(qp.P), jnp.asarray(qp.A))
    q = jnp.asarray(qp.q)
    tbj = type(tb)(*(jnp.asarray(a) for a in tb))
    K = jnp.asarray(lmpc.sets.K)
    A = jnp.asarray(lmpc.system.A)
    B = jnp.asarray(lmpc.system.B)
    bounds = jax.vmap(lambda x, xp, up, first: tube_bounds(tbj, x, xp, up, first),
                      in_axes=(0, 0, 0, None))

    def step_qp(x, xp, up, first):
        L, U = bounds(x, xp, up, first)
        r = solve_batch(state, q, L, U)
        z = r.x
        return r, lay.states(z)[:, 0], lay.inputs(z)[:, 0], lay.previous_input(z)

    @jax.jit
    def run(X0, W):
        X0 = X0.astype(q.dtype)
        W = W.astype(q.dtype)
        Bn, n = X0.shape
        m = B.shape[1]
        zeros_n, zeros_m = jnp.zeros((Bn, n), q.dtype), jnp.zeros((Bn, m), q.dtype)
        r0, xb0, ub0, _ = step_qp(X0, zeros_n, zeros_m, True)

        def advance(x, xb, ub, w):
            u = feedback(K, x, xb, ub)
            return u, x @ A.T + u @ B.T + w

        u0, x1 = advance(X0, xb0, ub0, W[:, 0])

        def body(carry, w):
            x, xb_prev, ub_prev = carry
            r, xb, ub, u_prev = step_qp(x, xb_prev, ub_prev, False)
            u, x_next = advance(x, xb, ub, w)
            return (x_next, xb, ub), (x, u, xb, ub, u_prev, r.status, r.stats.iterations)

        # the last disturbance of W is consumed by the scan's last step; one more QP at the
        # final state gives xbar_steps and ubar_{steps-1}
        (xT, xbT_prev, ubT_prev), outs = jax.lax.scan(body, (x1, xb0, ub0),
                                                      jnp.swapaxes(W[:, 1:], 0, 1))
        rT, xbT, _, uT_prev = step_qp(xT, xbT_prev, ubT_prev, False)
        xs, us, xbs, _, ups, sts, its = (jnp.swapaxes(a, 0, 1) for a in outs)
        x = jnp.concatenate([X0[:, None], xs, xT[:, None]], axis=1)
        u = jnp.concatenate([u0[:, None], us], axis=1)
        xbar = jnp.concatenate([xb0[:, None], xbs, xbT[:, None]], axis=1)
        ubar = jnp.concatenate([ups, uT_prev[:, None]], axis=1)
        status = jnp.concatenate([r0.status[:, None], sts, rT.status[:, None]], axis=1)
        iters = jnp.concatenate([r0.stats.iterations[:, None], its,
                                 rT.stats.iterations[:, None]], axis=1)
        return BatchedTubeLoops(x, u, xbar, ubar, status, iters)

    return run
