"""The shared-factor ADMM phase: one rho for every problem that shares P and A, the x-update
as explicit matrices (matmuls batch well under vmap; no triangular solves, no gathers), and
the rho chosen once, at set-up, from a short ladder of trial solves ("calibration").

x-update of OSQP's ADMM:  x~ = M^-1 (sigma x - q + A' (rho z - y)),  M = P + sigma I + A'RA.
Two explicit forms of M^-1 (`SharedOp`), chosen by cost (`op_form`):

* dense:      x~ = (sigma M^-1) x + (M^-1 A') w - M^-1 q     [nz, nz], [nz, nc] matrices;
* structured: the reduced form of `admm_structure` (module docstring there) with explicit inverses,
  S1^-1 [n1, n1], K1 = S1^-1 C' W^-1 [n1, mg], F = B D2^-1 [mg, n2], W^-1 [mg, mg]:
      t = F r2,  x1 = S1^-1 r1 - K1 t,  nu = W^-1 (C x1 + t),  x2 = r2 / d2 - F' nu,
  O(mg nz + n1^2 + mg^2) per iteration: the terminal hull (K multipliers, few rows) costs
  O(K mg), never O(K^2).

Nothing here depends on the problem's q, l, u except through arguments, so under `vmap` over
(q, l, u) every matrix stays unbatched: one copy shared by the whole batch.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.linalg import cho_solve

from jlmpc.solvers._iterate import RUNNING, run, run_fixed
from jlmpc.solvers._solver import admm_core as core
from jlmpc.solvers._solver.admm_structure import (
    Mats,
    QPStructure,
    at_mul,
    col,
    kkt_factor,
    kkt_solve,
)


class SharedOp(NamedTuple):
    """Explicit x-update at one rho (unused fields are [0]-sized).

    dense: Minv [nz, nz] (G2 unused, [0]). structured: S1inv [n1, n1], K1 [n1, mg],
    F [mg, n2], Winv [mg, mg], d2inv [n2]. rho []: the scalar rho it was built for."""

    Minv: object
    G2: object
    S1inv: object
    K1: object
    F: object
    Winv: object
    d2inv: object
    rho: object


def op_form(st: QPStructure, form: str = "auto") -> str:
    """'dense' or 'structured' (by multiply-adds per x-update) unless forced."""
    if form != "auto":
        return form
    nz, n1, mg = st.nz, st.n1, st.mg
    dense = nz * nz
    structured = 2 * mg * nz + n1 * n1 + mg * mg + 2 * nz
    return "dense" if dense <= 1.5 * structured else "structured"


def iteration_cost(st: QPStructure, form: str) -> int:
    """Multiply-adds of one shared-phase iteration: the x-update plus A x and A' y."""
    nz, n1, mg = st.nz, st.n1, st.mg
    xup = nz * nz if form == "dense" else 2 * mg * nz + n1 * n1 + mg * mg + 2 * nz
    return xup + 2 * (mg * nz + st.mb)


def make_op(m: Mats, sigma, rho, kind, st: QPStructure, form: str) -> SharedOp:
    """The explicit x-update at scalar rho [] (per-row rho from the row kinds [nc])."""
    dt = m.Ag.dtype
    w = core.rho_vector(rho, kind, dt)
    fac = kkt_factor(m, sigma, w, st)
    z0 = jnp.zeros((0,), dt)
    if form == "dense":
        Minv = jax.vmap(lambda e: kkt_solve(m, fac, e, st))(jnp.eye(st.nz, dtype=dt)).T
        Minv = 0.5 * (Minv + Minv.T)
        return SharedOp(Minv, z0, z0, z0, z0, z0, z0, jnp.asarray(rho, dt))
    n1, n2, mg = st.n1, st.n2, st.mg
    C, B = m.Ag[:, :n1], m.Ag[:, n1:]
    if mg:
        Wt_inv = cho_solve((fac.Lw, True), jnp.eye(mg, dtype=dt)) if n2 else jnp.eye(mg, dtype=dt)
        Winv = fac.s[:, None] * Wt_inv * fac.s[None, :]
    else:
        Winv = jnp.zeros((0, 0), dt)
    S1inv = cho_solve((fac.L1, True), jnp.eye(n1, dtype=dt)) if n1 else jnp.zeros((0, 0), dt)
    K1 = S1inv @ C.T @ Winv if (n1 and mg) else jnp.zeros((n1, mg), dt)
    d2inv = 1.0 / fac.d2 if n2 else z0
    F = B * d2inv[None, :] if (n2 and mg) else jnp.zeros((mg, n2), dt)
    return SharedOp(z0, z0, S1inv, K1, F, Winv, d2inv, jnp.asarray(rho, dt))


def op_apply(op: SharedOp, m: Mats, x, w, q, sigma, st: QPStructure, form: str):
    """x~ = M^-1 (sigma x - q + A' w); x [nz] or [nz, B] (batch-last), w [nc(, B)]."""
    r = sigma * x - q + at_mul(m, w, st)
    if form == "dense":
        return op.Minv @ r
    n1, n2, mg = st.n1, st.n2, st.mg
    r1, r2 = r[:n1], r[n1:]
    C = m.Ag[:, :n1]
    t = op.F @ r2 if (n2 and mg) else jnp.zeros((mg,) + r.shape[1:], r.dtype)
    parts = []
    if n1:
        x1 = op.S1inv @ r1 - (op.K1 @ t if mg else 0.0)
        parts.append(x1)
        cx1 = C @ x1 if mg else t
    else:
        cx1 = jnp.zeros((mg,) + r.shape[1:], r.dtype)
    if n2:
        x2 = r2 * col(op.d2inv, r2)
        if mg:
            x2 = x2 - op.F.T @ (op.Winv @ (cx1 + t))
        parts.append(x2)
    return jnp.concatenate(parts)


def admm_step(pr: core.Problem, op: SharedOp, rho_v, sigma, alpha, st: QPStructure,
              form: str):
    """One ADMM iteration (i, (x, z, y)) -> (x, z, y) at the op's rho (rho_v [nc]); works on
    single problems and on batch-last arrays (x [nz, B], z, y [nc, B])."""
    def step(_, c):
        x, z, y = c
        rv = col(rho_v, z)
        xt = op_apply(op, pr.m, x, rv * z - y, pr.q, sigma, st, form)
        return core.relax_project(pr, xt, rv, alpha, x, z, y, st)

    return step


def shared_interval(pr: core.Problem, op: SharedOp, kind, cfg, tol, st: QPStructure,
                    form: str, max_iter: int, final: bool = True):
    """The interval of the shared phase: `cfg.check_every` steps at the op's rho, then the
    termination check (at the cap final only if `final`; otherwise the problem stays RUNNING
    for a later phase). Works on single problems and on batch-last arrays."""
    dt = pr.q.dtype
    sigma = jnp.asarray(cfg.sigma, dt)
    alpha = jnp.asarray(cfg.alpha, dt)
    rho_v = core.rho_vector(op.rho, kind, dt)
    step = admm_step(pr, op, rho_v, sigma, alpha, st, form)
    every = cfg.check_every

    def steps(s: core.State) -> core.State:
        x, z, y = lax.fori_loop(0, every, step, (s.x, s.z, s.y))
        return s._replace(x=x, z=z, y=y, k=s.k + every)

    def interval(s: core.State) -> core.State:
        n = steps(s)
        last = (n.k >= max_iter) & final
        status, rp, rd = core.check_status(pr, s.x, s.y, n.x, n.z, n.y, last, tol, st)
        return n._replace(status=status, prim_res=rp, dual_res=rd)

    return steps, interval


def run_shared(pr: core.Problem, kind, x0, y0, op: SharedOp, cfg, tol, st: QPStructure,
               form: str, max_iter: int, fixed: bool = False,
               final: bool = True) -> core.State:
    """ADMM at the op's rho for one problem, checks every `cfg.check_every` iterations, at
    most `max_iter` (`_iterate.run`).

    fixed: run exactly max_iter iterations (rounded up to whole check intervals) with no
    early exit; the status is that of the last check (GPU throughput mode).
    final: at the cap the status is SOLVED_INACCURATE or MAX_ITER; if False it stays
    RUNNING (the caller continues with another phase)."""
    every = cfg.check_every
    s0 = core.initial_state(pr, x0, y0, st, op.rho)
    if fixed:
        n_checks = max(1, -(-max_iter // every))
        steps, interval = shared_interval(pr, op, kind, cfg, tol, st, form, n_checks * every,
                                          final)
        return run_fixed(steps, interval, s0, n_checks)
    _, interval = shared_interval(pr, op, kind, cfg, tol, st, form, max_iter, final)
    return run(interval, s0, max_iter)


def calibrate_rho(pr_fn, kind, m: Mats, Qc, Lc, Uc, cfg, tol, st: QPStructure,
                  form: str, nz: int, nc: int):
    """The ladder rho (cfg.calibrate_rhos, times cfg.rho) that decides the most calibration
    problems (Qc [k, nz], Lc, Uc [k, nc], unscaled) within cfg.calibrate_iter iterations,
    ties broken by the fewest worst-case iterations. pr_fn(q, l, u) -> Problem.
    Returns (rho [], scores [len(ladder)])."""
    dt = m.Ag.dtype
    ladder = jnp.asarray(np.asarray(cfg.calibrate_rhos, np.float64) * cfg.rho, dt)
    sigma = jnp.asarray(cfg.sigma, dt)
    cap = int(cfg.calibrate_iter)

    def trial(rho):
        op = make_op(m, sigma, rho, kind, st, form)

        def one(q, l, u):
            s = run_shared(pr_fn(q, l, u), kind, jnp.zeros((nz,), dt), jnp.zeros((nc,), dt),
                           op, cfg, tol, st, form, cap, final=False)
            return s.status != RUNNING, s.k

        done, k = jax.vmap(one)(Qc, Lc, Uc)
        # undecided problems first, then the worst iteration count among the decided
        worst = jnp.max(jnp.where(done, k, 0)).astype(int)
        return (jnp.sum(~done) * (cap + 1) + worst).astype(jnp.int32)

    batch = cfg.calibrate_batch
    if batch is None:
        batch = 1 if jax.default_backend() == "cpu" else len(ladder)
    iters = lax.map(trial, ladder, batch_size=min(int(batch), len(ladder)))
    return ladder[jnp.argmin(iters)], iters
