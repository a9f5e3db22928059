"""The local LMPC (4.21)-(4.23) for nonlinear systems, solved by the SQP (jlmpc.nlp).

At time t of iteration j the terminal state is one of the stored states of the local sampled
safe set LS^{j-1}(z_t) (4.9) (the K nearest stored states to z_t in each of the last
`num_iterations` iterations) and the terminal cost is the local Q-function (4.15) there (the
stored cost-to-go). (4.21) is a mixed-integer problem; as in the thesis ("at most 20
nonlinear optimization problems") it is solved as one FTOCP per candidate terminal point,
each with the terminal equality x_{t+N|t} = point, and an argmin over the feasible ones.
z_{t+1} is the successor of the chosen stored point (4.22); u_t is the first planned input
(4.23). The next warm start is the shifted plan completed by that successor and its stored
input: exactly the feasible candidate of the proof of Theorem 7.

Minimum-time tasks (stage cost the indicator 1_{x_F}(x), (4.26a)/(4.27)) are handled exactly:
a candidate x^i_k != x_F costs N + J^i_k (no planned state before it can be x_F), and the goal
itself is replaced by the N candidates "arrive at step a" (x_{a..N|t} = x_F by bounds, cost a,
a = 1..N). Every candidate's cost is then known before solving, so the candidates are solved
in increasing order of cost, in chunks of `batch_size` (one batched SQP per chunk), and the
search stops at the first chunk with a feasible candidate: the argmin is exact, and only the
candidates cheaper than the optimum are ever solved. `batch_size=None` solves every
candidate in one batch (the thesis' 20 NLPs at once).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.memory import Memory, add_iteration, empty_memory
from jlmpc.nlp import OCP, Bounds, Guess, NLPStatus, SQPSettings, solve_ocp_batch
from jlmpc.safe_sets import local_safe_set
from rollouts.host import host_rollout


@dataclass(frozen=True)
class NonlinearTask:
    """A control task (4.1)/(4.5) for the local LMPC: x+ = f(x, u), boxes on x and u,
    nonlinear state constraints h(x) <= 0 (e.g. the ellipse (4.26c)), goal x_F (an unforced
    equilibrium: f(x_F, u_rest) = x_F). `minimum_time`: stage cost 1_{x_F}(x) (4.27);
    otherwise `stage_cost(x, u)`. `reg` adds reg * |u|^2 to every FTOCP's objective (a
    tie-breaker only; the thesis' FTOCP has none, default 0). `progress` (minimum-time tasks
    only; default 0, the thesis' FTOCP has no such term) chooses WHICH feasible plan of the
    chosen candidate is applied: after the exact search (unchanged verdicts and costs), that
    candidate is re-solved from its plan with the objective progress * sum_{k<N}
    |x_k - x_F|^2 (the plan that advances towards x_F earliest); with 1e-2 ch4-dubins
    converges to the thesis' 16 steps instead of 17, see docs/NLP.md. `reachable(x, point,
    steps) -> bool` (optional): a necessary condition for reaching `point` from x in `steps`
    steps within U and the boxes; a candidate it rules out is infeasible for (4.21), so the
    search skips it unsolved (the same argmin: it only removes infeasible problems, e.g.
    `jlmpc.nlp.dubins.dubins_reachable`). `reachable_many(x, points [K, n], steps [K]) ->
    bool [K]` (optional): the same condition for all of a step's candidates in one call
    (e.g. `jlmpc.nlp.dubins.dubins_reachable_many`); when set, the search uses it instead of
    `reachable`."""

    dynamics: Callable
    n: int
    m: int
    goal: np.ndarray
    u_lb: np.ndarray
    u_ub: np.ndarray
    x_lb: np.ndarray | None = None
    x_ub: np.ndarray | None = None
    state_ineq: Callable | None = None
    minimum_time: bool = True
    stage_cost: Callable | None = None
    u_rest: np.ndarray | None = None
    goal_tol: float = 1e-6
    reg: float = 0.0
    progress: float = 0.0
    reachable: Callable | None = None
    reachable_many: Callable | None = None

    def __post_init__(self):
        if not (np.isfinite(self.progress) and self.progress >= 0):
            raise ValueError(f"NonlinearTask: argument 'progress' must be a number >= 0, got "
                             f"{self.progress!r}")
        if not self.minimum_time and self.stage_cost is None:
            raise ValueError("NonlinearTask: argument 'stage_cost' is required when "
                             "minimum_time is False")
        for name, dim in (("goal", self.n), ("u_lb", self.m), ("u_ub", self.m)):
            got = np.shape(getattr(self, name))
            if got != (dim,):
                raise ValueError(f"NonlinearTask: argument {name!r} must have shape ({dim},), "
                                 f"got {got}")
        ur = np.zeros(self.m) if self.u_rest is None else np.asarray(self.u_rest, float)
        nxt = self.step_host(np.asarray(self.goal, float), ur)   # compiled: used again later
        if not np.allclose(nxt, self.goal, atol=1e-9):
            raise ValueError(f"NonlinearTask: the goal {np.asarray(self.goal)} is not an "
                             f"equilibrium with u_rest: f(x_F, u_rest) = {nxt}")

    @functools.cached_property
    def _host_functions(self):
        # compiled once per task: jnp called eagerly from a host loop dispatches op by op
        # (~1 ms a Dubins step against ~20 us compiled)
        f = jax.jit(jax.vmap(lambda x, u: self.dynamics(x, u, None)))
        h = None if self.state_ineq is None else jax.jit(
            jax.vmap(lambda x: jnp.atleast_1d(self.state_ineq(x, None))))
        return f, h

    def step_host(self, x, u) -> np.ndarray:
        """f(x [n], u [m]) -> [n] as NumPy, for host loops (padded as `dynamics_host`'s rows:
        the same compiled function)."""
        return self.dynamics_host(np.asarray(x, float)[None], np.asarray(u, float)[None])[0]

    def dynamics_host(self, x, u) -> np.ndarray:
        """f along a trajectory: x [L, n], u [L, m] -> [L, n] (NumPy)."""
        f, _ = self._host_functions
        L = len(x)
        return np.asarray(f(_pad_rows(x), _pad_rows(u)))[:L]

    def state_ineq_host(self, x) -> np.ndarray | None:
        """h at each state of x [L, n] -> [L, q] (NumPy), or None without state_ineq."""
        _, h = self._host_functions
        return None if h is None else np.asarray(h(_pad_rows(x)))[:len(x)]

    def at_goal(self, x) -> bool:
        return float(np.linalg.norm(np.asarray(x) - np.asarray(self.goal))) <= self.goal_tol

    def cost(self, x, u):
        """h(x, u): the indicator (4.27) (with tolerance goal_tol) or stage_cost."""
        if self.minimum_time:
            d = jnp.linalg.norm(x - jnp.asarray(self.goal, x.dtype))
            return jnp.where(d <= self.goal_tol, 0.0, 1.0).astype(x.dtype)
        return self.stage_cost(x, u)


def _pad_rows(a) -> np.ndarray:
    """a [L, k] padded to the next power of two of rows (>= 64) by repeating its last row,
    so that trajectories of every length share a few compiled shapes (those of the thesis'
    examples, up to 64 states, one: each shape more was a compilation and ~20 ms per run)."""
    a = np.asarray(a, float)
    rows = max(64, 1 << max(0, len(a) - 1).bit_length())
    return np.concatenate([a, np.repeat(a[-1:], rows - len(a), axis=0)]) if len(a) else a


class StepInfo(NamedTuple):
    """What one LMPC step did: the planned cost J^LMPC_t (4.21a), the plan, the chosen stored
    point (iteration, time; time -1 for "arrive at x_F at step `arrival`"), how many FTOCPs
    were solved, SQP iterations in total, and seconds."""

    cost: float
    x_plan: np.ndarray
    u_plan: np.ndarray
    iteration: int
    time: int
    arrival: int
    solved: int
    sqp_iterations: int
    seconds: float


class Candidate(NamedTuple):
    cost: float
    point: np.ndarray
    iteration: int
    time: int
    arrival: int          # 0: terminal point is a stored state; a in 1..N: arrive at x_F at a


class LocalState(NamedTuple):
    """The local LMPC's controller state (frozen: `step` returns a new one): the stored
    iterations `memory`, z_t (4.22) the point the local safe set is centred on, the SQP warm
    start `guess` (the shifted plan) and the last planned cost J^LMPC_{t-1}."""

    memory: Memory
    z: np.ndarray
    guess: Guess
    last_cost: float


@dataclass(frozen=True)
class LocalLMPC:
    """The local LMPC (4.21)-(4.23) on a `NonlinearTask`, horizon N, K nearest neighbours in
    each of the last `num_iterations` stored iterations (4.9). A frozen controller:
    `init(memory) -> state`, `step(state, x) -> (u or None, state, StepInfo)`. `settings`:
    the SQP's, by default 30 iterations with the second-order correction (docs/NLP.md)."""

    task: NonlinearTask
    N: int
    K: int
    num_iterations: int
    settings: SQPSettings = field(default_factory=lambda: SQPSettings(
        max_iter=30, second_order_correction=True))
    batch_size: int | None = 1
    ord: int | float = 2

    def __post_init__(self):
        if self.batch_size is not None and (not isinstance(self.batch_size, int)
                                            or self.batch_size < 1):
            raise ValueError(f"LocalLMPC: argument 'batch_size' must be a positive int or None, "
                             f"got {self.batch_size!r}")

    @functools.cached_property
    def ocp(self) -> OCP:
        """The FTOCP of one terminal candidate (the candidate enters through the bounds).
        With the `progress` tie-breaker its stage cost is p["progress"] * |x - x_F|^2 (+ reg
        |u|^2): the search solves it with p["progress"] = 0 (exactly the plain FTOCP: every
        value, gradient and Hessian entry of that term is an exact zero) and the re-solve with
        the task's weight, so both share one traced and compiled SQP."""
        t = self.task
        reg = float(t.reg)
        goal = np.asarray(t.goal, float)

        def stage(x, u, p):
            h = 0.0 if t.minimum_time else t.stage_cost(x, u)
            return h + reg * jnp.sum(u * u)

        def progress_stage(x, u, p):
            e = x - jnp.asarray(goal, x.dtype)
            return p["progress"] * jnp.sum(e * e) + reg * jnp.sum(u * u)

        if self.progress_ocp_active:
            cost = progress_stage
        else:
            cost = None if (t.minimum_time and reg <= 0) else stage
        return OCP(n=t.n, m=t.m, N=self.N, dynamics=lambda x, u, p: t.dynamics(x, u, p),
                   stage_cost=cost, state_ineq=t.state_ineq)

    @property
    def progress_ocp_active(self) -> bool:
        """Whether the `progress` tie-breaker re-solves the chosen candidate."""
        return bool(self.task.minimum_time and float(self.task.progress) > 0)

    @property
    def progress_ocp(self) -> OCP | None:
        """The `progress` tie-breaker's FTOCP (`ocp`, with p["progress"] = the task's weight),
        or None without the tie-breaker."""
        return self.ocp if self.progress_ocp_active else None

    def _params(self, weight: float):
        """The `p` of `ocp`: None, or {"progress": weight} (0 for the candidate search)."""
        return {"progress": np.asarray(weight, float)} if self.progress_ocp_active else None

    # ---- iteration set-up ---------------------------------------------------------------
    def init(self, memory: Memory) -> LocalState:
        """(4.22) at t = 0: z_0 = x^{j-1}_N; warm start: the last iteration's first N steps."""
        if int(memory.count) == 0:
            raise ValueError("LocalLMPC.init: argument 'memory' holds no iteration "
                             "(store a first feasible trajectory, Assumption 1)")
        j = int(memory.count) - 1
        L = int(np.asarray(memory.length)[j])
        X, U = np.asarray(memory.x)[j, :L], np.asarray(memory.u)[j, :L]   # host indexing
        idx = np.minimum(np.arange(self.N + 1), L - 1)
        guess = Guess(X[idx], U[np.minimum(np.arange(self.N), L - 1)], np.zeros((0,)))
        return LocalState(memory, X[min(self.N, L - 1)], guess,
                          float(np.asarray(memory.cost_to_go)[j, 0]) + 1.0)

    # ---- candidates -----------------------------------------------------------------------
    def candidates(self, state: LocalState) -> list[Candidate]:
        """The terminal candidates of (4.21d) around z_t with their costs, cheapest first."""
        mem, t = state.memory, self.task
        ls = local_safe_set(mem, jnp.asarray(state.z), self.K, self.num_iterations,
                            ord=self.ord)
        pts, vals, mask = (np.asarray(a) for a in (ls.points, ls.values, ls.mask))
        its, tim = np.asarray(ls.iteration), np.asarray(ls.time)
        out, seen = [], set()
        goal = np.asarray(t.goal, float)
        for i in range(pts.shape[0]):
            for k in range(pts.shape[1]):
                if not mask[i, k]:
                    continue
                p, J = pts[i, k], float(vals[i, k])
                if t.minimum_time and t.at_goal(p):
                    for a in range(1, self.N + 1):
                        if ("goal", a) not in seen:
                            seen.add(("goal", a))
                            out.append(Candidate(float(a), goal, int(its[i]), int(tim[i, k]), a))
                    continue
                key = tuple(np.round(p, 12))
                if key in seen:
                    continue
                seen.add(key)
                cost = (self.N + J) if t.minimum_time else J
                out.append(Candidate(cost, p, int(its[i]), int(tim[i, k]), 0))
        # cheapest first; ties: the most recent iteration first, then the latest time
        out.sort(key=lambda c: (c.cost, -c.iteration, -c.time, c.arrival))
        return out

    def _bounds(self, cands: list[Candidate]) -> Bounds:
        t, N = self.task, self.N
        B = len(cands)
        xlb = np.full((B, N + 1, t.n), -np.inf)
        xub = np.full((B, N + 1, t.n), np.inf)
        if t.x_lb is not None:
            xlb[:] = np.asarray(t.x_lb, float)
        if t.x_ub is not None:
            xub[:] = np.asarray(t.x_ub, float)
        for b, c in enumerate(cands):
            first = N if c.arrival == 0 else c.arrival
            xlb[b, first:] = c.point
            xub[b, first:] = c.point
        ulb = np.broadcast_to(np.asarray(t.u_lb, float), (B, N, t.m))
        uub = np.broadcast_to(np.asarray(t.u_ub, float), (B, N, t.m))
        e = np.zeros((B, 0))
        return Bounds(xlb, xub, ulb, uub, e, e)

    def _reachable(self, x, cands: list[Candidate]) -> list[Candidate]:
        """`cands` without those the task's reachability condition rules out (unsolved:
        certainly infeasible)."""
        t = self.task
        steps = [self.N if c.arrival == 0 else c.arrival for c in cands]
        if t.reachable_many is not None and cands:
            keep = np.asarray(t.reachable_many(x, np.stack([c.point for c in cands]),
                                               np.asarray(steps)), bool).reshape(-1)
            if keep.shape != (len(cands),):
                raise ValueError(f"NonlinearTask.reachable_many: expected {len(cands)} bools "
                                 f"(one per candidate), got shape {keep.shape}")
            return [c for c, k in zip(cands, keep) if k]
        if t.reachable is not None:
            return [c for c, k in zip(cands, steps) if t.reachable(x, c.point, k)]
        return cands

    # ---- one step -------------------------------------------------------------------------
    def step(self, state: LocalState, x) -> tuple[np.ndarray | None, LocalState, StepInfo]:
        """Solves (4.21) at state x; returns (u_t (4.23) or None if no candidate is feasible,
        the next state (z_{t+1} (4.22) and the shifted warm start), info)."""
        start = time.perf_counter()
        x = np.asarray(x, float)
        cands = self._reachable(x, self.candidates(state))
        chunk = max(1, len(cands)) if (self.batch_size is None or not self.task.minimum_time) \
            else self.batch_size                 # none left: no FTOCP, no feasible candidate
        best, solved, sqp_its = None, 0, 0
        for s in range(0, len(cands), chunk):
            part = cands[s:s + chunk]
            B = len(part)
            pad = part + [part[-1]] * (chunk - B)       # fixed batch shape: one compile
            res = solve_ocp_batch(self.ocp, x, self._params(0.0), self._bounds(pad),
                                  state.guess, self.settings, batch_size=chunk,
                                  params_batched=False, num_problems=B)
            solved += B
            sqp_its += int(np.sum(res.iterations[:B]))
            ok = [b for b in range(B) if res.status[b] == int(NLPStatus.CONVERGED)]
            if ok:
                total = [part[b].cost + (float(res.objective[b]) if not self.task.minimum_time
                                         else 0.0) for b in ok]
                b = ok[int(np.argmin(total))]
                best = (part[b], res.x[b], res.u[b], min(total))
                if self.task.minimum_time:
                    break
            elif best is not None and self.task.minimum_time:
                break
        seconds = time.perf_counter() - start
        if best is None:
            return None, state, StepInfo(np.inf, None, None, -1, -1, 0, solved, sqp_its,
                                         seconds)
        c, xp, up, cost = best
        if self.progress_ocp_active:
            xp, up, its = self._refine(c, x, xp, up, chunk)
            sqp_its += its
            seconds = time.perf_counter() - start
        state = self._advance(state, c, xp, up)._replace(last_cost=cost)
        # the applied input in U exactly, as the time-varying LMPC's: a QP backend with a
        # tolerance (OSQP) leaves the plan's inputs up to its eps outside the box (seen:
        # a = 1 + 9.2e-6 from the progress re-solve), which the closed loop's check rejects
        u0 = np.clip(up[0], self.task.u_lb, self.task.u_ub)
        return u0, state, StepInfo(cost, xp, up, c.iteration,
                                      c.time if c.arrival == 0 else -1, c.arrival, solved,
                                      sqp_its, seconds)

    def _refine(self, c: Candidate, x, xp, up, chunk: int):
        """The `progress` tie-breaker: the chosen candidate (cost fixed) re-solved with the
        objective progress * sum_k |x_k - x_F|^2 from its feasible plan (xp, up). The result
        is kept if its last iterate is feasible (CONVERGED, or MAX_ITER / LINE_SEARCH_FAILED
        with violation <= tol_feas * max(1, |z|_inf); every SQP iterate keeps the box
        bounds, the terminal point among them), else the plain plan. Padded to the search's
        batch shape `chunk` (one problem solved): the same compiled SQP as the search.
        Returns (x, u, SQP its)."""
        res = solve_ocp_batch(self.ocp, x, self._params(self.task.progress),
                              self._bounds([c] * chunk),
                              Guess(np.asarray(xp), np.asarray(up), np.zeros((0,))),
                              self.settings, batch_size=chunk, params_batched=False,
                              num_problems=1)
        st = int(res.status[0])
        zmax = max(1.0, float(np.max(np.abs(res.x[0]))), float(np.max(np.abs(res.u[0]))))
        ok = st == int(NLPStatus.CONVERGED) or (
            st in (int(NLPStatus.MAX_ITER), int(NLPStatus.LINE_SEARCH_FAILED))
            and float(res.violation[0]) <= self.settings.tol_feas * zmax)
        its = int(res.iterations[0])
        return (np.asarray(res.x[0]), np.asarray(res.u[0]), its) if ok else (xp, up, its)

    def _advance(self, state: LocalState, c: Candidate, xp, up) -> LocalState:
        """(4.22): z_{t+1} = successor of the chosen stored point; shifted warm start."""
        mem, t = state.memory, self.task
        ur = np.zeros(t.m) if t.u_rest is None else np.asarray(t.u_rest, float)
        if c.arrival:
            z_next, u_last = np.asarray(t.goal, float), ur
        else:
            L = int(np.asarray(mem.length)[c.iteration])
            k = min(c.time + 1, L - 1)
            z_next = np.asarray(mem.x)[c.iteration, k]
            u_last = np.asarray(mem.u)[c.iteration, c.time]
        # shift_guess on the host (NumPy: no eager JAX dispatch per step)
        xs = np.concatenate([np.asarray(xp)[1:], np.asarray(z_next, float)[None]])
        us = np.concatenate([np.asarray(up)[1:], np.asarray(u_last, float)[None]])
        return state._replace(z=z_next, guess=Guess(xs, us, np.zeros((0,))))


class LocalIteration(NamedTuple):
    """One closed loop of the local LMPC: states x [L, n], inputs u [L-1, m], the planned
    cost J^LMPC_t (4.21a) at each step [L-1], per-step seconds and FTOCPs solved, and a
    failure message (None if the goal was reached)."""

    x: np.ndarray
    u: np.ndarray
    planned_cost: np.ndarray
    step_time: np.ndarray
    solved: np.ndarray
    sqp_iterations: np.ndarray
    failure: str | None


def trajectory_violation(task: NonlinearTask, x, u, x_start, tol: float = 1e-7) -> str | None:
    """None if (x [L+1, n], u [L, m]) starts at x_start, obeys the dynamics, the input bounds
    and the state constraints of `task` within tol and ends at x_F (Assumption 1); else the
    first violation, as a message."""
    if not np.allclose(x[0], x_start):
        return f"does not start at x_S = {np.asarray(x_start)}: {x[0]}"
    x, u = np.asarray(x, float), np.asarray(u, float)
    if len(u):
        err = np.abs(task.dynamics_host(x[:-1], u) - x[1:]).max(axis=1)
        bad_u = np.any((u < task.u_lb - tol) | (u > task.u_ub + tol), axis=1)
        for t in range(len(u)):
            if err[t] > tol:
                return f"dynamics violated at t = {t}"
            if bad_u[t]:
                return f"input bound violated at t = {t}: {u[t]}"
    h = task.state_ineq_host(x)
    if h is not None:
        worst = h.max(axis=1)
        for t in range(len(x)):
            if worst[t] > tol:
                return f"state constraint violated at t = {t}: {x[t]}"
    if not task.at_goal(x[-1]):
        return f"does not reach x_F: {x[-1]}"
    return None


def run_local_iteration(policy: LocalLMPC, memory: Memory, x_start,
                        max_steps: int = 200) -> LocalIteration:
    """Closed loop (4.1) with (4.23) from x_start until the goal is reached (|x - x_F| <=
    goal_tol), on `rollouts.host_rollout`. Stops with a message naming the step and state if
    no candidate is feasible."""
    task = policy.task
    r = host_rollout(lambda x, u, t: task.step_host(x, u),
                     lambda s, x, t: policy.step(s, x), np.asarray(x_start, float), max_steps,
                     task.at_goal, policy.init(memory), m=task.m)
    failure = None
    if r.stop == "max_steps":
        failure = f"no arrival at the goal within max_steps = {max_steps}"
    elif r.stop == "policy":
        failure = (f"step t = {r.length}: no terminal candidate of (4.21) is feasible from "
                   f"x = {r.x[r.length]} ({r.last_info.solved} FTOCPs tried)")
    x, u = r.trajectory()
    if r.length == 0:
        return LocalIteration(x, u, np.zeros(0), np.zeros(0), np.zeros(0, int),
                              np.zeros(0, int), failure)
    info = r.infos()
    return LocalIteration(x, u, np.asarray(info.cost, float), np.asarray(info.seconds, float),
                          np.asarray(info.solved, int), np.asarray(info.sqp_iterations, int),
                          failure)


class LocalLearning(NamedTuple):
    """What `learn_local` returns: the memory, every stored closed loop (iteration 0 first)
    as (x, u), their iteration costs and durations (steps), the iterations' records,
    `failures` (messages; the loop stops at the first) and the steps where Theorem 8's
    argument (the planned cost of a minimum-time task drops by at least 1 per step) failed."""

    memory: Memory
    trajectories: list
    iteration_cost: list
    durations: list
    iterations: list
    failures: list
    theorem8_violations: list

    @property
    def ok(self) -> bool:
        return not self.failures and not self.theorem8_violations

    @property
    def non_increasing(self) -> bool:
        c = self.iteration_cost
        return all(c[j] <= c[j - 1] for j in range(1, len(c)))


def learn_local(policy: LocalLMPC, x_start, first_x, first_u, iterations: int,
                max_steps: int | None = None, capacity: int | None = None,
                callback=None, start: LocalLearning | None = None,
                checkpoint=None) -> LocalLearning:
    """Iterations 1..`iterations` of the local LMPC (Section 4.3) from a first feasible
    trajectory (Assumption 1, checked first): each closed loop from x_start, checked
    (constraints, arrival), stored, and checked against Theorem 8 (minimum-time tasks). Stops
    at the first failed iteration, keeping the earlier ones; a later iteration whose cost is
    higher is reported as a failure. max_steps: per closed loop (default 4 x the first's);
    capacity: stored steps per iteration (default first + 2 N + 2); callback(j, iteration).
    checkpoint(learning): after each stored iteration, the `LocalLearning` so far; `start=`
    it continues from there, with the results of a run that never stopped."""
    task = policy.task
    x_start = np.asarray(x_start, float)
    first_x, first_u = np.asarray(first_x, float), np.asarray(first_u, float)
    bad = trajectory_violation(task, first_x, first_u, x_start)
    if bad:
        raise ValueError(f"learn_local: argument 'first_x'/'first_u' (the first feasible "
                         f"trajectory) {bad}")
    L0 = len(first_u)
    max_steps = 4 * L0 if max_steps is None else max_steps
    capacity = L0 + 2 * policy.N + 2 if capacity is None else capacity
    if start is None:
        memory = empty_memory(iterations + 1, capacity, task.n, task.m)
        memory = add_iteration(memory, task.cost, first_x, first_u)
        trajs, durations = [(first_x, first_u)], [L0]
        costs = [float(np.asarray(memory.cost_to_go)[0, 0])]    # J^0 (4.10) at x_S
        its, failures, violations = [], [], []
    else:
        if start.failures or tuple(start.memory.capacity) != (iterations + 1, capacity):
            raise ValueError(f"learn_local: argument 'start' must be a LocalLearning so far of "
                             f"this run (no failures, memory capacity "
                             f"{(iterations + 1, capacity)})")
        memory, trajs, costs = start.memory, list(start.trajectories), list(start.iteration_cost)
        durations, its = list(start.durations), list(start.iterations)
        failures, violations = [], list(start.theorem8_violations)
    for j in range(len(trajs), iterations + 1):
        it = run_local_iteration(policy, memory, x_start, max_steps=max_steps)
        if callback is not None:
            callback(j, it)
        if it.failure:
            failures.append(f"iteration {j}: {it.failure}")
            break
        bad = trajectory_violation(task, it.x, it.u, x_start)
        if bad:
            failures.append(f"iteration {j}: closed loop infeasible: {bad}")
            break
        if task.minimum_time:   # Theorem 8's argument: the planned cost drops by >= 1 a step
            drops = np.diff(it.planned_cost)
            if np.any(drops > -1 + 1e-9):
                t = int(np.argmax(drops > -1 + 1e-9))
                violations.append(f"iteration {j}, step {t + 1}: planned cost "
                                  f"{it.planned_cost[t]} -> {it.planned_cost[t + 1]} "
                                  f"(expected a drop of >= 1)")
        memory = add_iteration(memory, task.cost, it.x, it.u)
        its.append(it)
        trajs.append((it.x, it.u))
        costs.append(float(np.asarray(memory.cost_to_go)[j, 0]))   # J^j (4.10) at x_S
        durations.append(len(it.u))
        if checkpoint is not None:
            checkpoint(LocalLearning(memory, list(trajs), list(costs), list(durations),
                                     list(its), [], list(violations)))
    increases = [f"J^{j} = {costs[j]} > J^{j - 1} = {costs[j - 1]}"
                 for j in range(1, len(costs)) if costs[j] > costs[j - 1]]
    if increases:
        failures.append("iteration cost increased: " + "; ".join(increases) +
                        " (cause: an SQP declared a feasible candidate infeasible, or a "
                        "candidate's plan was not tracked; see step records)")
    return LocalLearning(memory, trajs, costs, durations, its, failures, violations)
