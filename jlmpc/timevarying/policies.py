"""The time-varying LMPC policies of Chapter 5 and their learning loop.

* `mixed_integer_step`: the LMPC (5.12)-(5.14): the terminal state is one of the K stored
  states of SS_{t+N,P}^{j-1,l} (5.21); every candidate, and every arrival step a = 1..N at
  the goal, is a feasibility problem (see `reach.py`), solved in increasing cost order by
  vmapped calls of `TVLMPC.lm_batch` problems until one is feasible (`_search`); the policy
  is the argmin of the exact costs N + J_k (terminal candidate k) and a (arrival at step a):
  the indicator stage cost handled exactly.
* `relaxed_step`: the relaxed LMPC (5.15)-(5.17): the N arrival problems (earliest first)
  and, unless one of them is feasible (then its cost a <= N beats any terminal cost N + Qbar),
  the hull problem with the multipliers in the NLP (`hull.py`: an `OCP` with K extra
  variables, solved by the toolkit's SQP `jlmpc.nlp.solve_ocp`, QPs through the solver
  bridge), over the time-varying convex safe set (5.7)/(5.22) pruned to the lower convex
  envelope of the lifted points (exact: Qbar (5.11)/(5.24) and CS are unchanged).
* `run_tv_iteration` / `learn_tv`: closed loops from x_S to the goal; a failure (no feasible
  candidate, or more steps than T^{j-1,*}, which Theorems 11-13 exclude) stops the loop with
  its cause and keeps what was stored.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.memory import Memory, add_iteration, empty_memory
from jlmpc.nlp import OCP, Guess, NLPStatus, SQPSettings, make_bounds, solve_ocp
from jlmpc.safe_sets import lower_hull_indices
from jlmpc.timevarying.goal import in_goal_host
from jlmpc.timevarying.hull import solve_hull
from jlmpc.timevarying.problem import MinTimeProblem, open_loop, trajectory_violation
from jlmpc.timevarying.reach import residual, solve_reach
from jlmpc.timevarying.safe_set import TVSafeSet, compact, segment_inputs, tv_safe_set
from rollouts.host import host_rollout


@dataclass(frozen=True, eq=False)
class TVLMPC:
    """Configuration of a time-varying LMPC: horizon N, P points from each of the last
    `num_iterations` iterations (None: all), relaxed (5.15) or mixed-integer (5.12).
    `tol`: feasibility tolerance of the LM certificates (`reach.py`); `sqp`: settings of the
    hull SQP of the relaxed LMPC (`jlmpc.nlp.SQPSettings`; max_iter 200: on a few hull NLPs of
    the racing example the multiple-shooting SQP's l1 line search takes short steps, ~60
    iterations, where the default 50 would stop at MAX_ITER; tol_feas 1e-7 (relative to
    max(1, |z|_inf)): on some racing hull NLPs the violation stalls at 2e-8..4e-8, above the
    default 1e-8. The closed loop is simulated exactly, so this only bounds the plan's
    terminal error); `progress_sqp`: the MI candidates' `progress` re-solve, with the
    SQP's second-order correction (docs/NLP.md). `lm_batch`: candidates per vmapped LM call
    of the cost-ordered search (`_search`); 1 (default): on a CPU one call costs about the
    same per problem whatever the batch (ch5-obstacle: 0.52 ms for 1 problem, 2.7 ms for 8),
    and most steps stop at their first or second candidate, so batching only solves
    candidates the argmin never needs; on an accelerator a larger batch costs about what
    one problem does."""

    problem: MinTimeProblem
    N: int
    P: int | None = None
    num_iterations: int | None = None
    relaxed: bool = False
    prune: bool = True
    lm_iters: int = 60
    segment_warm_start: bool = False  # MI: also start each candidate from its stored inputs
    tol: float = 1e-8
    sqp: SQPSettings = SQPSettings(max_iter=200, tol_feas=1e-7)
    progress: float = 0.0
    progress_sqp: SQPSettings = SQPSettings(max_iter=50, tol_feas=1e-10, backend="daqp",
                                            second_order_correction=True)
    lm_batch: int = 1

    def __post_init__(self):
        p = self.progress
        if not (isinstance(p, (int, float)) and np.isfinite(p) and p >= 0):
            raise ValueError(f"TVLMPC: argument 'progress' must be a number >= 0, got {p!r}")
        b = self.lm_batch
        if not (isinstance(b, (int, np.integer)) and not isinstance(b, bool) and b >= 1):
            raise ValueError(f"TVLMPC: argument 'lm_batch' must be a positive int, got {b!r}")


class Plan(NamedTuple):
    feasible: bool
    u: np.ndarray           # [N, m] planned inputs (u[0] is applied, (5.14)/(5.17))
    cost: float             # J^LMPC (5.12) or Jbar^LMPC (5.15)
    kind: str               # "terminal", "arrival", "hull"
    next_guess: np.ndarray  # [N, m] the shifted solution, a warm start for t + 1
    problems: int           # FTOCPs solved at this step
    detail: str
    candidates: int = 0     # the candidates (5.12) ranges over (before `problem.reachable`)


def _arrival_batch(policy: TVLMPC, x, u_guess):
    pb, N = policy.problem, policy.N
    lo = np.broadcast_to(np.asarray(pb.goal.lo, float), (N, pb.n))    # host arrays
    hi = np.broadcast_to(np.asarray(pb.goal.hi, float), (N, pb.n))
    return lo, hi, np.arange(1, N + 1, dtype=np.int32), np.arange(1, N + 1, dtype=float)


def _rest_after(u, a):
    u = np.array(u)
    u[a:] = 0.0
    return u


@lru_cache(maxsize=16)
def progress_ocp(problem: MinTimeProblem, N: int) -> OCP:
    """The FTOCP of one MI candidate with the `progress` objective: stage cost
    p["w"] * |x - clip(x, p["lo"], p["hi"])|^2 (k = 0..N-1), X's `ineq` on x_1..x_{N-1} (as
    the LM's hinge residuals; x_N is the stored state, or the goal); the terminal point or
    arrival box is given by the state bounds."""
    def stage(x, u, p):
        e = x - jnp.clip(x, p["lo"], p["hi"])
        return p["w"] * jnp.sum(e * e)

    state_ineq = None
    if problem.ineq is not None:
        def state_ineq(x, p):                # X = {ineq(x) >= 0}; the OCP wants h <= 0
            return -jnp.atleast_1d(problem.ineq(x))

    return OCP(n=problem.n, m=problem.m, N=N, dynamics=lambda x, u, p: problem.f(x, u),
               stage_cost=stage, state_ineq=state_ineq, state_ineq_at_N=False)


@partial(jax.jit, static_argnames=("problem", "N"))
def _certificate(problem: MinTimeProblem, N: int, x0, lo, hi, arrival, u):
    """The LM's feasibility certificate (`reach.py`) of the plan u [N, m]: (terminal error,
    state-constraint violation) of its rollout from x0, and the rollout."""
    r = residual(u.reshape(-1), x0, lo, hi, arrival, problem, N)
    return (jnp.max(jnp.abs(r[:problem.n])), jnp.max(r[problem.n:], initial=0.0),
            open_loop(problem.f, x0, u))


def refine_plan(policy: TVLMPC, x, u, lo, hi, arrival):
    """The `progress` tie-breaker for one chosen candidate (target box [lo, hi] at step
    `arrival`, the goal box from `arrival` on for an arrival candidate): re-solve from the
    feasible plan u [N, m] with progress * sum_k |x_k - proj_goal(x_k)|^2. Returns (u, accepted,
    detail): the refined inputs if their rollout passes the LM certificate, else u."""
    pb, N = policy.problem, policy.N
    x0 = np.asarray(x, float)               # host arrays: no eager JAX ops per step
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    _, _, xs = _certificate(pb, N, x0, lo, hi, arrival, np.asarray(u, float))
    x_lb = np.broadcast_to(np.asarray(pb.x_lo, float), (N + 1, pb.n)).copy()
    x_ub = np.broadcast_to(np.asarray(pb.x_hi, float), (N + 1, pb.n)).copy()
    x_lb[arrival:], x_ub[arrival:] = lo, hi
    ocp = progress_ocp(pb, N)
    bounds = make_bounds(ocp, x_lb=x_lb, x_ub=x_ub, u_lb=pb.u_lo, u_ub=pb.u_hi)
    params = {"w": np.asarray(float(policy.progress)), "lo": np.asarray(pb.goal.lo, float),
              "hi": np.asarray(pb.goal.hi, float)}
    res = solve_ocp(ocp, x0, params, bounds, Guess(np.asarray(xs), np.asarray(u, float),
                                                   np.zeros((0,))), policy.progress_sqp)
    ur = np.clip(np.asarray(res.u, float), pb.u_lo, pb.u_hi)
    term, viol, _ = _certificate(pb, N, x0, lo, hi, arrival, ur)
    ok = bool(np.isfinite(ur).all()) and float(term) <= policy.tol and float(viol) <= policy.tol
    st = NLPStatus(int(res.status)).name
    detail = (f"progress re-solve {st} in {int(res.iterations)} SQP iterations, "
              f"{'kept' if ok else 'rejected'} (terminal error {float(term):.2g}, "
              f"violation {float(viol):.2g})")
    return (ur if ok else np.asarray(u)), ok, detail


def _search(policy: TVLMPC, x, lo, hi, arrival, guess, cost, valid):
    """The argmin of `cost` over the valid rows whose LM certificate holds (`reach.py`), with
    the lowest index among equal costs (as np.argmin): the valid rows are solved in
    increasing (cost, index) order, `policy.lm_batch` per vmapped call (padding repeats the
    call's last row: one compiled batch shape), and the search stops after the first call
    with a feasible row, since every row after it costs at least as much. lo, hi [R, n],
    arrival [R], guess [R, N, m], cost [R], valid [R]. -> (row, or -1 if none is feasible,
    its inputs [N, m] or None, rows solved, the smallest terminal error seen)."""
    idx = np.flatnonzero(valid)
    order = idx[np.argsort(np.asarray(cost)[idx], kind="stable")]
    S, x = policy.lm_batch, np.asarray(x, float)
    err = np.inf
    for k in range(0, len(order), S):
        rows = order[k:k + S]
        pad = np.concatenate([rows, np.full(S - len(rows), rows[-1], rows.dtype)])
        res = solve_reach(policy.problem, policy.N, x, lo[pad], hi[pad], arrival[pad],
                          guess[pad], iters=policy.lm_iters, tol=policy.tol)
        feasible = np.asarray(res.feasible)[:len(rows)]
        err = min(err, float(np.min(np.asarray(res.terminal_error)[:len(rows)])))
        if feasible.any():
            i = int(np.argmax(feasible))             # the first feasible in cost order
            return int(rows[i]), np.asarray(res.u)[i], k + len(rows), err
    return -1, None, len(order), err


def mixed_integer_step(policy: TVLMPC, ss: TVSafeSet, x, u_guess,
                       segment_guess=None) -> Plan:
    """(5.12): the argmin over the N arrival problems and the K terminal-point problems: the
    valid ones (the masked slots of SS_{t+N,P}^{j-1,l} are not solved) in increasing cost
    order until the first feasible (`_search`: the cheaper candidates, e.g. those at or below
    J^LMPC(x_{t-1}) - 1, which the shifted plan of Theorems 11-13 attains, come first), so
    the argmin is that of the whole batch. With `problem.reachable`, exact targets it rules
    out are not solved (they are infeasible, so the argmin is unchanged)."""
    pb, N = policy.problem, policy.N
    alo, ahi, aarr, acost = _arrival_batch(policy, x, u_guess)
    K = ss.points.shape[0]
    lo = np.concatenate([alo, ss.points])
    hi = np.concatenate([ahi, ss.points])
    arrival = np.concatenate([aarr, np.full((K,), N, np.int32)])
    cost = np.concatenate([acost, N + np.asarray(ss.values)])
    valid = np.concatenate([np.ones((N,), bool), np.asarray(ss.mask)])
    guess = np.broadcast_to(np.asarray(u_guess), (N + K, N, pb.m))
    if segment_guess is not None:      # a second warm start per candidate: the stored inputs
                                       # that led into it (x_{k-N}^i .. x_k^i)
        lo, hi = np.concatenate([lo, lo[N:]]), np.concatenate([hi, hi[N:]])
        arrival = np.concatenate([arrival, arrival[N:]])
        cost = np.concatenate([cost, cost[N:]])
        valid = np.concatenate([valid, valid[N:]])
        guess = np.concatenate([guess, np.asarray(segment_guess)])
    n_cand = int(np.sum(valid))
    if pb.reachable is not None:       # certainly unreachable exact targets: left unsolved
        point = valid & np.all(np.asarray(lo) == np.asarray(hi), axis=1)
        if point.any():
            rows = np.flatnonzero(point)
            valid = valid.copy()
            valid[rows] = np.asarray(pb.reachable(np.asarray(x, float), np.asarray(lo)[rows],
                                                  np.asarray(arrival)[rows]), bool)
        if not valid.any():
            return Plan(False, np.asarray(u_guess), np.inf, "none", np.asarray(u_guess), 0,
                        "every terminal/arrival candidate is unreachable (problem.reachable)",
                        n_cand)
    b, u, solved, err = _search(policy, x, lo, hi, arrival, guess, cost, valid)
    if b < 0:
        return Plan(False, np.asarray(u_guess), np.inf, "none", np.asarray(u_guess), solved,
                    f"none of the {solved} terminal/arrival problems is feasible (best "
                    f"terminal error {err:.3g})", n_cand)
    detail = ""
    if policy.progress > 0:
        u, _, detail = refine_plan(policy, x, u, lo[b], hi[b], int(arrival[b]))
        detail = "; " + detail
    if b < N:
        u = _rest_after(u, b + 1)
        nxt = np.concatenate([u[1:], np.zeros((1, pb.m))])
        kind = "arrival"
    else:
        kk = (b - N) % K
        nxt = np.concatenate([u[1:], np.asarray(ss.inputs)[kk][None]])
        kind = "terminal"
    return Plan(True, u, float(cost[b]), kind, nxt, solved, f"{kind} {b}{detail}", n_cand)


def relaxed_step(policy: TVLMPC, ss: TVSafeSet, x, u_guess) -> Plan:
    """(5.15): the N arrival problems, earliest first until one is feasible (`_search`); if
    none is, the hull NLP."""
    pb, N = policy.problem, policy.N
    lo, hi, arr, acost = _arrival_batch(policy, x, u_guess)
    guess = np.broadcast_to(np.asarray(u_guess, float), (N, N, pb.m))
    a, u, solved, _ = _search(policy, x, lo, hi, arr, guess, acost, np.ones(N, bool))
    if a >= 0:                             # the earliest feasible arrival: cost a + 1
        u = _rest_after(u, a + 1)
        nxt = np.concatenate([u[1:], np.zeros((1, pb.m))])
        return Plan(True, u, float(a + 1), "arrival", nxt, solved, f"arrival at step {a + 1}",
                    N)
    data = compact(ss)
    keep = lower_hull_indices(data.points, data.values) if policy.prune else \
        np.arange(data.points.shape[0])
    pts, vals, inp = data.points[keep], data.values[keep], data.inputs[keep]
    sol = solve_hull(pb, N, x, pts, vals, u_guess, policy.sqp)
    status = NLPStatus(int(sol.status))
    if status != NLPStatus.CONVERGED:
        return Plan(False, np.asarray(u_guess), np.inf, "hull", np.asarray(u_guess), N + 1,
                    f"hull NLP: {status.name}, violation {float(sol.violation):.3g} after "
                    f"{int(sol.iterations)} SQP iterations ({len(keep)} hull points)", N + 1)
    nxt = np.concatenate([sol.u[1:], (sol.w @ inp)[None]])
    return Plan(True, sol.u, N + float(sol.objective), "hull", nxt, N + 1,
                f"hull {status.name} in {int(sol.iterations)} SQP iterations, "
                f"{len(keep)} of {len(vals)} points", N + 1)


class StepRecord(NamedTuple):
    """What one closed-loop step records of its `Plan`."""

    cost: float
    kind: str
    problems: int
    detail: str
    candidates: int = 0


class TVIterationResult(NamedTuple):
    x: np.ndarray           # [L, n] closed-loop states (x_S ... goal)
    u: np.ndarray           # [L-1, m]
    step_time: np.ndarray   # [L-1] seconds per closed-loop step (policy evaluation)
    cost: np.ndarray        # [L-1] optimal FTOCP cost at each step
    kinds: list
    problems: np.ndarray    # [L-1] FTOCPs solved at each step
    ok: bool
    message: str
    candidates: np.ndarray | None = None   # [L-1] candidates of each step (`Plan.candidates`)

    @property
    def steps(self) -> int:
        return len(self.x) - 1


def run_tv_iteration(policy: TVLMPC, memory: Memory,
                     max_steps: int | None = None) -> TVIterationResult:
    """One closed loop (5.14)/(5.17) from x_S with the safe set of the stored iterations, on
    `rollouts.host_rollout` (the controller state: the warm start of the inputs)."""
    pb, N = policy.problem, policy.N
    count, length = int(memory.count), np.asarray(memory.length)     # host copies, once
    if count == 0:
        raise ValueError("run_tv_iteration: argument 'memory' holds no iteration (store a first "
                         "feasible trajectory, Assumption 3)")
    J = memory.capacity[0]
    n_its = J if policy.num_iterations is None else min(policy.num_iterations, J)
    best = int(np.argmin(np.where(np.arange(J) < count, length, np.iinfo(np.int32).max)))
    L = int(length[best])
    t_star = L - 1                  # `best_time(memory)` (T^{j,*}) on the host: no eager ops
    max_steps = t_star if max_steps is None else max_steps
    u_guess = np.zeros((N, pb.m))
    k = min(N, L - 1)
    u_guess[:k] = np.asarray(memory.u)[best, :k]

    def step(u_guess, x, t):        # the controller state: the warm start [N, m]
        ss = tv_safe_set(memory, t + N, policy.P, n_its, pb.goal)
        if policy.relaxed:
            plan = relaxed_step(policy, ss, x, u_guess)
        else:
            seg = segment_inputs(memory, ss, N) if policy.segment_warm_start else None
            plan = mixed_integer_step(policy, ss, x, u_guess, seg)
        info = StepRecord(plan.cost, plan.kind, plan.problems, plan.detail, plan.candidates)
        if not plan.feasible:
            return None, u_guess, info
        return plan.u[0], plan.next_guess, info

    r = host_rollout(lambda x, u, t: pb.step_np(x, u), step, np.asarray(pb.x_start, float),
                     max_steps, lambda x: in_goal_host(pb.goal, x),
                     u_guess, m=pb.m)
    ok, message = True, "reached the goal"
    if r.stop == "max_steps":
        ok, message = False, (f"not in the goal after {r.length} steps (T* = {t_star}: "
                              f"Theorems 11-13 say T^j <= T*)")
    elif r.stop == "policy":
        ok, message = False, (f"step {r.length}, state {np.round(r.x[r.length], 6).tolist()}: "
                              f"{r.last_info.detail}")
    x, u = r.trajectory()
    plans = [] if r.length == 0 else r.infos()
    costs = np.zeros(0) if r.length == 0 else np.asarray(plans.cost, float)
    kinds = [] if r.length == 0 else list(plans.kind)
    nprob = np.zeros(0, int) if r.length == 0 else np.asarray(plans.problems)
    ncand = np.zeros(0, int) if r.length == 0 else np.asarray(plans.candidates)
    return TVIterationResult(x, u.reshape(-1, pb.m), r.step_time[: r.length], costs, kinds,
                             nprob, ok, message, ncand)


class LearnResult(NamedTuple):
    memory: Memory
    iterations: list        # TVIterationResult per iteration 1..
    steps: list             # T^j for j = 0 (first trajectory) .. last completed
    monotone: bool          # T^j <= min_{k<j} T^k for all j (Theorems 11-13)
    failures: list          # messages: solver failures and monotonicity violations


def learn_tv(policy: TVLMPC, first_x, first_u, iterations: int,
             callback=None, start: LearnResult | None = None,
             checkpoint=None) -> LearnResult:
    """Iterations 1..`iterations` of the time-varying LMPC from a first feasible trajectory
    (Assumption 3: checked first). Stops at the first failed iteration, keeping the rest.
    callback(j, result) after each iteration; checkpoint(learning) after each stored one,
    with the `LearnResult` so far: `start=` it continues from there, with the results of a
    run that never stopped."""
    pb = policy.problem
    why = trajectory_violation(pb, first_x, first_u)
    if why is not None:
        raise ValueError(f"learn_tv: the first trajectory violates Assumption 3: {why}")
    L0 = len(first_x)
    h = pb.stage_cost
    if start is None:
        memory = empty_memory(iterations + 1, L0, pb.n, pb.m)
        memory = add_iteration(memory, h, first_x, first_u)
        steps, results, failures = [L0 - 1], [], []
    else:
        if tuple(start.memory.capacity) != (iterations + 1, L0) or \
                any(not r.ok for r in start.iterations):
            raise ValueError(f"learn_tv: argument 'start' must be a LearnResult so far of this "
                             f"run (no failed iteration, memory capacity {(iterations + 1, L0)})")
        memory, steps = start.memory, list(start.steps)
        results, failures = list(start.iterations), list(start.failures)
    for j in range(len(steps), iterations + 1):
        r = run_tv_iteration(policy, memory)
        results.append(r)
        if callback is not None:
            callback(j, r)
        if not r.ok:
            failures.append(f"iteration {j}: {r.message}")
            break
        if r.steps > min(steps):
            failures.append(f"iteration {j}: T^j = {r.steps} > min T^k = {min(steps)}")
        steps.append(r.steps)
        memory = add_iteration(memory, h, r.x, r.u)
        if checkpoint is not None:
            checkpoint(LearnResult(memory, list(results), list(steps), _monotone(steps),
                                   list(failures)))
    return LearnResult(memory, results, steps, _monotone(steps), failures)


def _monotone(steps) -> bool:
    """T^j <= min_{k<j} T^k for all j (Theorems 11-13)."""
    return all(steps[k] <= min(steps[:k]) for k in range(1, len(steps)))
