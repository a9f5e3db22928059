"""Robust-LMPC closed loops batched on the accelerator: one batched LP solve per time step over
the loops that are still running.

Per step t: the states of the unfinished loops (not yet in O, not stopped) are padded to a
bucket of a power of `bucket_growth` (4: so a handful of batch sizes compile; on an
accelerator a batch of 4k costs about what one of k does), their LPs (6.12) solved in one
jitted `solve_batch` of the JAX interior point (the LP's matrices shared; only the x_0 rows
differ), the first inputs (6.14) applied, and the loops that reach O leave the batch
(compaction at arrival: 1000 loops that need 3-4 steps cost 3-4 batched solves, not the 40 of a
fixed-length scan). Nothing is capped silently: an LP the interior point does not solve
(any status but SOLVED: MAX_ITER, SOLVED_INACCURATE, NUMERICAL_ERROR, ...) is solved again on
the host by
`fallback` (DAQP, then Clarabel) and counted; where that fails too, the loop applies the
shifted scenario-tree backup of its last solved LP, exactly as `host_closed_loops` does, and
stops when there is none. The result has the host executor's fields and meaning, so
`run_robust_iteration` treats both alike.

The interior point is not warm-started (an interior point starts from its own centred point;
the shifted solution of the previous step is a vertex, a poor start for it), and the LP is
padded with free rows to `min_rows` times a power of two (`padded_rows`), so that the
iterations of a learning run, whose terminal grows and shrinks, compile few shapes (each new
LP shape costs a compilation per batch bucket, seconds on a GPU; at most 2x the rows). The
solver is set up from the host matrices, so the interior point assembles its normal matrix
from A's nonzero pairs (`jlmpc.solvers` IPM, `normal_pairs`).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.ftocp import set_initial_state
from jlmpc.robust.host_loops import HostLoops, _Backup, default_solver
from jlmpc.solvers import INF, IPM, IPMSettings, Status, init, solve, solve_batch, usable

#: the interior point in the closed loops: an iteration cap of 100 (the LPs of (6.12) take
#: 19-34 iterations, docs/ROBUST.md; the few that do not finish go to the host fallback) and
#: one refinement step per Newton solve instead of two: at iteration 10's data the same 7,129
#: LPs, all SOLVED, and the same arrivals, 1.27x faster on an H200 and 1.0-1.33x on the
#: 2-core CPU (docs/BENCHMARKS.md, 2026-12-17)
LOOP_IPM = IPMSettings(max_iter=100, refine_iters=1)


class BatchedStats(NamedTuple):
    """What the batched engine measured: LPs solved on the device, re-solved on the host
    (`fallbacks`, their device statuses counted by name in `device_failures`), batched solves
    and their seconds (device call and transfer), and the interior point's iterations (max)."""

    lps: int
    fallbacks: int
    device_failures: dict
    batched_solves: int
    solve_seconds: float
    max_iterations: int


@jax.jit
def _solve(state, q, l, u, X):
    """The LPs (6.12) at the states X [b, n] (their bounds built on the device: only b x n
    numbers cross to it per step): (x [b, nz], status [b], obj [b], iterations [b])."""
    L, U = set_initial_state(l, u, X)
    sol = solve_batch(state, jnp.broadcast_to(q, (X.shape[0], q.size)), L, U)
    return sol.x, sol.status, sol.obj, sol.stats.iterations


def _bucket(k: int, minimum: int, growth: int = 4) -> int:
    """The smallest minimum * growth^i >= k."""
    b = minimum
    while b < k:
        b *= growth
    return b


def padded_rows(m: int, min_rows: int = 512) -> int:
    """The smallest min_rows * 2^i >= m: the LP's rows after padding with free rows."""
    return _bucket(m, min_rows, 2)


def batched_closed_loops(ctrl, lp, O, x0s, ws, *, settings: IPMSettings = LOOP_IPM,
                         fallback: object = None, tol: float = 1e-9, backup: bool = True,
                         min_bucket: int = 16, bucket_growth: int = 4, min_rows: int = 512
                         ) -> tuple[HostLoops, BatchedStats]:
    """Closed loops (6.1), (6.14) from x0s [R, n] (or [n]) under ws [R, T, n] with the LP `lp`
    of `ctrl` (`RobustLMPC.lp`) until each reaches O (module doc). Returns (`HostLoops`
    with `fallback` [R, T]: the step's LP was solved on the host, `BatchedStats`)."""
    from jlmpc.polytopes import as_h

    ws = np.asarray(ws, dtype=float)
    if ws.ndim != 3 or ws.shape[2] != ctrl.n:
        raise ValueError(f"batched_closed_loops: argument 'ws' must have shape (R, T, "
                         f"{ctrl.n}), got {ws.shape}")
    R, T, n = ws.shape
    m, N, V, Wv = ctrl.m, ctrl.N, ctrl.V, ctrl.W_vertices
    Nu = ctrl.num_nodes
    x0s = np.broadcast_to(np.asarray(x0s, dtype=float), (R, n)).copy()
    H_O, h_O = (np.asarray(a, float) for a in as_h(O))
    P, q, A, l, u = (np.asarray(a, dtype=float) for a in lp)
    extra = padded_rows(A.shape[0], min_rows) - A.shape[0]     # free rows: masked out
    Ap = np.vstack([A, np.zeros((extra, A.shape[1]))])
    lp_, up_ = np.concatenate([l, np.full(extra, -INF)]), np.concatenate([u, np.full(extra, INF)])
    state = init(IPM(settings), P, Ap)             # host matrices: the pair-form normal matrix
    host = init(default_solver() if fallback is None else fallback, P, A)
    qd, ld, ud = jnp.asarray(q), jnp.asarray(lp_), jnp.asarray(up_)

    xs = np.full((R, T + 1, n), np.nan)
    xs[:, 0] = x0s
    us = np.full((R, T, m), np.nan)
    st = np.full((R, T), int(Status.NOT_RUN), dtype=np.int32)
    obj = np.full((R, T), np.nan)
    done = np.zeros((R, T + 1), dtype=bool)
    used_backup = np.zeros((R, T), dtype=bool)
    used_host = np.zeros((R, T), dtype=bool)
    plans = np.full((R, Nu, m), np.nan)   # the node inputs of each loop's last solved LP
    trees: dict = {}                      # loop -> its advanced backup tree, once one is used

    def in_goal(x):
        return np.all(x @ H_O.T <= h_O + tol, axis=-1)

    done[:, 0] = in_goal(x0s)
    running = ~done[:, 0]
    lps = fallbacks = solves = max_it = 0
    failures: dict = {}
    seconds = 0.0
    for t in range(T):
        idx = np.nonzero(running)[0]
        if idx.size == 0:
            break
        b = _bucket(idx.size, min_bucket, bucket_growth)
        rows = np.concatenate([idx, np.full(b - idx.size, idx[0])])
        t0 = time.perf_counter()
        out = _solve(state, qd, ld, ud, jnp.asarray(xs[rows, t]))
        z, s_, f_, its = (np.asarray(a)[:idx.size] for a in out)
        max_it = max(max_it, int(np.max(its)))
        seconds += time.perf_counter() - t0
        solves += 1
        lps += idx.size
        s_, f_, z = s_.astype(np.int32), f_.astype(float), z.astype(float)
        for k in np.nonzero(s_ != int(Status.SOLVED))[0]:   # SOLVED_INACCURATE included
            name = Status(int(s_[k])).name
            failures[name] = failures.get(name, 0) + 1
            r = solve(host, q, *set_initial_state(l, u, xs[idx[k], t]))
            fallbacks += 1
            used_host[idx[k], t] = True
            s_[k], f_[k] = int(r.status), float(r.obj)
            z[k] = np.asarray(r.x) if usable(r.status) else np.nan
        st[idx, t] = s_
        ok = np.asarray(usable(s_))
        uk = np.full((idx.size, m), np.nan)
        uk[ok] = z[ok, n:n + m]
        obj[idx[ok], t] = f_[ok]
        plans[idx[ok]] = z[ok, n:n + Nu * m].reshape(-1, Nu, m) if backup else np.nan
        for r in (idx[ok] if trees else ()):
            trees.pop(r, None)
        for k in np.nonzero(~ok)[0]:
            r = idx[k]
            tree = trees.get(r)
            if tree is None and np.isfinite(plans[r]).all():
                tree = _Backup(plans[r], N, V, Wv)
            ut, tree = tree.next_input(ws[r, t - 1]) if tree is not None else (None, None)
            plans[r] = np.nan                      # from now on the advanced tree (or none)
            if tree is not None:
                trees[r] = tree
            if ut is not None:
                uk[k], used_backup[r, t] = ut, True
        applied = np.all(np.isfinite(uk), axis=1)
        go, stop = idx[applied], idx[~applied]
        running[stop] = False                      # no input: the loop stops here
        us[go, t] = uk[applied]
        xs[go, t + 1] = xs[go, t] @ ctrl.A.T + uk[applied] @ ctrl.B.T + ws[go, t]
        arrived = go[in_goal(xs[go, t + 1])]
        done[arrived, t + 1:] = True
        running[arrived] = False
    out = HostLoops(xs, us, st, done, obj, used_backup, used_host)
    return out, BatchedStats(lps, fallbacks, failures, solves, seconds, max_it)

