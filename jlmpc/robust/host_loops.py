"""Robust-LMPC closed loops solved one LP at a time on the host, split over CPU processes.

The LP of (6.12) has thousands of rows and is degenerate (the JAX ADMM needs far more
iterations on it, see docs/ROBUST.md): DAQP's dual active set, warm-started from the previous
step, with Clarabel where DAQP fails (`default_solver`). Closed loops of one iteration are
independent, so `host_closed_loops` hands contiguous chunks of the batch to `workers`
processes (each loop with one persistent solver whose matrices are set up once; per step
only the x_0 rows change) and stops every loop at its arrival in O: no LP is solved after the
task is done. Results equal a serial loop exactly (same solver, same order within a chunk).
The processes (`_processes.run_in_processes`) die with the caller: a SIGKILL or SIGTERM of it
leaves no worker running and none writing into the terminal.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from jlmpc.robust._processes import run_in_processes
from jlmpc.solvers import Status


class HostLoops(NamedTuple):
    """x [R, T+1, n] (NaN after a failure), u [R, T, m] (NaN where not applied), status
    [R, T] (`Status.NOT_RUN` after arrival or failure), done [R, T+1] (x_t in O at or before
    t), obj [R, T] (LP optimum: the worst-case cost (6.12) from x_t), backup [R, T] (the
    input came from the shifted tree of the last solved LP because this step's LP was not
    SOLVED; its status is kept in `status`); fallback [R, T] (batched engine only: the step's
    LP was solved again on the host; None here)."""

    x: np.ndarray
    u: np.ndarray
    status: np.ndarray
    done: np.ndarray
    obj: np.ndarray
    backup: np.ndarray
    fallback: np.ndarray | None = None


def disturbance_weights(Wv, w):
    """Convex weights lam [V] with sum lam_v w_v = w (nonnegative least squares on the
    augmented system; exact for w in conv(Wv))."""
    from scipy.optimize import nnls

    M = np.vstack([np.asarray(Wv).T, np.ones(len(Wv))])
    lam, _ = nnls(M, np.concatenate([w, [1.0]]))
    return lam / lam.sum()


class _Backup:
    """The shifted scenario-tree policy of the last solved LP (Scokaert and Mayne): after a
    step with disturbance w, the inputs of the next depth interpolate the children with the
    weights of w over the vertices of W. Robustly feasible for the remaining depth of the
    tree whenever that LP was feasible (its leaves lie in CS~). Frozen: `next_input` returns
    the input and the advanced tree."""

    def __init__(self, Uz, N, V, Wv, depth=0, weights=None):
        self.Uz, self.N, self.V, self.Wv = Uz, N, V, Wv
        self.depth, self.weights = depth, {0: 1.0} if weights is None else weights

    def next_input(self, w):
        """(the input after disturbance w, the advanced tree), or (None, self) when the tree
        is used up."""
        if self.depth + 1 >= self.N:
            return None, self
        lam = disturbance_weights(self.Wv, w)
        weights = {p * self.V + v: wp * lam[v] for p, wp in self.weights.items()
                   for v in range(self.V) if lam[v] > 0}
        depth = self.depth + 1
        off = sum(self.V ** j for j in range(depth))
        u = sum(wt * self.Uz[off + node] for node, wt in weights.items())
        return u, _Backup(self.Uz, self.N, self.V, self.Wv, depth, weights)


class Job(NamedTuple):
    """One worker's share of the closed loops: the system (A, B), the LP (P, q, A_lp, l, u;
    rows 0..n-1 fix x_0), the goal set O as H_O x <= h_O + tol, the input dimension m, the
    initial states x0s [R, n] and disturbances ws [R, T, n], the horizon N and disturbance
    vertices Wv [V, n] of the scenario tree, whether to use the shifted-tree backup, and the
    host solver (a backend name or solver object of `jlmpc.solvers`)."""

    A: np.ndarray
    B: np.ndarray
    P: np.ndarray
    q: np.ndarray
    A_lp: np.ndarray
    l: np.ndarray
    u: np.ndarray
    H_O: np.ndarray
    h_O: np.ndarray
    m: int
    x0s: np.ndarray
    ws: np.ndarray
    tol: float
    N: int
    Wv: np.ndarray
    backup: bool
    solver: object = "clarabel"


class _Step(NamedTuple):
    """Per closed-loop step: the LP's status, its optimum (NaN unless usable) and whether the
    input came from the backup tree."""

    status: int
    obj: float
    backup: bool


def _chunk(job: Job):
    """The closed loops of one job, one LP at a time on one persistent solver session (set up
    once; per step only the x_0 rows change), each on `rollouts.host_rollout`."""
    from jlmpc.ftocp import set_initial_state
    from jlmpc.solvers import init, solve, usable
    from rollouts.host import host_rollout

    R, T, n = job.ws.shape
    V = len(job.Wv)
    Nu = sum(V ** k for k in range(job.N))
    xs = np.full((R, T + 1, n), np.nan)
    us = np.full((R, T, job.m), np.nan)
    st = np.full((R, T), int(Status.NOT_RUN), dtype=np.int32)
    obj = np.full((R, T), np.nan)
    done = np.zeros((R, T + 1), dtype=bool)
    used_backup = np.zeros((R, T), dtype=bool)

    def in_goal(x):
        return bool(np.all(job.H_O @ x <= job.h_O + job.tol))

    def policy(tree, x, t, ws, state):
        res = solve(state, job.q, *set_initial_state(job.l, job.u, x))
        if usable(res.status):
            z = np.asarray(res.x)
            tree = _Backup(z[n:n + Nu * job.m].reshape(Nu, job.m), job.N, V, job.Wv) \
                if job.backup else None
            return z[n:n + job.m], tree, _Step(int(res.status), float(res.obj), False)
        ut, tree = tree.next_input(ws[t - 1]) if tree is not None else (None, None)
        return ut, tree, _Step(int(res.status), np.nan, ut is not None)

    for r in range(R):
        # a session per loop: a warm start (DAQP's working set) never crosses loops, so the
        # results do not depend on how the batch is split
        state = init(job.solver, job.P, job.A_lp)
        ws = job.ws[r]
        out = host_rollout(lambda x, u, t, ws=ws: job.A @ x + job.B @ u + ws[t],
                           lambda tree, x, t, ws=ws, state=state: policy(tree, x, t, ws, state),
                           job.x0s[r], T,
                           in_goal, None, m=job.m)
        L = out.length
        xs[r, :L + 1] = out.x[:L + 1]
        us[r, :L] = out.u[:L]
        if L:
            info = out.infos()
            st[r, :L], obj[r, :L], used_backup[r, :L] = info.status, info.obj, info.backup
        if out.stop == "policy":         # the LP at step L failed and there was no backup
            st[r, L] = out.last_info.status
        done[r, :L + 1] = False
        if out.stop == "goal":
            done[r, L:] = True
    return xs, us, st, done, obj, used_backup


# The workers' environment, added to the parent's in the workers only (`run_in_processes`):
# JAX on CPU (no worker claims accelerator memory) and one BLAS thread each (the processes are
# the parallelism).
_WORKER_ENV = {"JAX_PLATFORMS": "cpu", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
               "MKL_NUM_THREADS": "1"}


def default_solver():
    """The host executor's LP solver: DAQP (dual active set, warm-started from the previous
    step's working set; 3.5x faster than Clarabel on the LP of (6.12), docs/ROBUST.md), and
    Clarabel where DAQP's result is not usable."""
    from jlmpc.solvers import DAQP, Clarabel, DAQPSettings, Fallback

    return Fallback(DAQP(DAQPSettings(iter_limit=2000)), Clarabel())


def host_closed_loops(ctrl, lp, O, x0s, ws, workers: int | None = None,
                      tol: float = 1e-9, backup: bool = True,
                      solver: object = None) -> HostLoops:
    """Closed loops (6.1), (6.14) from x0s [R, n] (or [n]) under ws [R, T, n] with the LP `lp`
    of `ctrl` (`RobustLMPC.lp`), until each reaches O (a `Box`/`Polytope`); `workers`
    processes (default: all CPUs, at most one per 16 loops). With `backup`, a step whose LP
    is not SOLVED applies the shifted scenario-tree policy of the last solved LP (`_Backup`);
    a loop stops when there is none left. solver: the LP solver (`default_solver()`: DAQP,
    then Clarabel; or e.g. "clarabel")."""
    from jlmpc.polytopes import as_h

    ws = np.asarray(ws, dtype=float)
    if ws.ndim != 3 or ws.shape[2] != ctrl.n:
        raise ValueError(f"host_closed_loops: argument 'ws' must have shape (R, T, {ctrl.n}), "
                         f"got {ws.shape}")
    R = ws.shape[0]
    x0s = np.broadcast_to(np.asarray(x0s, dtype=float), (R, ctrl.n)).copy()
    H_O, h_O = as_h(O)
    mats = [np.asarray(a, dtype=float) for a in lp]
    workers = workers or os.cpu_count() or 1
    workers = max(1, min(workers, R // 16 or 1))
    bounds = np.linspace(0, R, workers + 1).astype(int)
    jobs = [Job(ctrl.A, ctrl.B, *[a.copy() for a in mats], H_O, h_O, ctrl.m,
                x0s[a:b], ws[a:b], tol, ctrl.N, ctrl.W_vertices, backup,
                default_solver() if solver is None else solver)
            for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    if len(jobs) == 1:
        parts = [_chunk(jobs[0])]
    else:
        parts = run_in_processes(_chunk, jobs, env=_WORKER_ENV)
    return HostLoops(*(np.concatenate([p[i] for p in parts]) for i in range(6)))
