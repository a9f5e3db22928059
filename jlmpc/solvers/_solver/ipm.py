"""A batched primal-dual interior-point method (Mehrotra predictor-corrector) in pure JAX.

Solves the canonical QP of the bridge (`jlmpc.solvers._qp`)

    minimise 1/2 z'Pz + q'z   subject to   l <= A z <= u,

P symmetric PSD (an LP is P = 0). It jit-compiles with static settings (`IPMSettings`),
vmaps over any of P, q, A, l, u, and runs in float32 or float64; gradients come from the
implicit adjoint (`jlmpc.solvers._adjoint`). Solver object `IPM`; backend name
`solve_qp(..., backend="jax-ipm")`; on the null space of the equality rows it is
`EqualityEliminated(IPM(...))`.

Formulation (static shapes, masks instead of indexing). Every row i has two one-sided slots:
an upper one (a_i'z + s_u = u_i, s_u >= 0, multiplier lam_u >= 0) used where u_i is finite
and l_i != u_i, and a lower one (-a_i'z + s_l = -l_i, lam_l >= 0) used where l_i is finite
and l_i != u_i; a row with l_i = u_i (finite) is an equality a_i'z = u_i with a free
multiplier y_e; a row with both bounds infinite (|bound| >= INF or +-inf) is masked out. The
masks are computed from the values of l, u, so they may differ across a vmapped batch. The
dual returned is y = lam_u - lam_l + y_e (OSQP's convention: P z + q + A'y = 0).

Newton step: the slacks and multipliers of the inequalities are eliminated exactly, giving
the dense normal equations (n x n)

    (P + rho I + A' diag(lam_u/s_u + lam_l/s_l + [eq]/delta) A) dz = r,

factorised once per iteration by Cholesky and used for the predictor, the corrector and a
few steps of iterative refinement against the unregularised system (rho = delta = 0); the
equality rows enter through the dual regularisation delta (a quasi-definite KKT system), so
no equality-constrained solve is needed. With A shared across a vmapped batch (in_axes None)
`A' (d * A)` becomes one large matrix product `[n, m] x [m, B n]` (see `_normal_matrix`),
which is where almost all the work is (m n^2 per problem and iteration). Where A is sparse
(set up from a concrete A whose structurally nonzero pairs (p, q) of A'A are at most a
quarter of n^2, `normal_pairs`; states from `init` only), the normal matrix is assembled from
those pairs only: with K [m, pairs] the products A_ip A_iq (zero columns up to a power of
two, so that LPs of different patterns share compilations), fixed at `init`, it is
`(E^2 d) K` (one [B, m] x [m, pairs] product for a batch, no [B, m, n] intermediate)
scattered into n x n; the same matrix up to rounding (the robust LP of Chapter 6: 659 pairs
instead of 82 x 82).

Scaling: Ruiz equilibration of [[P, A'], [A, 0]] (`jlmpc.solvers._scaling.ruiz`, computed
from P and A only, so a shared A keeps one shared scaling), then a per-problem cost scale
1 / max(|q~|_inf, |P~|_max) (clipped to [1e-4, 1e4]).

Termination (checked after every iteration on the unscaled iterate, infinity norms):
  primal   max violation of l <= Az <= u    <= eps (1 + |Az|)
  dual     |Pz + q + A'y|                    <= eps (1 + max(|Pz|, |q|, |A'y|))
  gap      |p_obj - d_obj|                   <= eps (1 + min(|p_obj|, |d_obj|))
with eps = 1e-8 (float64) / 1e-5 (float32) by default. Infeasibility (checked on the scaled
problem, certificates as in OSQP):
  PRIMAL_INFEASIBLE  the current multiplier y satisfies |A'y| <= eps_inf |y| and
                     sum_i u_i max(y_i, 0) + l_i min(y_i, 0) < -eps_inf |y| (a Farkas
                     certificate; in an infeasible-start IPM on an infeasible problem the
                     multipliers grow along such a direction);
  DUAL_INFEASIBLE    the last search direction d satisfies |P d| <= eps_inf |d|,
                     q'd < -eps_inf |d| and A d in the recession cone of [l, u] (a ray of
                     unboundedness).
Both tests are sound up to eps_inf (a certificate that passes proves infeasibility to that
tolerance) but not complete: a problem on which the iterates do not align with a certificate
within max_iter ends with MAX_ITER. Non-finite iterates (e.g. a failed Cholesky) end with
NUMERICAL_ERROR. When max_iter is reached with all three measures below eps_inaccurate the
status is SOLVED_INACCURATE (x, y, obj returned, as every backend does for that status);
otherwise x, y, obj are NaN unless the status is SOLVED or SOLVED_INACCURATE.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import solve_triangular

from jlmpc.solvers._iterate import RUNNING, run, run_compacted
from jlmpc.solvers._linalg import blocked_chol as _blocked_chol
from jlmpc.solvers._linalg import small_chol as _small_chol
from jlmpc.solvers._linalg.precision import highest
from jlmpc.solvers._qp import INF, clip_bounds, float_dtype
from jlmpc.solvers._solution import Solution, Stats, Status
from jlmpc.solvers._transforms.scaling import ruiz


@dataclass(frozen=True)
class IPMSettings:
    """Static configuration of the interior-point method (hashable: a jit static argument).

    Values left as None resolve by dtype (float64 / float32):
      eps             1e-8 / 1e-5   relative primal, dual and gap tolerance (see module doc)
      eps_inaccurate  1e-5 / 1e-3   at max_iter: below this, SOLVED_INACCURATE
      eps_inf         1e-7 / 1e-5   infeasibility-certificate tolerance
      reg_primal      1e-10 / 1e-7  rho = reg_primal + eps_machine max diag(P + A'WA)
      reg_dual        1e-9 / 1e-4   delta of the equality rows (relative to the scaled rows)
    max_iter: iterations (each one Cholesky factorisation); refine_iters: iterative
    refinement steps per solve (removes the bias of rho and delta); step_fraction: fraction
    of the step to the boundary; scaling_iters: Ruiz passes (0 = none); compact:
    `solve_batch` with compaction (the slow problems go on as smaller batches; the same
    iterations problem by problem, one compiled loop per level: compiles ~2.5x longer);
    inverse_factor: each iteration inverts its Cholesky factor once (one triangular solve
    with n right-hand sides) and applies the 2 (1 + refine_iters) solves as products by the
    inverse, instead of as 4 (1 + refine_iters) triangular solves (for accelerators, where a
    batched triangular solve is many small kernels; refinement absorbs the inverse's
    rounding); blocked_factor: the factor's inverse by 8 x 8 blocks in plain batched products
    (`_linalg.blocked_chol`) instead of the library's Cholesky and triangular solve, the
    solves as with inverse_factor (for accelerators, where the library's batched Cholesky of
    a medium matrix is not one fused kernel).
    """

    max_iter: int = 50
    eps: float | None = None
    eps_inaccurate: float | None = None
    eps_inf: float | None = None
    reg_primal: float | None = None
    reg_dual: float | None = None
    refine_iters: int = 2
    step_fraction: float = 0.99
    scaling_iters: int = 10
    compact: bool = False
    inverse_factor: bool = False
    blocked_factor: bool = False

    def __post_init__(self):
        if int(self.max_iter) < 1:
            raise ValueError(f"IPMSettings: argument 'max_iter' must be >= 1, "
                             f"got {self.max_iter!r}")
        if int(self.refine_iters) < 0 or int(self.scaling_iters) < 0:
            raise ValueError("IPMSettings: arguments 'refine_iters' and 'scaling_iters' must "
                             "be >= 0")
        if not 0.0 < float(self.step_fraction) < 1.0:
            raise ValueError(f"IPMSettings: argument 'step_fraction' must be in (0, 1), "
                             f"got {self.step_fraction!r}")
        for name in ("eps", "eps_inaccurate", "eps_inf", "reg_primal", "reg_dual"):
            v = getattr(self, name)
            if v is not None and not float(v) > 0:
                raise ValueError(f"IPMSettings: argument {name!r} must be > 0, got {v!r}")

    def resolved(self, dtype) -> _Tol:
        f64 = jnp.dtype(dtype) == jnp.float64

        def pick(v, d64, d32):
            return float(v) if v is not None else (d64 if f64 else d32)

        return _Tol(pick(self.eps, 1e-8, 1e-5), pick(self.eps_inaccurate, 1e-5, 1e-3),
                    pick(self.eps_inf, 1e-7, 1e-5), pick(self.reg_primal, 1e-10, 1e-7),
                    pick(self.reg_dual, 1e-9, 1e-4))


class _Tol(NamedTuple):
    eps: float
    eps_inaccurate: float
    eps_inf: float
    reg_primal: float
    reg_dual: float


#: the pair form of the normal matrix is used when its pairs are at most this fraction of
#: n^2 and K has at most `PAIRS_MAX_ENTRIES` entries (268 MB in float64)
PAIRS_MAX_FRACTION = 0.25
PAIRS_MAX_ENTRIES = 1 << 25


def normal_pairs(A) -> tuple | None:
    """The structurally nonzero entries (p <= q) of A'A for a concrete A [m, n], as
    ((p, ...), (q, ...)) (a static, hashable `QPStructure.normal_pairs`), or None where the
    dense normal matrix is cheaper (pairs > PAIRS_MAX_FRACTION n^2) or K too large."""
    nzp = np.asarray(A) != 0
    m, n = nzp.shape
    if n == 0:
        return None
    G = (nzp.T.astype(np.int64) @ nzp.astype(np.int64)) > 0
    G |= np.eye(n, dtype=bool)                   # the diagonal carries the regularisation
    p, q = np.nonzero(np.triu(G))
    if p.size > PAIRS_MAX_FRACTION * n * n or p.size * m > PAIRS_MAX_ENTRIES:
        return None
    return tuple(int(i) for i in p), tuple(int(i) for i in q)


class _Data(NamedTuple):
    """One problem in the scaled space plus what is needed to unscale."""

    P: object   # [n, n] original
    q: object   # [n] original
    A: object   # [m, n] original
    l: object   # [m] original (clipped to +-INF)
    u: object
    Ph: object  # scaled
    qh: object
    Ah: object
    lh: object  # scaled bounds (0 where infinite)
    uh: object
    mu: object  # [m] float masks: upper inequality, lower inequality, equality
    ml: object
    me: object
    D: object   # z = D z~
    E: object   # y = E y~ / cy
    cy: object
    K: object   # [m, pairs] A_ip A_iq of the normal pairs, or None (dense normal matrix)
    index: object  # [n, n] position of (p, q) in the pairs (pairs = a zero), or None


class _State(NamedTuple):
    z: object
    su: object
    sl: object
    lu: object
    ll: object
    ye: object
    dz: object
    k: object
    status: object
    res: object  # [3] primal, dual, gap (relative measures, unscaled)
    Az: object   # A~ z and A~' y~ of this iterate (y~ = mu lu - ml ll + me ye), from `_check`
    Aty: object  # (or `_start`): the next iteration's residuals and the measures share them
    Adz: object  # A~ dz of the last direction (the dual-infeasibility certificate)


def _limit(v):
    return jnp.where(v < 1e-4, 1.0, jnp.minimum(v, 1e4))


class _Shared(NamedTuple):
    """What every problem of a batch with the same P, A shares: the raw and scaled matrices,
    the Ruiz scaling and the normal pairs."""

    P: object
    A: object
    Ph: object  # scaled P, before the per-problem cost scale
    Ah: object
    D: object
    E: object
    c: object
    K: object
    index: object


#: the fields of `_Data` that differ between the problems of a batch sharing P, A
_PER_PROBLEM = ("q", "l", "u", "Ph", "qh", "lh", "uh", "mu", "ml", "me", "cy")


def _scaled(P, A, scaling_iters, K=None, index=None) -> _Shared:
    Ph, Ah, (D, E, c) = ruiz(P, A, scaling_iters)
    return _Shared(P, A, Ph, Ah, D, E, c, K, index)


def _prepare_problem(sh: _Shared, q, l, u) -> _Data:
    dt = sh.P.dtype
    l, u = clip_bounds(l, dt), clip_bounds(u, dt)
    fl, fu = l > -INF, u < INF
    eq = fl & fu & (l == u)
    mu = (fu & ~eq).astype(dt)
    ml = (fl & ~eq).astype(dt)
    me = eq.astype(dt)
    qh = sh.c * sh.D * q
    cs = 1.0 / _limit(jnp.maximum(jnp.max(jnp.abs(qh), initial=0.0),
                                  jnp.max(jnp.abs(sh.Ph), initial=0.0)))
    Ph, qh = cs * sh.Ph, cs * qh
    lh = jnp.where(fl, sh.E * l, 0.0)
    uh = jnp.where(fu, sh.E * u, 0.0)
    return _Data(sh.P, q, sh.A, l, u, Ph, qh, sh.Ah, lh, uh, mu, ml, me, sh.D, sh.E,
                 sh.c * cs, sh.K, sh.index)


def _join(sh: _Shared, per: dict) -> _Data:
    return _Data(sh.P, per["q"], sh.A, per["l"], per["u"], per["Ph"], per["qh"], sh.Ah,
                 per["lh"], per["uh"], per["mu"], per["ml"], per["me"], sh.D, sh.E, per["cy"],
                 sh.K, sh.index)


def _normal_matrix(dat: _Data, d):
    """A~' diag(d) A~ [n, n] (A~ = diag(E) A diag(D)). Dense: `A'(d * A)`, so that under vmap
    with A~ unbatched and d batched [B, m] it lowers to ONE matrix product [n, m] x [m, B n]
    (dot_general keeps the batch axis of d as a free dimension). Pair form (module doc):
    D_p D_q sum_i E_i^2 d_i A_ip A_iq for the normal pairs, zero elsewhere."""
    if dat.K is None:
        return dat.Ah.T @ (d[:, None] * dat.Ah)
    h = (dat.E * dat.E * d) @ dat.K
    h = jnp.concatenate([h, jnp.zeros((1,), h.dtype)])
    return dat.D[:, None] * h[dat.index] * dat.D[None, :]


def _unscale(dat: _Data, z, lu, ll, ye):
    y = dat.mu * lu - dat.ml * ll + dat.me * ye
    return dat.D * z, dat.E * y / dat.cy, dat.E * lu / dat.cy, dat.E * ll / dat.cy, \
        dat.E * ye / dat.cy


def _measures(dat: _Data, z, lu, ll, ye, Az, Aty):
    """Relative primal, dual and gap measures of the unscaled iterate (see module doc), from
    the scaled products Az = A~ z, Aty = A~' y~ (A x = A~ z / E, A' y = A~' y~ / (D cy))."""
    x, y, yu, yl, yeq = _unscale(dat, z, lu, ll, ye)
    act = (dat.mu + dat.ml + dat.me) > 0
    Ax = Az / dat.E
    viol = jnp.maximum(dat.mu * jnp.maximum(Ax - dat.u, 0.0),
                       dat.ml * jnp.maximum(dat.l - Ax, 0.0))
    viol = jnp.maximum(viol, dat.me * jnp.abs(Ax - dat.u))
    rp = jnp.max(viol, initial=0.0) / (1.0 + jnp.max(jnp.where(act, jnp.abs(Ax), 0.0),
                                                      initial=0.0))
    Px = dat.P @ x
    Aty = Aty / (dat.D * dat.cy)
    rd = jnp.max(jnp.abs(Px + dat.q + Aty), initial=0.0) / (
        1.0 + jnp.maximum(jnp.max(jnp.abs(Px), initial=0.0),
                          jnp.maximum(jnp.max(jnp.abs(dat.q), initial=0.0),
                                      jnp.max(jnp.abs(Aty), initial=0.0))))
    xPx = x @ Px
    pobj = 0.5 * xPx + dat.q @ x
    uu = jnp.where(dat.mu + dat.me > 0, dat.u, 0.0)
    ll_ = jnp.where(dat.ml > 0, dat.l, 0.0)
    dobj = -0.5 * xPx - uu @ (dat.mu * yu + dat.me * yeq) + ll_ @ (dat.ml * yl)
    gap = jnp.abs(pobj - dobj) / (1.0 + jnp.minimum(jnp.abs(pobj), jnp.abs(dobj)))
    return jnp.stack([rp, rd, gap])


def _certificates(dat: _Data, lu, ll, ye, dz, Aty, Ad, eps_inf):
    """(primal infeasible, dual infeasible) from the scaled multipliers y~ (Aty = A~' y~) and
    the last direction dz (Ad = A~ dz)."""
    y = dat.mu * lu - dat.ml * ll + dat.me * ye
    ny = jnp.max(jnp.abs(y), initial=0.0)
    supp = dat.uh @ jnp.where((dat.mu + dat.me) > 0, jnp.maximum(y, 0.0), 0.0) + \
        dat.lh @ jnp.where((dat.ml + dat.me) > 0, jnp.minimum(y, 0.0), 0.0)
    pinf = (ny > 0) & (jnp.max(jnp.abs(Aty), initial=0.0) <= eps_inf * ny) & \
        (supp < -eps_inf * ny)
    nd = jnp.max(jnp.abs(dz), initial=0.0)
    tol = eps_inf * nd
    cone = jnp.all(jnp.where(dat.mu > 0, Ad <= tol, True) & jnp.where(dat.ml > 0, Ad >= -tol, True)
                   & jnp.where(dat.me > 0, jnp.abs(Ad) <= tol, True))
    dinf = (nd > 0) & (jnp.max(jnp.abs(dat.Ph @ dz), initial=0.0) <= tol) & \
        (dat.qh @ dz < -tol) & cone
    return pinf, dinf


def _max_step(v, dv, mask):
    ratio = jnp.where((mask > 0) & (dv < 0), -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.min(ratio, initial=jnp.inf)


def _initial_point(dat: _Data, tol: _Tol):
    dt = dat.Ph.dtype
    n = dat.Ph.shape[0]
    act = dat.mu + dat.ml + dat.me
    both = dat.mu * dat.ml
    target = jnp.where(dat.me > 0, dat.uh,
                       jnp.where(both > 0, 0.5 * (dat.lh + dat.uh),
                                 jnp.where(dat.mu > 0, dat.uh, dat.lh)))
    M = dat.Ph + _normal_matrix(dat, act)
    reg = tol.reg_primal * (1.0 + jnp.max(jnp.diag(M), initial=0.0)) + 1e-6
    M = M + reg * jnp.eye(n, dtype=dt)
    L = _small_chol.factor(M)
    z = _small_chol.solve(L, -dat.qh + dat.Ah.T @ (act * target))
    Az = dat.Ah @ z
    one = jnp.ones_like(Az)
    su = jnp.where(dat.mu > 0, jnp.maximum(dat.uh - Az, 1.0), one)
    sl = jnp.where(dat.ml > 0, jnp.maximum(Az - dat.lh, 1.0), one)
    return z, su, sl, one, one, jnp.zeros_like(Az)


def _iterate(dat: _Data, tol: _Tol, cfg: IPMSettings, st: _State) -> _State:
    dt = dat.Ph.dtype
    n = dat.Ph.shape[0]
    mu_, ml_, me_ = dat.mu, dat.ml, dat.me
    z, su, sl, lu, ll, ye = st.z, st.su, st.sl, st.lu, st.ll, st.ye
    Ah, Ph = dat.Ah, dat.Ph
    inv_delta = 1.0 / tol.reg_dual
    Az = st.Az
    rd = Ph @ z + dat.qh + st.Aty
    ru = mu_ * (Az + su - dat.uh)
    rl = ml_ * (-Az + sl + dat.lh)
    re = me_ * (Az - dat.uh)
    n_ineq = jnp.maximum(jnp.sum(mu_) + jnp.sum(ml_), 1.0)
    mu = (mu_ @ (su * lu) + ml_ @ (sl * ll)) / n_ineq
    wu = mu_ * lu / su
    wl = ml_ * ll / sl
    M = Ph + _normal_matrix(dat, wu + wl + me_ * inv_delta)
    # primal regularisation: absolute + proportional to the inequality part of the diagonal
    # (not to the 1/delta of the equality rows, which would swamp it)
    d_ineq = jnp.diag(Ph) + (Ah * Ah).T @ (wu + wl)
    rho = tol.reg_primal + jnp.finfo(dt).eps * jnp.max(d_ineq, initial=0.0)
    M = M + rho * jnp.eye(n, dtype=dt)
    if cfg.blocked_factor:
        L, Li = None, _blocked_chol.factor_inverse(M)[1]
    else:
        L = _small_chol.factor(M)
        Li = solve_triangular(L, jnp.eye(n, dtype=dt), lower=True) if cfg.inverse_factor \
            else None

    def chol_solve(b):
        return _small_chol.solve(L, b) if Li is None else Li.T @ (Li @ b)

    def core(rd_, gu, gl, re_):
        rhs = -rd_ - Ah.T @ (gu - gl + me_ * re_ * inv_delta)
        dz = chol_solve(rhs)
        Adz = Ah @ dz
        return dz, Adz, wu * Adz + gu, -wl * Adz + gl, me_ * (Adz + re_) * inv_delta

    def newton(rcu, rcl):
        gu = mu_ * (lu * ru - rcu) / su
        gl = ml_ * (ll * rl - rcl) / sl
        dz, Adz, dlu, dll, dye = core(rd, gu, gl, re)
        for _ in range(cfg.refine_iters):  # against rho = delta = 0
            e1 = -rd - (Ph @ dz + Ah.T @ (mu_ * dlu - ml_ * dll + me_ * dye))
            e2 = -re - me_ * Adz
            # the inequality rows are exact given dz: dl = w (+-A dz) + g
            c_dz, c_Adz, c_lu, c_ll, c_ye = core(-e1, jnp.zeros_like(gu), jnp.zeros_like(gl),
                                                 -e2)
            # A~ dz by linearity (A~ (dz + c) = A~ dz + A~ c): no product of its own
            dz, Adz, dlu, dll, dye = dz + c_dz, Adz + c_Adz, dlu + c_lu, dll + c_ll, dye + c_ye
        dlu = wu * Adz + gu   # consistent with the refined dz
        dll = -wl * Adz + gl
        dsu = mu_ * (-ru - Adz)
        dsl = ml_ * (-rl + Adz)
        return dz, Adz, dsu, dsl, dlu, dll, dye

    def step_len(dsu, dsl, dlu, dll):
        a = jnp.minimum(jnp.minimum(_max_step(su, dsu, mu_), _max_step(sl, dsl, ml_)),
                        jnp.minimum(_max_step(lu, dlu, mu_), _max_step(ll, dll, ml_)))
        return a

    # predictor (affine scaling)
    dz_a, _, dsu_a, dsl_a, dlu_a, dll_a, _ = newton(mu_ * su * lu, ml_ * sl * ll)
    a_aff = jnp.minimum(1.0, step_len(dsu_a, dsl_a, dlu_a, dll_a))
    mu_aff = (mu_ @ ((su + a_aff * dsu_a) * (lu + a_aff * dlu_a))
              + ml_ @ ((sl + a_aff * dsl_a) * (ll + a_aff * dll_a))) / n_ineq
    sigma = jnp.clip((mu_aff / jnp.maximum(mu, jnp.finfo(dt).tiny)) ** 3, 0.0, 1.0)
    # corrector (Mehrotra), same factor
    # centring target, floored: past the attainable accuracy (float32) Mehrotra's sigma -> 0
    # would drive s * lam to 0 and the weights lam / s to overflow
    # floor: total gap >= 1e-2 eps (float64); s * lam >= 1e-3 eps each (float32, where the
    # weights lam / s must stay well inside the float32 range for the Cholesky)
    floor = 1e-2 * tol.eps / n_ineq if dt == jnp.float64 else 1e-3 * tol.eps
    target = jnp.maximum(sigma * mu, floor)
    rcu = mu_ * (su * lu + dsu_a * dlu_a - target)
    rcl = ml_ * (sl * ll + dsl_a * dll_a - target)
    dz, Adz, dsu, dsl, dlu, dll, dye = newton(rcu, rcl)
    a = jnp.minimum(1.0, cfg.step_fraction * step_len(dsu, dsl, dlu, dll))
    one = jnp.ones_like(su)
    z = z + a * dz
    su = jnp.where(mu_ > 0, su + a * dsu, one)
    sl = jnp.where(ml_ > 0, sl + a * dsl, one)
    lu = jnp.where(mu_ > 0, lu + a * dlu, one)
    ll = jnp.where(ml_ > 0, ll + a * dll, one)
    ye = me_ * (ye + a * dye)
    return _check(dat, tol, st._replace(z=z, su=su, sl=sl, lu=lu, ll=ll, ye=ye, dz=dz,
                                        k=st.k + 1, Adz=Adz))


def _products(dat: _Data, z, lu, ll, ye):
    """(A~ z, A~' y~) of an iterate: the two products by A~ it needs before the next step."""
    return dat.Ah @ z, dat.Ah.T @ (dat.mu * lu - dat.ml * ll + dat.me * ye)


def _check(dat: _Data, tol: _Tol, st: _State) -> _State:
    Az, Aty = _products(dat, st.z, st.lu, st.ll, st.ye)
    res = _measures(dat, st.z, st.lu, st.ll, st.ye, Az, Aty)
    pinf, dinf = _certificates(dat, st.lu, st.ll, st.ye, st.dz, Aty, st.Adz, tol.eps_inf)
    finite = jnp.all(jnp.isfinite(st.z)) & jnp.all(jnp.isfinite(st.lu)) & \
        jnp.all(jnp.isfinite(st.ll)) & jnp.all(jnp.isfinite(st.ye))
    solved = jnp.all(res <= tol.eps)
    status = jnp.where(~finite, int(Status.NUMERICAL_ERROR),
                       jnp.where(solved, int(Status.SOLVED),
                                 jnp.where(pinf, int(Status.PRIMAL_INFEASIBLE),
                                           jnp.where(dinf, int(Status.DUAL_INFEASIBLE),
                                                     RUNNING))))
    return st._replace(status=status.astype(jnp.int32), res=jnp.where(finite, res, jnp.inf),
                       Az=Az, Aty=Aty)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["P", "A", "K", "index"],
                   meta_fields=[])
@dataclass(frozen=True)
class IPMState:
    """What `IPM.init` keeps: the raw P [nz, nz], A [nc, nz] (scaling is computed from them
    inside each solve; with P, A unbatched under `vmap` it is computed once) and, where the
    structure gives `normal_pairs`, K [nc, pairs] and index [nz, nz] (`_normal_matrix`)."""

    P: object
    A: object
    K: object = None
    index: object = None


def active_masks(A, x, y, l, u):
    """The active set at (x, y), unscaled, by the ADMM's rule (lower active where
    A x - l < -y, upper where u - A x < y; equality rows by the sign of y)."""
    Ax = A @ x
    eqm = l == u
    up = ((u - Ax) < y) | (eqm & (y >= 0))
    lo = (((Ax - l) < -y) | (eqm & (y < 0))) & ~up
    return lo, up


@dataclass(frozen=True)
class IPM:
    """The JAX interior-point solver object; `settings` an `IPMSettings`. Warm starts are
    ignored (an interior point starts from its own centred point)."""

    settings: IPMSettings = field(default_factory=IPMSettings)

    def init(self, P, A, L, U, Q, structure) -> IPMState:
        dt = float_dtype(P, A)
        P, A = jnp.asarray(P, dt), jnp.asarray(A, dt)
        pairs = None if structure is None else structure.normal_pairs
        if pairs is None:
            return IPMState(P, A)
        p, q = (np.asarray(v, np.int32) for v in pairs)
        width = max(64, 1 << (p.size - 1).bit_length())    # zero columns: few K shapes compile
        index = np.full((A.shape[1], A.shape[1]), width, np.int32)
        index[p, q] = index[q, p] = np.arange(p.size, dtype=np.int32)
        K = jnp.zeros((A.shape[0], width), dt).at[:, :p.size].set(A[:, p] * A[:, q])
        return IPMState(P, A, K, jnp.asarray(index))

    def _inputs(self, s: IPMState, q, l, u):
        P, A = s.P, s.A
        dt = jnp.result_type(P, q, A, l, u)
        if not jnp.issubdtype(dt, jnp.floating):
            dt = jnp.result_type(float)
        P, q, A, l, u = (jnp.asarray(a, dt) for a in (P, q, A, l, u))
        K = None if s.K is None else jnp.asarray(s.K, dt)
        return _scaled(P, A, self.settings.scaling_iters, K, s.index), q, l, u, \
            self.settings.resolved(dt)

    @staticmethod
    def _start(dat: _Data, tol: _Tol) -> _State:
        z, su, sl, lu, ll, ye = _initial_point(dat, tol)
        Az, Aty = _products(dat, z, lu, ll, ye)
        return _State(z, su, sl, lu, ll, ye, jnp.zeros_like(z), jnp.int32(0),
                      jnp.int32(RUNNING), jnp.full((3,), jnp.inf, z.dtype), Az, Aty,
                      jnp.zeros_like(Az))

    @staticmethod
    def _finish(dat: _Data, st: _State, tol: _Tol, l, u):
        status = jnp.where(st.status != RUNNING, st.status,
                           jnp.where(jnp.all(st.res <= tol.eps_inaccurate),
                                     int(Status.SOLVED_INACCURATE), int(Status.MAX_ITER)))
        x, y, *_ = _unscale(dat, st.z, st.lu, st.ll, st.ye)
        ok = (status == int(Status.SOLVED)) | (status == int(Status.SOLVED_INACCURATE))
        obj = 0.5 * x @ (dat.P @ x) + dat.q @ x
        nan = jnp.asarray(jnp.nan, x.dtype)
        masks = active_masks(dat.A, x, y, l, u)
        stats = Stats(st.k.astype(jnp.int32), st.res[0], st.res[1], st.res[2])
        return Solution(jnp.where(ok, x, nan), jnp.where(ok, y, nan), jnp.where(ok, obj, nan),
                        status.astype(jnp.int32), stats), masks

    @highest
    def solve(self, s: IPMState, q, l, u, x0=None, y0=None):
        """One problem: q [nz], l, u [nc]; returns (Solution, active masks)."""
        sh, q, l, u, tol = self._inputs(s, q, l, u)
        dat = _prepare_problem(sh, q, l, u)
        st = run(functools.partial(_iterate, dat, tol, self.settings), self._start(dat, tol),
                 self.settings.max_iter)
        return self._finish(dat, st, tol, l, u)

    @highest
    def solve_batch(self, s: IPMState, Q, L, U, X0, Y0):
        """`solve` for a batch Q [B, nz], L, U [B, nc] sharing P, A (one matrix product per
        iteration for the batch): vmap of `solve`, or with `settings.compact` compaction
        (`_iterate.run_compacted`, batch-first): once half the problems have stopped the
        others go on as a batch of half the size, so the batch does not cost B x its slowest
        problem's iterations. Problem by problem the iterations are `solve`'s (tested)."""
        if not self.settings.compact:
            return jax.vmap(self.solve, in_axes=(None, 0, 0, 0, 0, 0))(s, Q, L, U, X0, Y0)
        sh, Q, L, U, tol = self._inputs(s, Q, L, U)

        def start(q, l, u):
            dat = _prepare_problem(sh, q, l, u)
            return {f: getattr(dat, f) for f in _PER_PROBLEM}, self._start(dat, tol)

        def interval(per, st):
            return jax.vmap(lambda p, x: _iterate(_join(sh, p), tol, self.settings, x))(per, st)

        per, st = jax.vmap(start)(Q, L, U)
        st = run_compacted(interval, per, st, self.settings.max_iter, axis=0)
        return jax.vmap(lambda p, x, l, u: self._finish(_join(sh, p), x, tol, l, u))(
            per, st, L, U)
