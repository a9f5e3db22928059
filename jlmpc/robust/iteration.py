"""The sample-based robust LMPC (Sections 6.4-6.5): one iteration (`run_robust_iteration`: R closed
loops of the policy (6.14) under sampled disturbances, then the lifted points of CS~^j (6.19)
and Q~^j (6.24) from their data) and the learning loop over iterations (`learn_robust`), with
a linear first controller for iteration 0 (`robust_linear_gain`, `linear_iteration`).

    problem = robust_double_integrator()              # jlmpc.examples, (6.26)
    out = learn_robust(problem, 10, key, lambda k: box_uniform(k, lo, hi, (R, T)),
                       direction=[-1, 0])             # exploration (6.16), Section 6.6.3
    out.iterations[-1].x0, out.terminal               # x0^j, CS~^j / Q~^j
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.ftocp import with_initial_state
from jlmpc.polytopes import (
    from_vertices,
    lqr_gain,
    mrpi_outer,
    robust_reachable_vertices,
    vertices,
)
from jlmpc.robust.batched_loops import BatchedStats, batched_closed_loops
from jlmpc.robust.host_loops import host_closed_loops
from jlmpc.robust.lmpc import RobustLMPC
from jlmpc.robust.pwa import distance_1norm_pieces
from jlmpc.robust.reduction import ReducedLifted, reduce_lifted
from jlmpc.robust.sample_based import RolloutData, realised_cost_to_go, sample_based_sets
from jlmpc.sets import Box, Polytope
from jlmpc.solvers import Status, solve_qp, usable
from jlmpc.terminals import PolyhedralTerminal, polyhedral_terminal
from rollouts.stochastic import batch_rollouts, rollout_disturbed


class RobustProblem(NamedTuple):
    """The robust LMPC problem: the controller (with A, B, W, X, U, N, h) and the goal set O
    (robust positive invariant, Assumption 7) with its vertices."""

    ctrl: RobustLMPC
    O: Box | Polytope
    O_vertices: np.ndarray

    def stage_cost(self, x, u):
        """h(x, u) = w_x |x|_O + w_u |u|_KO (Section 6.6.1), JAX."""
        c = self.ctrl
        return c.w_x * c.cost_x(x) + c.w_u * c.cost_u(u)

    def in_goal(self, x, tol: float = 1e-9):
        return self.O.contains(x, tol)


def robust_problem(A, B, W: Box | Polytope, X: Box | Polytope, U: Box | Polytope, N: int,
                   Q_lqr, R_lqr, w_x: float = 1.0, w_u: float = 1.0,
                   mrpi_epsilon: float = 1e-2) -> RobustProblem:
    """Section 6.6.1's set-up for any (A, B, W, X, U): K the LQR gain for (Q_lqr, R_lqr), O the
    outer epsilon-approximation of the mRPI of x+ = (A + BK) x + w (Assumption 7), and
    h = w_x |x|_O + w_u |u|_KO (Assumption 8). Raises ValueError if O does not fit in X or
    KO in U (then O is not a valid terminal set)."""
    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    K = lqr_gain(A, B, Q_lqr, R_lqr)
    O = mrpi_outer(A + B @ K, W, epsilon=mrpi_epsilon).set
    VO = vertices(O)
    KVO = VO @ K.T
    if not all(bool(X.contains(jnp.asarray(v))) for v in VO):
        raise ValueError("robust_problem: the mRPI set O is not inside argument 'X'")
    if not all(bool(U.contains(jnp.asarray(v))) for v in KVO):
        raise ValueError("robust_problem: K O is not inside argument 'U' (u = Kx leaves U)")
    ctrl = RobustLMPC(A, B, vertices(W), X, U, N, distance_1norm_pieces(O),
                      distance_1norm_pieces(from_vertices(KVO)), w_x, w_u)
    return RobustProblem(ctrl, O, VO)


class RobustIterationResult(NamedTuple):
    """x [R, T+1, n], u [R, T, m]; status [R, T] of every LP; arrival [R] (first t with
    x_t in O, -1 if never); failed [R] (a step before arrival with no input: its LP not
    SOLVED and no backup); backup [R, T] (input from the shifted tree, see host_loops);
    data: the valid part (6.17); lifted: (points, values) of (6.19)/(6.24) from this
    iteration (None if no closed loop completed); engine: the batched engine's counts
    (executor "jax"; else None)."""

    x: np.ndarray
    u: np.ndarray
    status: np.ndarray
    arrival: np.ndarray
    failed: np.ndarray
    backup: np.ndarray
    data: RolloutData
    lifted: tuple | None
    engine: BatchedStats | None = None


def closed_loop_runner(problem: RobustProblem, backend: str = "clarabel"):
    """A jitted function (lp, x0s [R, n], ws [R, T, n]) -> StochasticRollout: R closed loops
    x+ = A x + B pi(x) + w (6.1), (6.14), one `lax.scan` each, vmapped; the LP is an argument,
    so a new terminal of the same size reuses the compilation."""
    ctrl = problem.ctrl
    A, B = jnp.asarray(ctrl.A), jnp.asarray(ctrl.B)

    def one(lp, x0, w):
        return rollout_disturbed(lambda x, u: A @ x + B @ u, ctrl.policy(lp, backend), x0, w,
                                 problem.in_goal)

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0)))


def closed_loops(problem: RobustProblem, terminal: PolyhedralTerminal, x0, ws,
                 backend: str = "clarabel"):
    """R closed loops from x0 [n] (or [R, n]) under ws [R, T, n] (`closed_loop_runner`)."""
    ws = jnp.asarray(ws)
    if ws.ndim != 3 or ws.shape[2] != problem.ctrl.n:
        raise ValueError(f"closed_loops: argument 'ws' must have shape (R, T, "
                         f"{problem.ctrl.n}), got {ws.shape}")
    x0s = jnp.broadcast_to(jnp.asarray(x0, ws.dtype), (ws.shape[0], ws.shape[2]))
    return closed_loop_runner(problem, backend)(problem.ctrl.lp(terminal), x0s, ws)


EXECUTORS = ("auto", "host", "jax", "jax-scan")


def resolve_executor(executor: str) -> str:
    """"auto": "jax" (the batched engine) where JAX's default device is an accelerator, else
    "host" (CPU processes); the others as given."""
    if executor not in EXECUTORS:
        raise ValueError(f"argument 'executor' must be one of {EXECUTORS}, got {executor!r}")
    if executor == "auto":
        return "host" if jax.default_backend() == "cpu" else "jax"
    return executor


def run_robust_iteration(problem: RobustProblem, terminal: PolyhedralTerminal, x0, ws,
                         executor: str = "auto", backend: str = "clarabel",
                         workers: int | None = None, hyperplane_backend: str = "clarabel",
                         host_solver: object = None) -> RobustIterationResult:
    """Closed loops, then the sample-based sets from the completed ones (Section 6.5).

    executor (`resolve_executor`) "host": `host_closed_loops` (CPU processes, stops at
    arrival; its LP solver `host_solver`, default DAQP then Clarabel); "jax":
    `batched_closed_loops` (one batched interior-point solve per step over the unfinished
    loops, the host re-solving what it does not solve); "jax-scan": `closed_loops` (one
    jitted vmapped scan of fixed length, LPs through `backend`)."""
    executor = resolve_executor(executor)
    stats = None
    if executor in ("host", "jax"):
        lp = problem.ctrl.lp(terminal)
        if executor == "host":
            hl = host_closed_loops(problem.ctrl, lp, problem.O, x0, ws, workers,
                                   solver=host_solver)
        else:
            hl, stats = batched_closed_loops(problem.ctrl, lp, problem.O, x0, ws,
                                             fallback=host_solver)
        x, u, status, done, backup = hl.x, hl.u, hl.status, hl.done, hl.backup
    else:
        r = closed_loops(problem, terminal, x0, ws, backend)
        x, u = np.asarray(r.x), np.asarray(r.u)
        status, done = np.asarray(r.info.status), np.asarray(r.done)
        backup = np.zeros(status.shape, bool)
    R, T1 = done.shape
    arrival = np.where(done.any(axis=1), np.argmax(done, axis=1), -1)
    t = np.arange(T1 - 1)[None, :]
    before = (arrival[:, None] < 0) | (t < arrival[:, None])
    # failed: the loop had no input to apply before reaching O (LP not SOLVED, no backup)
    failed = np.any(before & (status != int(Status.SOLVED)) & ~backup, axis=1)
    ok = (arrival >= 0) & ~failed
    valid = (np.arange(T1)[None, :] <= arrival[:, None]) & ok[:, None]
    data = RolloutData(jnp.asarray(np.where(valid[..., None], x, 0.0)),
                       jnp.asarray(np.where(np.isfinite(u), u, 0.0)), jnp.asarray(valid))
    lifted = None
    if ok.any():
        pts, vals, _ = sample_based_sets(problem.stage_cost, data, problem.O_vertices,
                                         hyperplane_backend)
        lifted = (pts, vals)
    return RobustIterationResult(x, u, status, arrival, failed, backup, data, lifted, stats)


def next_terminal(lifted: list[tuple[np.ndarray, np.ndarray]]) -> PolyhedralTerminal:
    """CS~^j (6.19) and Q~^j (6.24) over iterations 0..j in facet form: the convex hull of every
    stored point and the lower envelope of their values (conv of the union, as (6.10))."""
    P = np.vstack([p for p, _ in lifted])
    V = np.concatenate([v for _, v in lifted])
    return polyhedral_terminal(points=P, values=V, pad=False)


def reduced_terminal(lifted: list[tuple[np.ndarray, np.ndarray]], rtol: float,
                     max_points: int | None = None
                     ) -> tuple[PolyhedralTerminal, ReducedLifted]:
    """`next_terminal` from the stored points reduced by `reduce_lifted`: the same CS~, and a
    Q_S with 0 <= Q_S - Q~ <= gap on CS~, gap <= rtol max|v| (unless `max_points` stops it
    first: the returned `ReducedLifted.gap` is the certified one)."""
    P = np.vstack([p for p, _ in lifted])
    V = np.concatenate([v for _, v in lifted])
    red = reduce_lifted(P, V, float(rtol) * max(float(np.max(np.abs(V))), 1e-12), max_points)
    return polyhedral_terminal(points=red.points, values=red.values, pad=False), red


def _terminal(lifted, rtol, max_points):
    if rtol is None:
        return next_terminal(lifted), None
    return reduced_terminal(lifted, rtol, max_points)


def realised_costs(problem: RobustProblem, res: RobustIterationResult) -> np.ndarray:
    """[R]: the realised iteration cost J~_{0->T}(x_0(w_i)) (6.21) of each completed loop
    (NaN where it failed or did not arrive)."""
    ctg = np.asarray(realised_cost_to_go(problem.stage_cost, res.data))[:, 0]
    ok = (res.arrival >= 0) & ~res.failed
    return np.where(ok, ctg, np.nan)



# ----------------------------------------------------------------------------- learning loop

def robust_linear_gain(problem: RobustProblem, x0, horizon: int = 120,
                       ladder=(1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)):
    """A robustly feasible first controller (iteration 0 of Section 6.6.4): the first LQR
    gain (Q = I, R = r I, r on the ladder) whose exact robust tube from x0 (vertex
    propagation, (6.5) for linear feedback) stays in X with inputs in U for `horizon` steps.
    Returns (K [m, n], r); raises RuntimeError when no gain on the ladder qualifies."""
    c = problem.ctrl
    A, B = np.asarray(c.A), np.asarray(c.B)
    W = from_vertices(c.W_vertices)
    for r in ladder:
        K = lqr_gain(A, B, np.eye(c.n), r * np.eye(c.m))
        V = np.vstack(robust_reachable_vertices(A + B @ K, x0, W, horizon))
        if bool(np.all(np.asarray(c.X.contains(jnp.asarray(V), 0.0)))) and bool(
                np.all(np.asarray(c.U.contains(jnp.asarray(V @ K.T), 0.0)))):
            return K, r
    raise RuntimeError("robust_linear_gain: no LQR gain on the ladder is robustly feasible "
                       "from x0")


def linear_iteration(problem: RobustProblem, K, x0, ws):
    """Iteration 0 from the linear controller u = K x: closed loops under ws [R, T, n] until
    O, their realised costs (6.21) and the lifted points of CS~^0/Q~^0 (6.19), (6.24).
    Returns ((points, values), J [R], arrival [R]); RuntimeError if a loop misses O."""
    c = problem.ctrl
    Kj, A, B = jnp.asarray(K), jnp.asarray(c.A), jnp.asarray(c.B)
    r = batch_rollouts(lambda x, u: A @ x + B @ u, lambda x: (Kj @ x, ()), jnp.asarray(x0),
                       jnp.asarray(ws), goal=problem.in_goal)
    done = np.asarray(r.done)
    arrival = np.where(done.any(1), np.argmax(done, 1), -1)
    if np.any(arrival < 0):
        raise RuntimeError(f"linear_iteration: {int((arrival < 0).sum())} roll-outs did not "
                           f"reach O; give more steps")
    valid = np.arange(done.shape[1])[None] <= arrival[:, None]
    x = np.where(valid[..., None], np.asarray(r.x), 0.0)
    data = RolloutData(jnp.asarray(x), r.u, jnp.asarray(valid))
    J = np.asarray(realised_cost_to_go(problem.stage_cost, data))[:, 0]
    pts, vals, _ = sample_based_sets(problem.stage_cost, data, problem.O_vertices)
    return (pts, vals), J, arrival


class RobustRecord(NamedTuple):
    """One iteration of `learn_robust`: its index, the initial state x0 [n] and the status of
    choosing it (the exploration LP (6.16), or the LP (6.12) at a given x0), the LMPC value
    J^LMPC(x0) of (6.12) (NaN with exploration), the closed loops (None when x0 failed), the
    terminal the iteration used and the one after it (CS~^j, Q~^j), its LP's rows and
    variables, seconds (x0, closed loops, sets), and the reduction that made `updated`
    (`reduce_lifted`; None without one)."""

    iteration: int
    x0: np.ndarray
    x0_status: Status
    lmpc_value: float
    result: RobustIterationResult | None
    terminal: PolyhedralTerminal
    updated: PolyhedralTerminal
    lp_rows: int
    lp_vars: int
    seconds: tuple
    reduction: ReducedLifted | None = None


class RobustLearning(NamedTuple):
    """What `learn_robust` returns: the per-iteration records, the lifted points of every
    iteration (0 first, if given), the final terminal CS~/Q~ and the PRNG key the next
    iteration would split (a `start` continues from it)."""

    iterations: list
    lifted: list
    terminal: PolyhedralTerminal
    key: object = None


def learn_robust(problem: RobustProblem, iterations: int, key, sample, *, x0=None,
                 direction=None, margin: float = 0.0, lifted=None,
                 executor: str = "auto", backend: str = "clarabel",
                 workers: int | None = None, callback=None,
                 start: RobustLearning | None = None, checkpoint=None,
                 envelope_rtol: float | None = 1e-3,
                 envelope_max_points: int | None = None) -> RobustLearning:
    """The sample-based robust LMPC learning loop (Sections 6.4-6.5): at iteration j, the LP
    (6.12) of CS~^{j-1}, Q~^{j-1}; x0 either fixed (`x0`: the LP's value there is recorded;
    the loop stops where it is not usable) or the furthest feasible state along `direction`
    (6.16), moved `margin` inside; R closed loops under ws = sample(k) [R, T, n], k from
    `key` split once per iteration; CS~^j, Q~^j from all completed loops so far (6.19),
    (6.24). lifted: iteration 0's points (default: CS~^0 = O, Q~^0 = 0). callback(record)
    after each iteration (progress, partial results). checkpoint(learning): after each
    iteration the loop continues from, the `RobustLearning` so far (with its key); `start=`
    it continues from there (`key` and `lifted` are then its), with the results of a run
    that never stopped. envelope_rtol: each new terminal from `reduced_terminal` (the LP
    stays bounded as data accumulate; Q_S within envelope_rtol max Q~ of Q~, same CS~);
    None: every stored point (`next_terminal`, the LP grows with the data)."""
    if (x0 is None) == (direction is None):
        raise ValueError("learn_robust: give exactly one of 'x0' (fixed) and 'direction' "
                         "(exploration (6.16))")
    if start is None:
        lifted = list(lifted or [])
        terminal = _terminal(lifted, envelope_rtol, envelope_max_points)[0] if lifted \
            else polyhedral_terminal(problem.O)
        records = []
    else:
        if start.key is None or any(r.result is None or r.result.lifted is None
                                    for r in start.iterations):
            raise ValueError("learn_robust: argument 'start' must be a RobustLearning so far "
                             "(given to `checkpoint`): with its key, no stopped iteration")
        records, lifted = list(start.iterations), list(start.lifted)
        terminal, key = start.terminal, start.key
    for j in range(len(records) + 1, iterations + 1):
        t0 = time.perf_counter()
        lp = problem.ctrl.lp(terminal)
        nc, nz = int(lp.A.shape[0]), int(lp.A.shape[1])
        value = np.nan
        if direction is not None:
            xj, status = problem.ctrl.explore(lp, direction, margin)
            failed = not np.all(np.isfinite(xj))
        else:
            xj = np.asarray(x0, dtype=float)
            feas = solve_qp(*with_initial_state(lp, jnp.asarray(xj)), backend="clarabel")
            status, value = Status(int(feas.status)), float(feas.obj)
            failed = not usable(feas.status)
        if failed:
            records.append(RobustRecord(j, xj, status, value, None, terminal, terminal, nc,
                                           nz, (time.perf_counter() - t0, 0.0, 0.0)))
            if callback is not None:
                callback(records[-1])
            break
        key, k = jax.random.split(key)
        ws = sample(k)
        t1 = time.perf_counter()
        res = run_robust_iteration(problem, terminal, xj, ws, executor, backend, workers)
        t2 = time.perf_counter()
        used, red = terminal, None
        if res.lifted is not None:
            lifted.append(res.lifted)
            terminal, red = _terminal(lifted, envelope_rtol, envelope_max_points)
        t3 = time.perf_counter()
        records.append(RobustRecord(j, xj, status, value, res, used, terminal, nc, nz,
                                       (t1 - t0, t2 - t1, t3 - t2), red))
        if callback is not None:
            callback(records[-1])
        if res.lifted is None:
            break
        if checkpoint is not None:
            checkpoint(RobustLearning(list(records), list(lifted), terminal, key))
    return RobustLearning(records, lifted, terminal, key)
