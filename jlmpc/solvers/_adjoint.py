"""The one adjoint of the JAX solvers: implicit differentiation of the KKT conditions at the
returned solution (`ImplicitKKT`), a custom VJP around ANY JAX solver object's `solve` or
`solve_batch`, so every JAX solver (the ADMM, the interior point, either with the equality
rows eliminated) is differentiable with respect to P, q, A, l, u, whatever its iterations.

At a solution with active-set mask m (lower rows `lo`, upper rows `up`, m = lo | up):

    P x + q + A' y = 0,     m_i (A_i x - b_i) = 0,     (1 - m_i) y_i = 0,

b_i = u_i on upper-active rows and l_i on lower-active ones. Differentiating,

    K [dx; dy] = -[dP x + dq + dA' y;  m o (dA x - db)],   K = [[P, A' M], [M A, -(I - M)]],

K symmetric, so a VJP is one solve with K. Where K is singular (degenerate points: linearly
dependent active rows, P singular on the active null space) the solve is regularised by
delta ~ eps^(3/4) with two refinement steps, which returns a minimum-norm-like answer rather
than NaN; at weakly active rows (y_i = 0 and slack 0) the mask picks one one-sided derivative.
The solver supplies the masks (its own active-set rule); the state's raw `P` and `A` fields
receive the cotangents (every other leaf of the state is set-up data: zero). A batched solve
sharing one state sums the per-problem cotangents of P and A. Warm starts get zero cotangents;
the statistics are not differentiated.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import lu_factor, lu_solve

from jlmpc.solvers._linalg.precision import highest
from jlmpc.solvers._solution import usable


def kkt_vjp(P, A, q, x, y, lo, up, gx, gy, gobj):
    """Cotangents (gP, gq, gA, gl, gu) of a QP solution.

    P [nz, nz], A [nc, nz], q [nz], x [nz], y [nc], lo/up [nc] bool; gx [nz], gy [nc],
    gobj [] the output cotangents. gP is symmetric (P is a symmetric parameter)."""
    dt = x.dtype
    nz = x.shape[0]
    m = (lo | up).astype(dt)
    gx_eff = gx + gobj * (P @ x + q)
    K = jnp.block([[P, A.T * m[None, :]], [m[:, None] * A, -jnp.diag(1.0 - m)]])
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(K)))
    delta = scale * jnp.finfo(dt).eps ** 0.75
    reg = jnp.concatenate([jnp.full((nz,), delta, dt), -delta * m])
    lu = lu_factor(K + jnp.diag(reg))
    g = jnp.concatenate([gx_eff, m * gy])
    w = lu_solve(lu, g)
    for _ in range(2):
        w = w + lu_solve(lu, g - K @ w)
    wx, wy = w[:nz], m * w[nz:]
    gq = -wx + gobj * x
    gP = -0.5 * (jnp.outer(wx, x) + jnp.outer(x, wx)) + 0.5 * gobj * jnp.outer(x, x)
    gA = -(jnp.outer(y, wx) + jnp.outer(wy, x))
    gu = jnp.where(up, wy, 0.0)
    gl = jnp.where(lo, wy, 0.0)
    return gP, gq, gA, gl, gu


def _zero_cotangent(a):
    a = jnp.asarray(a)
    if jnp.issubdtype(a.dtype, jnp.inexact):
        return jnp.zeros_like(a)
    return np.zeros(a.shape, jax.dtypes.float0)


def state_cotangent(state, gP, gA):
    """The cotangent of a solver state pytree with raw fields P, A (every other leaf zero)."""
    zeros = jax.tree_util.tree_map(_zero_cotangent, state)
    return dataclasses.replace(zeros, P=gP.astype(state.P.dtype), A=gA.astype(state.A.dtype))


def _like(gv, v):
    """gv cast and shaped like the primal input v (a cotangent must match it)."""
    return jnp.asarray(gv).astype(jnp.result_type(v)).reshape(jnp.shape(v))


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _solve(solver, batched: bool, state, q, l, u, x0, y0):
    fn = solver.solve_batch if batched else solver.solve
    return fn(state, q, l, u, x0, y0)[0]


def _fwd(solver, batched, state, q, l, u, x0, y0):
    fn = solver.solve_batch if batched else solver.solve
    sol, (lo, up) = fn(state, q, l, u, x0, y0)
    return sol, (state, q, sol.x, sol.y, lo, up, l, u, x0, y0)


@highest
def _bwd(solver, batched, res, g):
    state, q, x, y, lo, up, l, u, x0, y0 = res
    dt = x.dtype
    P, A = state.P, state.A

    def one(q, x, y, lo, up, gx, gy, gobj):
        return kkt_vjp(P, A, q, x, y, lo, up, gx, gy, gobj)

    args = (jnp.asarray(q, dt), x, y, lo, up, g.x.astype(dt), g.y.astype(dt),
            jnp.asarray(g.obj, dt))
    if batched:
        gP, gq, gA, gl, gu = jax.vmap(one)(*args)
        gP, gA = gP.sum(0), gA.sum(0)
    else:
        gP, gq, gA, gl, gu = one(*args)
    return (state_cotangent(state, gP, gA), _like(gq, q), _like(gl, l), _like(gu, u),
            jnp.zeros_like(x0), jnp.zeros_like(y0))


_solve.defvjp(_fwd, _bwd)


@dataclasses.dataclass(frozen=True)
class ImplicitKKT:
    """The implicit adjoint (module docstring): the default, and so far the only, adjoint."""

    def apply(self, solver, batched: bool, state, q, l, u, x0, y0):
        """solver.solve(_batch)(state, q, l, u, x0, y0) with the implicit VJP; a Solution."""
        return _solve(solver, batched, state, q, l, u, x0, y0)


# ----------------------------------------------------------------------------- forward mode

def _kkt_weights(A, x, y, l, u, lo, up, tau):
    """Per row: the weight w [nc] of "active" in the linearised complementarity
    w (A_i dx - db_i) - (1 - w) dy_i = 0 and which bound moves (upper [nc] bool).

    tau = 0: w = the solver's active mask (exact). tau > 0: the barrier relaxation
    s_i y_i = tau of each row's nearer side (slack s_i, multiplier |y_i|), at the point of
    the central path with the solution's s_i - |y_i| (the Chen-Harker-Kanzow-Smale pair),
    w = y' / (s' + y'); rows with l = u stay active (w = 1)."""
    dt = x.dtype
    m = (lo | up).astype(dt)
    if tau == 0.0:
        return m, up
    Ax = A @ x
    su, sl = u - Ax, Ax - l
    upper = jnp.where(lo, False, jnp.where(up, True, su <= sl))
    s = jnp.maximum(jnp.where(upper, su, sl), 0.0)
    s = jnp.minimum(s, 1.0 / jnp.finfo(dt).eps)         # infinite bounds: inactive
    yy = jnp.abs(y)
    d = s - yy
    r = jnp.sqrt(d * d + 4.0 * tau)
    yp, sp_ = 0.5 * (r - d), 0.5 * (r + d)
    w = yp / (yp + sp_)
    return jnp.where(l == u, 1.0, w).astype(dt), upper


def kkt_jvp(P, A, q, l, u, x, y, lo, up, dP, dq, dA, dl, du, tau: float = 0.0):
    """Tangents (dx, dy, dobj) of a QP solution from the tangents of (P, q, A, l, u).

    Linearised KKT conditions with row weights w (`_kkt_weights`; w = the active mask when
    tau = 0):  P dx + A' dy = -(dP x + dq + dA' y),  w (A dx + dA x - db) - (1 - w) dy = 0,
    db = du on upper-active rows, dl on lower-active ones. Linear in the tangents (K depends
    on the solution only), so JAX's transposition of this map is the VJP; the factor of K is
    rematerialised there (jax.checkpoint), not stored per problem. Regularised and refined as
    `kkt_vjp` where K is singular."""
    nz = x.shape[0]
    w, upper = _kkt_weights(A, x, y, l, u, lo, up, tau)
    db = jnp.where(upper, du, dl)
    r1 = -(dP @ x + dq + dA.T @ y)
    r2 = -w * (dA @ x - db)

    v = _weighted_kkt_solve(P, A, w, r1, r2)
    dx, dy = v[:nz], v[nz:]
    dobj = 0.5 * x @ (dP @ x) + dq @ x + (P @ x + q) @ dx
    return dx, dy, dobj


@functools.partial(jax.checkpoint, prevent_cse=False)
def _weighted_kkt_solve(P, A, w, r1, r2):
    """[dx; dy] solving [[P, A'], [w A, -(I - w)]] [dx; dy] = [r1; r2] (linear in r1, r2;
    rematerialised under transposition, so no factor is stored per problem), regularised by
    delta ~ eps^(3/4) with two refinement steps as `kkt_vjp`."""
    dt = P.dtype
    nz = P.shape[0]
    K = jnp.block([[P, A.T], [w[:, None] * A, -jnp.diag(1.0 - w)]])
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(K)))
    delta = scale * jnp.finfo(dt).eps ** 0.75
    reg = jnp.concatenate([jnp.full((nz,), delta, dt), -delta * w])
    lu = lu_factor(jax.lax.stop_gradient(K + jnp.diag(reg)))
    g = jnp.concatenate([r1, r2])
    v = lu_solve(lu, g)
    for _ in range(2):
        v = v + lu_solve(lu, g - K @ v)
    return v


def kkt_jvp_reduced(red, eq_rows, in_rows, P, A, q, l, u, x, y, lo, up, dP, dq, dA, dl, du,
                    tau: float = 0.0):
    """`kkt_jvp` on the null space of the equality rows (always active): with the
    reduction of `EqualityEliminated` (Z, G, Pr = Z'PZ, Ar = A_I Z), dx = G r_E + Z dv and
    the weighted KKT system is solved in (dv, dy_I) only ([nw + mI] instead of [nz + nc]);
    dy_E = G'(r1 - P dx - A_I' dy_I). The same derivative as `kkt_jvp`."""
    eq, ineq = np.asarray(eq_rows, np.int64), np.asarray(in_rows, np.int64)
    w, upper = _kkt_weights(A, x, y, l, u, lo, up, tau)
    db = jnp.where(upper, du, dl)
    dAx = dA @ x
    r1 = -(dP @ x + dq + dA.T @ y)
    xp = red.G @ (db[eq] - dAx[eq])
    wI = w[ineq]
    AI = A[ineq]
    gv = red.Z.T @ (r1 - P @ xp)
    rI = wI * (db[ineq] - dAx[ineq]) - wI * (AI @ xp)
    v = _weighted_kkt_solve(red.Pr, red.Ar, wI, gv, rI)
    nw = red.Pr.shape[0]
    dv, dyI = v[:nw], v[nw:]
    dx = xp + red.Z @ dv
    dyE = red.G.T @ (r1 - P @ dx - AI.T @ dyI)
    dy = jnp.zeros((A.shape[0],), x.dtype).at[ineq].set(dyI).at[eq].set(dyE)
    dobj = 0.5 * x @ (dP @ x) + dq @ x + (P @ x + q) @ dx
    return dx, dy, dobj


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1, 2))
def _solve_fwd(solver, batched: bool, tau: float, state, q, l, u, x0, y0):
    fn = solver.solve_batch if batched else solver.solve
    return fn(state, q, l, u, x0, y0)[0]


@_solve_fwd.defjvp
@highest
def _solve_fwd_jvp(solver, batched, tau, primals, tangents):
    state, q, l, u, x0, y0 = primals
    dstate, dq, dl, du, _, _ = tangents
    fn = solver.solve_batch if batched else solver.solve
    sol, (lo, up) = fn(state, q, l, u, x0, y0)
    dt = sol.x.dtype
    P, A = state.P, state.A
    dP, dA = dstate.P.astype(dt), dstate.A.astype(dt)
    ok = usable(sol.status)
    # EqualityEliminated's state: its reduction serves the derivative too (smaller system)
    reduced = all(hasattr(state, k) for k in ("red", "eq_rows", "in_rows")) \
        and len(state.eq_rows) > 0

    def one(q, l, u, x, y, lo, up, ok, dq, dl, du):
        # a failed problem has NaN x, y: linearise at zeros, and give zero tangents
        x, y = jnp.where(ok, x, 0.0), jnp.where(ok, y, 0.0)
        lo, up = lo & ok, up & ok
        finite = lambda v: jnp.where(jnp.isfinite(v), v, 0.0)  # noqa: E731
        if reduced:
            dx, dy, dobj = kkt_jvp_reduced(state.red, state.eq_rows, state.in_rows, P, A, q,
                                           finite(l), finite(u), x, y, lo, up, dP, dq, dA,
                                           dl, du, tau)
        else:
            dx, dy, dobj = kkt_jvp(P, A, q, finite(l), finite(u), x, y, lo, up, dP, dq, dA,
                                   dl, du, tau)
        return jnp.where(ok, dx, 0.0), jnp.where(ok, dy, 0.0), jnp.where(ok, dobj, 0.0)

    def cast(v, like):
        return jnp.broadcast_to(jnp.asarray(v, dt), jnp.shape(like))

    args = (cast(q, sol.x), cast(l, sol.y), cast(u, sol.y), sol.x, sol.y, lo, up, ok,
            cast(dq, sol.x), cast(dl, sol.y), cast(du, sol.y))
    dx, dy, dobj = jax.vmap(one)(*args) if batched else one(*args)
    def zero(a):
        if jnp.issubdtype(jnp.result_type(a), jnp.inexact):
            return jnp.zeros_like(a)
        return np.zeros(np.shape(a), jax.dtypes.float0)

    ts = sol._replace(x=dx, y=dy, obj=dobj, status=zero(sol.status),
                      stats=jax.tree_util.tree_map(zero, sol.stats))
    return sol, ts


@dataclasses.dataclass(frozen=True)
class ImplicitKKTJVP:
    """The implicit derivative of `ImplicitKKT`, as a custom JVP: forward mode (jax.jvp,
    jacfwd) and reverse mode (jax.grad, by JAX's transposition of the linear tangent map)
    alike. Failed problems (status not `usable`) get zero tangents. smoothing = tau > 0: the
    derivative of the barrier-relaxed KKT conditions (`_kkt_weights`) instead of the exact
    active-set one; smooth in the data, exact as tau -> 0 (docs/GRADIENTS.md)."""

    smoothing: float = 0.0

    def __post_init__(self):
        if not isinstance(self.smoothing, (int, float)) or not self.smoothing >= 0.0 \
                or self.smoothing == float("inf"):
            raise ValueError(f"ImplicitKKTJVP: argument 'smoothing' must be a finite float "
                             f">= 0, got {self.smoothing!r}")

    def apply(self, solver, batched: bool, state, q, l, u, x0, y0):
        """solver.solve(_batch)(state, q, l, u, x0, y0) with the implicit JVP; a Solution."""
        return _solve_fwd(solver, batched, float(self.smoothing), state, q, l, u, x0, y0)
