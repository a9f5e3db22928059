"""The OSQP-style ADMM iteration on a structured, scaled QP (`admm_structure`): per-row rho,
the x/z/y step, residuals, OSQP's infeasibility certificates, the termination check and
polishing on the guessed active set. Pure functions on arrays that also take a trailing batch
axis; the structure and the tolerances are static.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
from jax import lax

from jlmpc.solvers._iterate import RUNNING
from jlmpc.solvers._qp import INF, ROW_EQ, ROW_FREE
from jlmpc.solvers._solution import Status
from jlmpc.solvers._solver.admm_structure import (
    KKTFactor,
    Mats,
    a_mul,
    at_mul,
    col,
    kkt_factor,
    kkt_solve,
    p_mul,
)

RHO_MIN = 1e-6
RHO_MAX = 1e6
RHO_EQ_SCALE = 1e3


@dataclass(frozen=True)
class Tolerances:
    """Resolved (dtype-specific) numbers of the settings; static."""

    eps_abs: float
    eps_rel: float
    eps_pinf: float
    eps_dinf: float
    polish_delta: float


class Problem(NamedTuple):
    """Scaled, permuted problem data for one solve. D [nz], E [nc], c []: scaling."""

    m: Mats
    q: object
    l: object
    u: object
    D: object
    E: object
    c: object


class State(NamedTuple):
    """The iterate of one problem (or batch-last [.., B] for a batch): x [nz], z, y [nc];
    k iterations, status (`RUNNING` while undecided), the residuals of the last check, and,
    for the adaptive rule only, rho [] and its KKTFactor (None otherwise)."""

    x: object
    z: object
    y: object
    k: object
    status: object
    prim_res: object
    dual_res: object
    rho: object = None
    fac: object = None


def rho_vector(rho, kind, dtype):
    """Per-row rho from a scalar and the row kinds (OSQP's rule)."""
    return jnp.where(kind == ROW_EQ, RHO_EQ_SCALE * rho,
                     jnp.where(kind == ROW_FREE, RHO_MIN, rho)).astype(dtype)


def _inf_norm(v):
    """Max-abs over the leading (feature) axis: [] for [n], [B] for [n, B]."""
    return jnp.max(jnp.abs(v), axis=0, initial=0.0)


def residuals(pr: Problem, x, z, y, st):
    """Unscaled primal/dual residuals and the norms their tolerances are relative to
    (x [nz], z, y [nc], or with a trailing batch axis; D, E, c shared)."""
    Ax = a_mul(pr.m, x, st)
    Px = p_mul(pr.m, x, st)
    ATy = at_mul(pr.m, y, st)
    cD = pr.c * col(pr.D, x)
    E = col(pr.E, y)
    rp = _inf_norm((Ax - z) / E)
    rd = _inf_norm((Px + pr.q + ATy) / cD)
    np_ = jnp.maximum(_inf_norm(Ax / E), _inf_norm(z / E))
    nd = jnp.maximum(jnp.maximum(_inf_norm(Px / cD), _inf_norm(ATy / cD)),
                     _inf_norm(pr.q / cD))
    return rp, rd, np_, nd, (Ax, Px, ATy)


def primal_infeasible(pr: Problem, dy, eps, st):
    """OSQP's certificate test on dy = y_k - y_{k-1} (scaled)."""
    lfin, ufin = pr.l > -INF * 0.5, pr.u < INF * 0.5
    dy = jnp.where(ufin, dy, jnp.minimum(dy, 0.0))
    dy = jnp.where(lfin, dy, jnp.maximum(dy, 0.0))
    ndy = _inf_norm(col(pr.E, dy) * dy)
    supp = (jnp.sum(jnp.where(ufin, pr.u, 0.0) * jnp.maximum(dy, 0.0), axis=0)
            + jnp.sum(jnp.where(lfin, pr.l, 0.0) * jnp.minimum(dy, 0.0), axis=0))
    D = col(pr.D, pr.q)
    aty = _inf_norm(at_mul(pr.m, dy, st) / D)
    tiny = jnp.finfo(dy.dtype).tiny ** 0.5
    return (ndy > tiny) & (supp < -eps * ndy) & (aty < eps * ndy)


def dual_infeasible(pr: Problem, dx, eps, st):
    """OSQP's certificate test on dx = x_k - x_{k-1} (scaled)."""
    D = col(pr.D, dx)
    ndx = _inf_norm(D * dx)
    lfin, ufin = pr.l > -INF * 0.5, pr.u < INF * 0.5
    qdx = jnp.sum(pr.q * dx, axis=0)
    pdx = _inf_norm(p_mul(pr.m, dx, st) / D)
    adx = a_mul(pr.m, dx, st) / col(pr.E, pr.l)
    tol = eps * ndx
    ok_u = jnp.where(ufin, adx <= tol[None], True)
    ok_l = jnp.where(lfin, adx >= -tol[None], True)
    tiny = jnp.finfo(dx.dtype).tiny ** 0.5
    return ((ndx > tiny) & (qdx < -pr.c * tol) & (pdx < pr.c * tol)
            & jnp.all(ok_u & ok_l, axis=0))


def relax_project(pr: Problem, xt, rho_v, alpha, x, z, y, st):
    """The rest of an ADMM iteration after the x-update x~: relaxation by alpha, z the
    projection on [l, u], the dual step (OSQP's algorithm; rho_v broadcast against z)."""
    zt = a_mul(pr.m, xt, st)
    xn = alpha * xt + (1.0 - alpha) * x
    zr = alpha * zt + (1.0 - alpha) * z
    zn = jnp.clip(zr + y / rho_v, pr.l, pr.u)
    yn = y + rho_v * (zr - zn)
    return xn, zn, yn


def admm_step(pr: Problem, fac: KKTFactor, rho_v, sigma, alpha, x, z, y, st):
    """One iteration with the x-update by the KKT factor (the adaptive rule)."""
    rhs = sigma * x - pr.q + at_mul(pr.m, rho_v * z - y, st)
    xt = kkt_solve(pr.m, fac, rhs, st)
    return relax_project(pr, xt, rho_v, alpha, x, z, y, st)


def check_status(pr: Problem, x_prev, y_prev, x, z, y, last, tol: Tolerances, st):
    """(status, primal residual, dual residual) after a check interval (from x_prev, y_prev to
    x, z, y). status: SOLVED, PRIMAL_INFEASIBLE, DUAL_INFEASIBLE, NUMERICAL_ERROR, or (last)
    SOLVED_INACCURATE / MAX_ITER, else RUNNING. Infeasibility certificates use the change over
    the whole interval: a sum of consecutive steps, less affected by rounding than one step
    (float32)."""
    rp, rd, nprim, ndual, _ = residuals(pr, x, z, y, st)
    ep = tol.eps_abs + tol.eps_rel * nprim
    ed = tol.eps_abs + tol.eps_rel * ndual
    solved = (rp <= ep) & (rd <= ed)
    pinf = primal_infeasible(pr, y - y_prev, tol.eps_pinf, st)
    dinf = dual_infeasible(pr, x - x_prev, tol.eps_dinf, st)
    bad = ~(jnp.all(jnp.isfinite(x), axis=0) & jnp.all(jnp.isfinite(y), axis=0))
    inacc = (rp <= 10 * ep) & (rd <= 10 * ed)
    status = jnp.where(solved, int(Status.SOLVED),
             jnp.where(pinf, int(Status.PRIMAL_INFEASIBLE),
             jnp.where(dinf, int(Status.DUAL_INFEASIBLE),
             jnp.where(bad, int(Status.NUMERICAL_ERROR),
             jnp.where(last & inacc, int(Status.SOLVED_INACCURATE),
             jnp.where(last, int(Status.MAX_ITER), RUNNING))))))
    return status.astype(jnp.int32), rp, rd


# ----------------------------------------------------------------------------- polishing

def active_masks(pr: Problem, z, y, kind):
    """OSQP's rule (scale-aware, no fixed threshold): lower active where z - l < -y, upper
    where u - z < y; equality rows always active (on the side of the sign of y)."""
    lo = (z - pr.l) < -y
    up = (pr.u - z) < y
    eq = kind == ROW_EQ
    up = up | (eq & (y >= 0))
    lo = (lo | (eq & (y < 0))) & ~up
    return lo, up


def polish(pr: Problem, x, z, y, kind, tol: Tolerances, refine: int, st):
    """Solves the equality-constrained QP on the guessed active set, by the reduced form
    (P + d I + A' M A / d) x = r with iterative refinement on the unregularised KKT system.
    Returns (x, z, y) polished (scaled)."""
    lo, up = active_masks(pr, z, y, kind)
    act = lo | up
    dt = x.dtype
    delta = jnp.asarray(tol.polish_delta, dt)
    w = jnp.where(act, 1.0 / delta, 0.0).astype(dt)
    fac = kkt_factor(pr.m, delta, w, st)
    b = jnp.where(up, pr.u, jnp.where(lo, pr.l, 0.0))
    actf = act.astype(dt)

    def kdelta_solve(r1, r2):
        # [[P + dI, A'M], [MA, -d I]] [x; y] = [r1; r2]  =>  y = (M A x - r2) / d
        xs = kkt_solve(pr.m, fac, r1 + at_mul(pr.m, actf * r2, st) / delta, st)
        ys = (actf * a_mul(pr.m, xs, st) - r2) / delta
        return xs, ys

    # target system K0 [x; y] = [-q; M b], K0 = [[P, A'M], [MA, -(I - M)]]
    r1, r2 = -pr.q, actf * b
    xs, ys = kdelta_solve(r1, r2)
    def refine_step(_, c):
        xs, ys = c
        e1 = r1 - (p_mul(pr.m, xs, st) + at_mul(pr.m, actf * ys, st))
        e2 = r2 - (actf * a_mul(pr.m, xs, st) - (1.0 - actf) * ys)
        cx, cy = kdelta_solve(e1, e2)
        return xs + cx, ys + cy

    xs, ys = lax.fori_loop(0, refine, refine_step, (xs, ys))
    ys = actf * ys
    zs = jnp.clip(a_mul(pr.m, xs, st), pr.l, pr.u)
    return xs, zs, ys, lo, up


def adaptive_interval(pr: Problem, kind, fac0: KKTFactor, cfg, tol: Tolerances, st,
                      adaptive: bool = True):
    """The interval of OSQP's own rule: `cfg.check_every` steps with the state's factor, the
    termination check (final at `cfg.max_iter`), then OSQP's residual-balancing rho update
    (refactorising when rho moves by more than `cfg.adaptive_rho_tolerance`). With
    `adaptive=False` rho stays and `fac0` is used throughout (the "fixed" rule)."""
    dt = pr.q.dtype
    sigma = jnp.asarray(cfg.sigma, dt)
    alpha = jnp.asarray(cfg.alpha, dt)

    def inner(_, c):
        x, z, y, fac, rho = c
        rho_v = rho_vector(rho, kind, dt)
        xn, zn, yn = admm_step(pr, fac, rho_v, sigma, alpha, x, z, y, st)
        return xn, zn, yn, fac, rho

    def interval(s: State) -> State:
        fac = s.fac if adaptive else fac0
        x, z, y, _, _ = lax.fori_loop(0, cfg.check_every, inner, (s.x, s.z, s.y, fac, s.rho))
        k = s.k + cfg.check_every
        status, rp, rd = check_status(pr, s.x, s.y, x, z, y, k >= cfg.max_iter, tol, st)
        rho = s.rho
        if adaptive:
            # OSQP's estimate, on scaled residuals
            Ax, Px, ATy = a_mul(pr.m, x, st), p_mul(pr.m, x, st), at_mul(pr.m, y, st)
            rps = _inf_norm(Ax - z) / (jnp.maximum(_inf_norm(Ax), _inf_norm(z)) + 1e-30)
            rds = _inf_norm(Px + pr.q + ATy) / (
                jnp.maximum(jnp.maximum(_inf_norm(Px), _inf_norm(ATy)), _inf_norm(pr.q))
                + 1e-30)
            new = jnp.clip(rho * jnp.sqrt(rps / (rds + 1e-30)), RHO_MIN, RHO_MAX)
            change = ((new > cfg.adaptive_rho_tolerance * rho)
                      | (new * cfg.adaptive_rho_tolerance < rho)) & (status == RUNNING)
            change = change & jnp.isfinite(new)
            rho = jnp.where(change, new, rho)
            fac = lax.cond(change,
                           lambda: kkt_factor(pr.m, sigma, rho_vector(rho, kind, dt), st),
                           lambda: fac)
        return State(x, z, y, k, status, rp, rd, rho, fac)

    return interval


def initial_state(pr: Problem, x0, y0, st, rho=None, fac=None) -> State:
    """k = 0, RUNNING, z = clip(A x0); residuals +inf until the first check."""
    z0 = jnp.clip(a_mul(pr.m, x0, st), pr.l, pr.u)
    inf = jnp.full(jnp.shape(x0)[1:], jnp.inf, x0.dtype)
    k = jnp.zeros(jnp.shape(x0)[1:], jnp.int32)
    return State(x0, z0, y0, k, jnp.full(jnp.shape(x0)[1:], RUNNING, jnp.int32), inf, inf,
                 rho, fac)
