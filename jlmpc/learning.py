"""The LMPC learning loop (Section 4.4): run the closed loop until the task is complete,
store it, rebuild the safe set and Q-function, repeat.

The loop runs on the host with a CPU backend: per iteration the FTOCP is set up once (the
safe set is fixed within an iteration), per time step only the initial state changes and the
solver is warm-started. A solver failure stops the loop with a message: the failed closed
loop is never stored, and everything computed before it is returned.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import jax.numpy as jnp
import numpy as np

from jlmpc.costs import QuadraticCost
from jlmpc.memory import Memory, add_iteration, empty_memory
from jlmpc.policies import ConvexLMPC, MixedIntegerLMPC
from jlmpc.policies.lmpc import ACTIVE_SET
from jlmpc.sets import Box, Polytope, host_contains
from jlmpc.shapes import Arr, Float
from jlmpc.solvers import Status
from jlmpc.systems import LinearSystem
from jlmpc.terminals import TerminalHull, terminal_hull
from rollouts.host import host_rollout


@dataclass(frozen=True)
class LinearProblem:
    """The control task (4.5): x+ = A x + B u, x in X, u in U, stage cost h; goal x_F =
    cost.x_ref (must be an equilibrium: A x_F + B u_ref = x_F)."""

    system: LinearSystem
    cost: QuadraticCost
    state_set: Box | Polytope
    input_set: Box | Polytope

    def __post_init__(self):
        n, m = self.system.n, self.system.m
        for name, dim, want in (("state_set", self.state_set.dim, n),
                                ("input_set", self.input_set.dim, m),
                                ("cost.Q", self.cost.Q.shape[0], n),
                                ("cost.R", self.cost.R.shape[0], m)):
            if dim != want:
                raise ValueError(f"LinearProblem: argument {name!r} must have dimension {want}, "
                                 f"got {dim}")
        xf = np.asarray(self.goal)
        nxt = np.asarray(self.system.step(self.cost.x_ref, self.cost.u_ref))
        if not np.allclose(nxt, xf, atol=1e-9):
            raise ValueError(f"LinearProblem: the goal x_F = cost.x_ref = {xf} is not an "
                             f"equilibrium with u_ref: A x_F + B u_ref = {nxt}")

    @property
    def goal(self):
        return self.cost.x_ref


class Trajectory(NamedTuple):
    """One closed loop (4.3): states x [L, n] (x_0 .. x_{L-1}), inputs u [L-1, m]."""

    x: Float[Arr, "L1 n"]
    u: Float[Arr, "L m"]


def reached(problem: LinearProblem, x, goal_tol: float) -> bool:
    """Task completion of Section 4.6.1: |x - x_F|_2^2 <= goal_tol."""
    d = np.asarray(x) - np.asarray(problem.goal)
    return float(d @ d) <= goal_tol


def check_trajectory(problem: LinearProblem, traj: Trajectory, x_start, goal_tol: float,
                     name: str = "first_trajectory", tol: float = 1e-7) -> None:
    """Assumption 1: a stored trajectory must start at x_S, satisfy the dynamics, X and U, and
    reach the goal. Raises ValueError naming `name` and the first violation."""
    x, u = np.asarray(traj.x, dtype=float), np.asarray(traj.u, dtype=float)
    n, m = problem.system.n, problem.system.m
    if x.ndim != 2 or x.shape[1] != n or x.shape[0] < 1:
        raise ValueError(f"argument {name!r}: states must have shape (L, {n}), got {x.shape}")
    if u.shape != (x.shape[0] - 1, m):
        raise ValueError(f"argument {name!r}: inputs must have shape ({x.shape[0] - 1}, {m}), "
                         f"got {u.shape}")
    if not (np.isfinite(x).all() and np.isfinite(u).all()):
        raise ValueError(f"argument {name!r} contains NaN or inf")
    if not np.allclose(x[0], x_start, atol=tol):
        raise ValueError(f"argument {name!r} must start at x_S = {np.asarray(x_start)}, "
                         f"starts at {x[0]}")
    A, B = np.asarray(problem.system.A), np.asarray(problem.system.B)
    err = np.abs(x[1:] - (x[:-1] @ A.T + u @ B.T)).max(axis=-1, initial=0.0)
    if err.size and err.max() > tol * max(1.0, np.abs(x).max()):
        t = int(np.argmax(err))
        raise ValueError(f"argument {name!r} does not satisfy the dynamics at t = {t} "
                         f"(error {err[t]:.3g})")
    inx = host_contains(problem.state_set, x, tol)
    if not inx.all():
        t = int(np.argmin(inx))
        raise ValueError(f"argument {name!r} is infeasible: x_{t} = {x[t]} is outside the "
                         f"state constraint set")
    if u.size:
        inu = host_contains(problem.input_set, u, tol)
        if not inu.all():
            t = int(np.argmin(inu))
            raise ValueError(f"argument {name!r} is infeasible: u_{t} = {u[t]} is outside the "
                             f"input constraint set")
    if not reached(problem, x[-1], goal_tol):
        raise ValueError(f"argument {name!r} does not reach the goal: |x_L - x_F|^2 = "
                         f"{float(np.sum((x[-1] - np.asarray(problem.goal)) ** 2)):.3g} > "
                         f"goal_tol = {goal_tol:.3g}")


class ClosedLoopStats(NamedTuple):
    """Per-step solver statistics of one closed loop."""

    solve_time: np.ndarray     # [L-1] seconds in the QP solver
    step_time: np.ndarray      # [L-1] seconds for the whole control step
    iterations: np.ndarray     # [L-1] solver iterations
    setup_time: float          # seconds to build the QP (once per iteration)


@dataclass(frozen=True)
class LearningResult:
    """What `learn` returns: every stored trajectory (iteration 0 first), their iteration
    costs J^j_{0->inf}(x_S), the memory, per-iteration statistics, and `failure` (None, or
    the reason the loop stopped early)."""

    trajectories: list[Trajectory]
    iteration_cost: np.ndarray
    memory: Memory
    stats: list[ClosedLoopStats] = field(default_factory=list)
    failure: str | None = None

    @property
    def ok(self) -> bool:
        return self.failure is None


class StepStats(NamedTuple):
    """Per closed-loop step: the FTOCP's status, solver seconds and iterations."""

    status: int
    solve_time: float
    iterations: int


def run_closed_loop(solve, problem: LinearProblem, x_start, goal_tol: float, max_steps: int):
    """Applies u_t = solve(x_t).u0 (4.18) to x+ = A x + B u until the goal is reached
    (`rollouts.host_rollout`: preallocated buffers).

    Returns (trajectory, stats, failure) with failure None or a message (a solve whose status
    is not `usable`, or max_steps exceeded)."""
    A, B = np.asarray(problem.system.A), np.asarray(problem.system.B)

    def policy(state, x, t):
        sol = solve(x)
        info = StepStats(int(sol.status), float(sol.solve_time), int(sol.iterations))
        return (np.asarray(sol.u0, dtype=float) if sol.ok else None), state, info

    r = host_rollout(lambda x, u, t: A @ x + B @ u, policy, np.asarray(x_start, dtype=float),
                     max_steps, lambda x: reached(problem, x, goal_tol), m=problem.system.m)
    traj = Trajectory(*r.trajectory())
    if r.stop == "max_steps":
        return traj, None, (
            f"the closed loop did not reach the goal within max_steps = {max_steps}")
    if r.stop == "policy":
        return traj, None, (
            f"the FTOCP at t = {r.length}, x = {r.x[r.length]} returned status "
            f"{Status(r.last_info.status).name}")
    if r.length == 0:                      # x_start is already at the goal
        return traj, (np.zeros(0), np.zeros(0), np.zeros(0, int)), None
    st = r.infos()
    return traj, (st.solve_time, r.step_time[: r.length], st.iterations), None


def learn(problem: LinearProblem, x_start, first_trajectory: Trajectory, N: int,
          iterations: int, *, method: Literal["convex", "mixed-integer"] = "convex",
          backend: str = "clarabel", settings=None, goal_tol: float = 1e-8,
          max_steps: int = 500, prune: bool = True, include_goal: bool = True,
          start: LearningResult | None = None, checkpoint=None) -> LearningResult:
    """Runs `iterations` LMPC iterations from x_S, starting from a feasible trajectory.

    method: "convex" (4.19) or "mixed-integer" (4.16).
    backend: "clarabel" (default: these QPs are LP-like, and OSQP needs ~1e4 iterations or
      stops at MAX_ITER on many of them, see docs/ARCHITECTURE.md), "osqp", or (convex only)
      "active-set": (4.19) in facet form, condensed, solved by DAQP and polished to its exact
      KKT point (`ConvexLMPC.host_facets`; the same solutions, to rounding, ~5x faster).
    prune: (convex only) keep only the lower-hull vertices of the lifted stored points; this
      leaves CS^j and Q_c^j (hence every solution) unchanged and shrinks the QP ("active-set"
      always works on the lower envelope's facets: pruning is implied).
    include_goal: add x_F as a safe state of cost 0 (see `terminal_hull`).
    goal_tol: task complete when |x_t - x_F|_2^2 <= goal_tol (Section 4.6.1: 1e-8).
    checkpoint(result): called after each stored iteration with the result so far (a
      `LearningResult`, failure None); `start=` that result continues the loop from it, with
      the same results as a run that never stopped (same arguments).
    """
    if not isinstance(iterations, int) or iterations < 0:
        raise ValueError(f"learn: argument 'iterations' must be a non-negative int, got "
                         f"{iterations!r}")
    if method not in ("convex", "mixed-integer"):
        raise ValueError(f"learn: argument 'method' must be 'convex' or 'mixed-integer', got "
                         f"{method!r}")
    x_start = np.asarray(x_start, dtype=float)
    check_trajectory(problem, first_trajectory, x_start, goal_tol)
    if not bool(host_contains(problem.state_set, x_start)):
        raise ValueError(f"learn: argument 'x_start' = {x_start} is outside the state "
                         f"constraint set")
    steps = max(max_steps + 1, first_trajectory.x.shape[0])
    if start is None:
        memory = empty_memory(iterations + 1, steps, problem.system.n, problem.system.m,
                              dtype=jnp.asarray(first_trajectory.x).dtype)
        memory = add_iteration(memory, problem.cost, first_trajectory.x, first_trajectory.u,
                               problem.cost.u_ref)
        trajectories = [Trajectory(*map(np.asarray, first_trajectory))]
        costs, all_stats = [float(np.asarray(memory.cost_to_go)[0, 0])], []
    else:
        _check_start(start, iterations, steps)
        memory, trajectories = start.memory, list(start.trajectories)
        costs, all_stats = [float(c) for c in start.iteration_cost], list(start.stats)
    why = None
    goal = problem.goal if include_goal else None
    args = (problem.system, problem.cost, problem.state_set, problem.input_set, N)
    for j in range(len(trajectories), iterations + 1):
        t0 = time.perf_counter()
        if method == "convex" and backend == ACTIVE_SET:
            controller = ConvexLMPC(*args).host_facets(stored_hull(memory, goal))
        elif method == "convex":
            hull = terminal_hull(memory, goal=goal, prune=prune)
            controller = ConvexLMPC(*args).host(hull, backend, settings)
        else:
            controller = MixedIntegerLMPC(*args).host(memory, goal, backend, settings)
        setup = time.perf_counter() - t0
        traj, stats, failure = run_closed_loop(controller.solve, problem, x_start, goal_tol,
                                               max_steps)
        if failure is not None:
            why = f"iteration {j}: {failure}; the iteration was not stored"
            warnings.warn(f"learn: {why}", RuntimeWarning, stacklevel=2)
            break
        memory = add_iteration(memory, problem.cost, traj.x, traj.u, problem.cost.u_ref)
        trajectories.append(traj)
        costs.append(float(np.asarray(memory.cost_to_go)[j, 0]))
        all_stats.append(ClosedLoopStats(*stats, setup_time=setup))
        if checkpoint is not None:
            checkpoint(LearningResult(list(trajectories), np.array(costs), memory,
                                      list(all_stats)))
    return LearningResult(trajectories, np.array(costs), memory, all_stats, why)


def stored_hull(memory: Memory, goal=None) -> TerminalHull:
    """Every stored state and its cost-to-go (and x_F with cost 0 if `goal` is given) as a
    NumPy TerminalHull without padding (`terminal_hull(memory, goal)`'s unmasked entries, in
    the same order), for the host solvers."""
    x, ctg, length = (np.asarray(a) for a in (memory.x, memory.cost_to_go, memory.length))
    mask = np.arange(x.shape[1])[None, :] < length[:, None]
    pts, vals = x[mask], ctg[mask]
    if goal is not None:
        pts = np.vstack([pts, np.asarray(goal, pts.dtype)[None]])
        vals = np.append(vals, 0.0)
    return TerminalHull(pts, vals, np.ones(len(vals), bool))


def _check_start(start: LearningResult, iterations: int, steps: int) -> None:
    """A `start` must be a result so far of `learn` with the same capacities."""
    if start.failure is not None:
        raise ValueError(f"learn: argument 'start' is a stopped run ({start.failure})")
    want = (iterations + 1, steps)
    if tuple(start.memory.capacity) != want or len(start.trajectories) > iterations + 1:
        raise ValueError(f"learn: argument 'start' holds {len(start.trajectories)} iterations "
                         f"in a memory of capacity {tuple(start.memory.capacity)}; this run "
                         f"needs capacity {want} (same iterations and max_steps)")
