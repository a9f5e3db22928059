"""The JAX interior point (`_ipm`) on the null space of the equality rows (`_eq_elim`), with
implicit gradients (`_admm_diff.kkt_vjp`).

For MPC QPs with shared P, A (only the initial-state rows of l, u change) `factorize` reduces
once: the interior point then iterates on the inputs' directions (for the convex LMPC (4.19)
with the terminal hull in facet form, N = 3: 4 variables instead of 12) and has no equality
rows left (no dual regularisation delta, which is what costs the interior point accuracy in
float32). Gradients of (x, y, obj) with respect to P, q, A, l, u come from the KKT
conditions of the full QP at the returned solution on its active set, exactly as for the
ADMM (`_jax_backend`), so they do not depend on the iterations.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.solvers import _eq_elim, _ipm
from jlmpc.solvers._admm import ROW_EQ, row_kinds
from jlmpc.solvers._admm_diff import cotangent_like, factor_cotangent, kkt_vjp
from jlmpc.solvers._precision import highest
from jlmpc.solvers._qp import QPResult
from jlmpc.solvers._status import Status

__all__ = ["IPMFactor", "factorize", "solve"]


@functools.partial(jax.tree_util.register_dataclass, data_fields=["P", "A", "red"],
                   meta_fields=["eq_rows", "in_rows", "settings"])
@dataclass(frozen=True)
class IPMFactor:
    """P [nz, nz], A [nc, nz] (raw; gradients flow to them), red: the `_eq_elim.Reduction`
    (None when nothing is eliminated); static row split and `IPMSettings`."""

    P: object
    A: object
    red: object
    eq_rows: tuple = ()
    in_rows: tuple = ()
    settings: _ipm.IPMSettings = field(default_factory=_ipm.IPMSettings)


def factorize(P, A, l, u, settings: _ipm.IPMSettings | None = None) -> IPMFactor:
    """Reduces once for every solve with these P, A (concrete) and the row kinds of l, u
    ([nc] or [k, nc]: a row is eliminated when it is an equality in all of them). Without
    equality rows, or with linearly dependent ones, nothing is eliminated. Default settings:
    `IPMSettings(refine_iters=0)`: without equality rows the normal equations carry only the
    tiny primal regularisation, and refinement changed the ch4-clqr closed-loop costs by 1e-9
    while costing 40% of the time."""
    settings = settings or _ipm.IPMSettings(refine_iters=0)
    if not isinstance(settings, _ipm.IPMSettings):
        raise ValueError(f"factorize: argument 'settings' must be an IPMSettings, got "
                         f"{type(settings).__name__}")
    Pn, An = np.asarray(P), np.asarray(A)
    if Pn.ndim != 2 or Pn.shape[0] != Pn.shape[1] or An.ndim != 2 or An.shape[1] != Pn.shape[0]:
        raise ValueError(f"factorize: arguments 'P' [nz, nz] and 'A' [nc, nz] expected, got "
                         f"{Pn.shape} and {An.shape}")
    kinds = row_kinds(l, u)
    if kinds.shape != (An.shape[0],):
        raise ValueError(f"factorize: arguments 'l', 'u' must have {An.shape[0]} columns, got "
                         f"{np.shape(l)}")
    eq = tuple(int(i) for i in np.nonzero(kinds == ROW_EQ)[0])
    ineq = tuple(int(i) for i in np.nonzero(kinds != ROW_EQ)[0])
    dt = jnp.result_type(P, A)
    P, A = jnp.asarray(P, dt), jnp.asarray(A, dt)
    if not eq or not _eq_elim.full_row_rank(An[list(eq)]):
        return IPMFactor(P, A, None, (), tuple(range(An.shape[0])), settings)
    red = _eq_elim.reduce(jax.lax.stop_gradient(P), jax.lax.stop_gradient(A), eq, ineq)
    return IPMFactor(P, A, red, eq, ineq, settings)


@highest
def _impl(f: IPMFactor, q, l, u):
    dt = f.P.dtype
    q, l, u = (jnp.asarray(a, dt) for a in (q, l, u))
    if f.red is None:
        r = _ipm._solve_impl(f.P, q, f.A, l, u, f.settings)
        x, y, status, k = r.x, r.y, r.status, r.iterations
    else:
        eq = np.asarray(f.eq_rows, np.int64)
        b, qr, lr, ur = _eq_elim.reduced_data(f.red, f.eq_rows, f.in_rows, q, l, u)
        r = _ipm._solve_impl(f.red.Pr, qr, f.red.Ar, lr, ur, f.settings)
        x, y = _eq_elim.recover(f.red, f.P, f.A, f.eq_rows, f.in_rows, q, b, r.x, r.y)
        status = jnp.where(jnp.any(l[eq] != u[eq]), jnp.int32(Status.NUMERICAL_ERROR),
                           r.status)
        k = r.iterations
    ok = (status == Status.SOLVED) | (status == Status.SOLVED_INACCURATE)
    obj = 0.5 * x @ (f.P @ x) + q @ x
    nan = jnp.asarray(jnp.nan, dt)
    Ax = f.A @ x
    eqm = l == u
    up = ((u - Ax) < y) | (eqm & (y >= 0))  # the ADMM's active-set rule, unscaled
    lo = (((Ax - l) < -y) | (eqm & (y < 0))) & ~up
    out = (jnp.where(ok, x, nan), jnp.where(ok, y, nan), jnp.where(ok, obj, nan),
           status.astype(jnp.int32), k.astype(jnp.int32))
    return out, (lo, up)


@jax.custom_vjp
def _solve(f, q, l, u):
    return _impl(f, q, l, u)[0]


def _fwd(f, q, l, u):
    out, masks = _impl(f, q, l, u)
    return out, (f, q, out[0], out[1], *masks, l, u)


@highest
def _bwd(res, g):
    f, q, x, y, lo, up, l, u = res
    dt = x.dtype
    gP, gq, gA, gl, gu = kkt_vjp(f.P, f.A, jnp.asarray(q, dt), x, y, lo, up, g[0].astype(dt),
                                 g[1].astype(dt), jnp.asarray(g[2], dt))
    return (factor_cotangent(f, gP, gA), cotangent_like(gq, q), cotangent_like(gl, l),
            cotangent_like(gu, u))


_solve.defvjp(_fwd, _bwd)


def solve(f: IPMFactor, q, l, u) -> QPResult:
    """One QP with the factor's P, A: q [nz], l, u [nc]; pure, vmap over (q, l, u) shares the
    reduction. Returns QPResult (x, y, obj NaN unless SOLVED / SOLVED_INACCURATE)."""
    nz, nc = f.P.shape[0], f.A.shape[0]
    for name, v, n in (("q", q, nz), ("l", l, nc), ("u", u, nc)):
        if np.shape(v) != (n,):
            raise ValueError(f"solve: argument {name!r} must have shape ({n},), got "
                             f"{tuple(np.shape(v))}")
    return QPResult(*_solve(f, q, l, u))
