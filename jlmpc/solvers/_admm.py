"""OSQP-style ADMM on a structured, scaled QP: the structure, the reduced KKT factor, the
iteration, termination/infeasibility tests and polishing. Pure functions on arrays; the
structure and the settings are static (hashable) and never traced.

Structure. Rows of A with exactly one nonzero ("bound rows", OSQP-style boxes such as
lambda >= 0) are stored as a value and a column index; the other rows ("general rows") as a
dense block. Variables whose column of P is diagonal and which have a bound row are
"eliminated" (the terminal-hull multipliers lambda, and any diagonally weighted boxed
state/input). With the variables ordered [kept (n1) | eliminated (n2)] and the rows
[general (mg) | bound (mb)], the ADMM matrix

    M = P + sigma I + A' R A = [[H1, 0], [0, D2]] + Ag' Rg Ag,   Ag = [C | B]

is solved through the small SPD matrices  W~ = I + s B D2^-1 B' s  [mg, mg] (s = Rg^1/2)
and  S1 = H1 + C' s W~^-1 s C  [n1, n1], so one iteration costs O(n1^2 + mg^2 + mg nz + mb),
never O(K^2) in the number K of eliminated variables.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.linalg import cho_solve

from jlmpc.solvers._eq_elim import full_row_rank
from jlmpc.solvers._qp import INF
from jlmpc.solvers._status import Status

RHO_MIN = 1e-6
RHO_MAX = 1e6
RHO_EQ_SCALE = 1e3

ROW_INEQ, ROW_EQ, ROW_FREE = 0, 1, 2


@dataclass(frozen=True)
class QPStructure:
    """Static sparsity structure (hashable; safe as a jit static argument).

    var_perm: variable order [kept | eliminated]; row_perm: row order [general | bound];
    bound_cols: for each bound row (in row_perm order), its column in the permuted variable
    order; n1: number of kept variables; mg: number of general rows; row_kind: per original
    row 0 inequality / 1 equality / 2 free, or None to classify from l, u when factorising.
    """

    nz: int
    nc: int
    var_perm: tuple
    row_perm: tuple
    bound_cols: tuple
    n1: int
    mg: int
    row_kind: tuple | None = None
    eq_full_rank: bool = False

    @property
    def n2(self) -> int:
        return self.nz - self.n1

    @property
    def mb(self) -> int:
        return self.nc - self.mg


def dense_structure(nz: int, nc: int) -> QPStructure:
    """No structure assumed: all rows general, all variables kept (always correct)."""
    return QPStructure(nz, nc, tuple(range(nz)), tuple(range(nc)), (), nz, nc, None)


def row_kinds(l, u) -> np.ndarray:
    """0 inequality, 1 equality (l = u finite), 2 free (both sides infinite); numpy. l, u
    [nc] or [k, nc] (k problems: a row is an equality / free only if it is in all of them)."""
    l, u = np.atleast_2d(np.asarray(l, float)), np.atleast_2d(np.asarray(u, float))
    fl, fu = l > -INF, u < INF
    kind = np.zeros(l.shape[1], np.int64)
    kind[(fl & fu & (l == u)).all(0)] = ROW_EQ
    kind[(~fl & ~fu).all(0)] = ROW_FREE
    return kind


def detect_structure(P, A, l=None, u=None) -> QPStructure:
    """Reads the structure from concrete P [nz, nz], A [nc, nz] (and optionally l, u [nc],
    which fix the row kinds used by the rho rule). The result holds only for problems with the
    same sparsity pattern (values may differ).

    Layout (gather/scatter-free under vmap): variables are ordered [kept without a bound row
    | kept with one | eliminated], and the bound rows (one per bounded variable; a second
    bound row on the same variable is treated as a general row) follow the bounded variables
    in order, so bound row i acts on variable nz - mb + i: products with the bound block are
    elementwise on a slice."""
    P, A = np.asarray(P), np.asarray(A)
    nz, nc = P.shape[0], A.shape[0]
    nnz_row = (A != 0).sum(axis=1)
    row_col = {}
    general = []
    for i in range(nc):
        if nnz_row[i] == 1:
            c = int(np.nonzero(A[i])[0][0])
            if c not in row_col:
                row_col[c] = i
                continue
        general.append(i)
    offdiag = (P != 0) & ~np.eye(nz, dtype=bool)
    diag_col = ~offdiag.any(axis=0)
    has_bound = np.zeros(nz, bool)
    has_bound[list(row_col)] = True
    elim = diag_col & has_bound
    keep_nb = np.nonzero(~elim & ~has_bound)[0]
    keep_b = np.nonzero(~elim & has_bound)[0]
    elim_i = np.nonzero(elim)[0]
    var_perm = np.concatenate([keep_nb, keep_b, elim_i]).astype(np.int64)
    bound_vars = np.concatenate([keep_b, elim_i]).astype(np.int64)
    bound = [row_col[int(j)] for j in bound_vars]
    mb = len(bound)
    kinds = None if l is None or u is None else tuple(int(k) for k in row_kinds(l, u))
    eq = [] if kinds is None else [i for i, k in enumerate(kinds) if k == ROW_EQ]
    return QPStructure(nz, nc, tuple(int(i) for i in var_perm),
                       tuple(int(i) for i in np.concatenate([general, bound]).astype(np.int64)),
                       tuple(range(nz - mb, nz)), len(keep_nb) + len(keep_b), len(general),
                       kinds, bool(eq) and full_row_rank(A[eq]))


def _bound_slice(st: QPStructure):
    """The bound rows act on the last mb variables in order (detect_structure's layout)."""
    return st.bound_cols == tuple(range(st.nz - st.mb, st.nz))


# ----------------------------------------------------------------------------- matrices

class Mats(NamedTuple):
    """Scaled problem matrices in permuted structured form.

    P11 [n1, n1], p2 [n2] (diagonal of P on eliminated variables), Ag [mg, nz] (= [C | B]),
    ab [mb] (values of the bound rows)."""

    P11: object
    p2: object
    Ag: object
    ab: object


def to_mats(Pp, Ap, st: QPStructure) -> Mats:
    """Pp, Ap: scaled and already permuted dense P [nz, nz], A [nc, nz]."""
    n1, mg = st.n1, st.mg
    bc = np.asarray(st.bound_cols, np.int64)
    ab = Ap[mg + np.arange(st.mb), bc] if st.mb else jnp.zeros((0,), Ap.dtype)
    return Mats(Pp[:n1, :n1], jnp.diagonal(Pp)[n1:], Ap[:mg], ab)


def col(v, like):
    """v [n] shaped to broadcast against like [n, ...] (problems along trailing axes: the
    batch-last layout of `_admm_batched`; a no-op for single problems)."""
    return jnp.reshape(v, jnp.shape(v) + (1,) * (jnp.ndim(like) - 1))


def p_mul(m: Mats, x, st: QPStructure):
    """P x for x [nz] or [nz, B] (every matvec here also takes a trailing batch axis)."""
    n1 = st.n1
    parts = []
    if n1:
        parts.append(m.P11 @ x[:n1])
    if st.n2:
        parts.append(col(m.p2, x) * x[n1:])
    return jnp.concatenate(parts)


def a_mul(m: Mats, x, st: QPStructure):
    parts = []
    if st.mg:
        parts.append(m.Ag @ x)
    if st.mb:
        xb = x[st.nz - st.mb:] if _bound_slice(st) else x[np.asarray(st.bound_cols, np.int64)]
        parts.append(col(m.ab, x) * xb)
    return jnp.concatenate(parts) if parts else jnp.zeros((0,) + x.shape[1:], x.dtype)


def at_mul(m: Mats, y, st: QPStructure):
    out = jnp.zeros((st.nz,) + y.shape[1:], y.dtype)
    if st.mg:
        out = out + m.Ag.T @ y[:st.mg]
    if st.mb:
        out = out + _bound_scatter(col(m.ab, y) * y[st.mg:], st)
    return out


def _bound_scatter(v, st: QPStructure):
    """v [mb] (per bound row) -> [nz] on the rows' variables (a pad, not a scatter, in the
    detect_structure layout)."""
    rest = v.shape[1:]
    if _bound_slice(st):
        return jnp.concatenate([jnp.zeros((st.nz - st.mb,) + rest, v.dtype), v])
    return jnp.zeros((st.nz,) + rest, v.dtype).at[np.asarray(st.bound_cols, np.int64)].add(v)


def bound_diag(m: Mats, w, st: QPStructure):
    """diag(Ab' diag(w_b) Ab) [nz] for row weights w [nc]."""
    if st.mb:
        return _bound_scatter(w[st.mg:] * m.ab ** 2, st)
    return jnp.zeros((st.nz,), m.ab.dtype)


# ----------------------------------------------------------------------------- KKT factor

class KKTFactor(NamedTuple):
    """Factor of M = P + sigma I + A' diag(w) A (w >= 0 allowed, zero rows drop out).

    L1 [n1, n1] Cholesky of S1, Lw [mg, mg] Cholesky of W~ (identity-sized dummies when a
    block is absent), d2 [n2], s [mg] = sqrt(w_general)."""

    L1: object
    Lw: object
    d2: object
    s: object


def kkt_factor(m: Mats, sigma, w, st: QPStructure) -> KKTFactor:
    n1, mg = st.n1, st.mg
    dt = m.Ag.dtype
    bd = bound_diag(m, w, st)
    s = jnp.sqrt(w[:mg])
    d2 = m.p2 + sigma + bd[n1:]
    C, B = m.Ag[:, :n1], m.Ag[:, n1:]
    sC = s[:, None] * C
    if st.n2 and mg:
        sB = s[:, None] * B
        Wt = jnp.eye(mg, dtype=dt) + (sB / d2[None, :]) @ sB.T
        Lw = jnp.linalg.cholesky(Wt)
    else:
        Lw = jnp.eye(mg, dtype=dt)
    if n1:
        S1 = m.P11 + jnp.diag(sigma + bd[:n1])
        if mg:
            Z = cho_solve((Lw, True), sC) if st.n2 else sC
            S1 = S1 + sC.T @ Z
        S1 = 0.5 * (S1 + S1.T)
        L1 = jnp.linalg.cholesky(S1)
    else:
        L1 = jnp.zeros((0, 0), dt)
    return KKTFactor(L1, Lw, d2, s)


def kkt_solve(m: Mats, f: KKTFactor, r, st: QPStructure):
    """Solves M x = r with the factor (see the module docstring)."""
    n1, n2, mg = st.n1, st.n2, st.mg
    C, B = m.Ag[:, :n1], m.Ag[:, n1:]
    r1, r2 = r[:n1], r[n1:]

    def winv(v):  # W^-1 v = s W~^-1 s v
        return f.s * cho_solve((f.Lw, True), f.s * v) if n2 else f.s * (f.s * v)

    if n2 and mg:
        t = B @ (r2 / f.d2)
    else:
        t = jnp.zeros((mg,), r.dtype)
    parts = []
    if n1:
        rhs1 = r1 - C.T @ winv(t) if (mg and n2) else r1
        x1 = cho_solve((f.L1, True), rhs1)
        parts.append(x1)
        Cx1 = C @ x1 if mg else t
    else:
        Cx1 = jnp.zeros((mg,), r.dtype)
    if n2:
        nu = winv(Cx1 + t) if mg else jnp.zeros((0,), r.dtype)
        x2 = (r2 - (B.T @ nu if mg else 0.0)) / f.d2
        parts.append(x2)
    return jnp.concatenate(parts)


# ----------------------------------------------------------------------------- ADMM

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
    x: object
    z: object
    y: object
    dx: object
    dy: object
    k: object
    status: object
    rho: object
    fac: object  # KKTFactor (loop-invariant unless rho is adapted)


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
    ok_u = jnp.where(ufin, adx <= tol, True)
    ok_l = jnp.where(lfin, adx >= -tol, True)
    tiny = jnp.finfo(dx.dtype).tiny ** 0.5
    return ((ndx > tiny) & (qdx < -pr.c * tol) & (pdx < pr.c * tol)
            & jnp.all(ok_u & ok_l, axis=0))


def admm_step(pr: Problem, fac: KKTFactor, rho_v, sigma, alpha, x, z, y, st):
    rhs = sigma * x - pr.q + at_mul(pr.m, rho_v * z - y, st)
    xt = kkt_solve(pr.m, fac, rhs, st)
    zt = a_mul(pr.m, xt, st)
    xn = alpha * xt + (1.0 - alpha) * x
    zr = alpha * zt + (1.0 - alpha) * z
    zn = jnp.clip(zr + y / rho_v, pr.l, pr.u)
    yn = y + rho_v * (zr - zn)
    return xn, zn, yn


def check_status(pr: Problem, x_prev, y_prev, x, z, y, last, tol: Tolerances, st):
    """The status after a check interval (from x_prev, y_prev to x, z, y): SOLVED,
    PRIMAL_INFEASIBLE, DUAL_INFEASIBLE, NUMERICAL_ERROR, or (last) SOLVED_INACCURATE /
    MAX_ITER, else NOT_RUN. Infeasibility certificates use the change over the whole
    interval: a sum of consecutive steps, less affected by rounding than one step (float32)."""
    rp, rd, nprim, ndual, _ = residuals(pr, x, z, y, st)
    ep = tol.eps_abs + tol.eps_rel * nprim
    ed = tol.eps_abs + tol.eps_rel * ndual
    solved = (rp <= ep) & (rd <= ed)
    pinf = primal_infeasible(pr, y - y_prev, tol.eps_pinf, st)
    dinf = dual_infeasible(pr, x - x_prev, tol.eps_dinf, st)
    bad = ~(jnp.all(jnp.isfinite(x), axis=0) & jnp.all(jnp.isfinite(y), axis=0))
    inacc = (rp <= 10 * ep) & (rd <= 10 * ed)
    status = jnp.where(solved, Status.SOLVED,
             jnp.where(pinf, Status.PRIMAL_INFEASIBLE,
             jnp.where(dinf, Status.DUAL_INFEASIBLE,
             jnp.where(bad, Status.NUMERICAL_ERROR,
             jnp.where(last & inacc, Status.SOLVED_INACCURATE,
             jnp.where(last, Status.MAX_ITER, Status.NOT_RUN))))))
    return status.astype(jnp.int32)


def run_admm(pr: Problem, kind, x0, y0, fac0: KKTFactor, rho0, cfg, tol: Tolerances, st,
             start: State | None = None):
    """The ADMM loop: `check_every` iterations between termination checks, at most
    `max_iter` in total. Returns the final State (status SOLVED, SOLVED_INACCURATE,
    PRIMAL_INFEASIBLE, DUAL_INFEASIBLE, MAX_ITER or NUMERICAL_ERROR).

    start: continue from this state (its x, z, y, k, status; e.g. after the shared phase);
    problems already decided there do not iterate."""
    dt = pr.q.dtype
    sigma = jnp.asarray(cfg.sigma, dt)
    alpha = jnp.asarray(cfg.alpha, dt)
    adaptive = cfg.rho_rule != "fixed"
    if start is None:
        z0 = jnp.clip(a_mul(pr.m, x0, st), pr.l, pr.u)
        s0 = State(x0, z0, y0, jnp.zeros_like(x0), jnp.zeros_like(y0), jnp.int32(0),
                   jnp.int32(Status.NOT_RUN), jnp.asarray(rho0, dt), fac0)
    else:
        s0 = start._replace(rho=jnp.asarray(rho0, dt), fac=fac0)

    def inner(_, c):
        x, z, y, fac, rho = c
        rho_v = rho_vector(rho, kind, dt)
        xn, zn, yn = admm_step(pr, fac, rho_v, sigma, alpha, x, z, y, st)
        return xn, zn, yn, fac, rho

    def body(s: State):
        fac = s.fac if adaptive else fac0
        x, z, y, _, _ = lax.fori_loop(0, cfg.check_every, inner, (s.x, s.z, s.y, fac, s.rho))
        k = s.k + cfg.check_every
        status = check_status(pr, s.x, s.y, x, z, y, k >= cfg.max_iter, tol, st)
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
                      | (new * cfg.adaptive_rho_tolerance < rho)) & (status == Status.NOT_RUN)
            change = change & jnp.isfinite(new)
            rho = jnp.where(change, new, rho)
            fac = lax.cond(change,
                           lambda: kkt_factor(pr.m, sigma, rho_vector(rho, kind, dt), st),
                           lambda: fac)
        return State(x, z, y, x - s.x, y - s.y, k, status, rho, fac)

    return lax.while_loop(lambda s: s.status == Status.NOT_RUN, body, s0)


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
