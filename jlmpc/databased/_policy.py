"""The data-based policy (10.8)-(10.10) and its local variant (10.11)-(10.12), solved through
the dual of the barycentric LP.

(10.8) has one multiplier per stored sample and n + 1 equality rows. Its LP dual has n + 1
variables (y, y0) and one inequality per sample:

    Q^M(x) = max_{y, y0}  x'y + y0   s.t.   x_k'y + y0 <= J_k   for every stored sample k,

the largest affine function below every data point (x_k, J_k): Q^M is the lower convex
envelope of the data, finite exactly on CS^M (10.6) (outside it the dual is unbounded). The
multipliers of the dual's rows are the optimal lambda* of (10.8) (10.9), so the input
(10.10) is u = sum_k lambda*_k u_k. The dual is what we solve: its matrix [x_k' 1] holds the
data and the state enters only its cost vector -(x, 1), so a policy evaluated at many states
shares one set-up (host: one DAQP model; JAX: one interior-point state whose normal
equations are (n + 1) x (n + 1), where the primal's would be K x K).

Statuses are those of (10.8): an x outside CS^M is PRIMAL_INFEASIBLE (the dual's
DUAL_INFEASIBLE), with u NaN and value +inf: a loop must check `usable(step.status)` and
never apply the input of a step that is not usable.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.databased._data import PolicyData
from jlmpc.shapes import Arr, Float, Int
from jlmpc.solvers import (
    DAQP,
    INF,
    Clarabel,
    DAQPSettings,
    Fallback,
    Status,
    as_solver,
    init,
    solve,
    solve_qp,
)

#: DAQP's iteration cap on the dual LP: cold solves of the racing LPs (7 variables, 80 rows)
#: took 19-55 iterations; a warm start that cycles is cut off at the cap and solved again
#: (DAQP's own default, 10000, cost ~9 ms per cycling step)
DAQP_ITER_LIMIT = 200

#: the host default: DAQP (dual active set, warm-started; its tolerances are absolute,
#: primal_tol 1e-6: the dual's rows x_k'y + y0 <= J_k hold to 1e-6 in cost units), and
#: Clarabel where DAQP fails: it cycles on some degenerate envelopes, and it sometimes calls
#: the dual infeasible, which it never is (y = 0, y0 = min_k J_k is feasible). DAQP's
#: unboundedness verdict (x outside CS^M) is final
HOST_SOLVER = Fallback(DAQP(DAQPSettings(iter_limit=DAQP_ITER_LIMIT)), Clarabel(),
                       retry=(Status.NUMERICAL_ERROR, Status.MAX_ITER, Status.PRIMAL_INFEASIBLE))

#: the dual's statuses, as statuses of the primal (10.8)
_PRIMAL = {int(Status.DUAL_INFEASIBLE): int(Status.PRIMAL_INFEASIBLE),
           int(Status.PRIMAL_INFEASIBLE): int(Status.DUAL_INFEASIBLE)}


class DataStep(NamedTuple):
    """One evaluation of the policy: input u [m] (10.10) (NaN unless usable), value [] =
    Q^M(x) (10.8) (+inf unless usable), multipliers lam [K] (10.9), the status of (10.8), and
    residual [] = |x - sum_k lam_k x_k|_inf (0 up to the solver's tolerance for the exact LP;
    the distance the relaxed LP (`penalty`) moved x into the hull)."""

    u: Float[Arr, " m"]
    value: Float[Arr, ""]
    lam: Float[Arr, " K"]
    status: Int[Arr, ""]
    residual: Float[Arr, ""]


def envelope_lp(data: PolicyData, penalty=None):
    """The dual of (10.8) in the canonical form (module docstring): (P [n+1, n+1], A [K, n+1],
    l [K], u [K]); masked samples are free rows. Its cost at state x is `envelope_cost(x)`.

    penalty [n] (optional, > 0): the exact-penalty relaxation of (10.8)'s equality
    sum lam x_k = x, i.e. min sum lam J + sum_i penalty_i |sigma_i| s.t. sum lam x_k + sigma
    = x: in the dual, the bounds |y_i| <= penalty_i (n more rows). Where x is in CS^M and
    penalty_i exceeds the envelope's slope |y*_i|, the solution is that of (10.8); elsewhere
    the LP is still feasible and combines the data at the nearest point of the hull (in the
    penalty-weighted 1-norm), the step's `residual` away. Not in the thesis (module doc)."""
    X, J, mask = data.x, data.cost, data.mask
    xp = jnp if isinstance(X, jax.Array) else np
    K, n = X.shape
    A = xp.concatenate([X, xp.ones((K, 1), X.dtype)], axis=1)
    l = xp.full((K,), -INF, X.dtype)
    u = xp.where(mask, J, INF).astype(X.dtype)
    if penalty is not None:
        rho = xp.broadcast_to(xp.asarray(penalty, X.dtype), (n,))
        A = xp.concatenate([A, xp.eye(n, n + 1, dtype=X.dtype)])
        l = xp.concatenate([l, -rho])
        u = xp.concatenate([u, rho])
    return xp.zeros((n + 1, n + 1), X.dtype), A, l, u


def envelope_cost(x):
    """The dual's cost vector at state x [n]: -(x, 1) (a minimisation)."""
    xp = jnp if isinstance(x, jax.Array) else np
    return -xp.concatenate([x, xp.ones((1,), x.dtype)])


def _solver(backend, settings):
    """The solver object; "daqp" without settings is the host default `HOST_SOLVER`."""
    return as_solver(HOST_SOLVER if backend == "daqp" and settings is None else backend,
                     settings)


def _step(data: PolicyData, x, sol, relaxed: bool = False) -> DataStep:
    """The DataStep of a solution of the dual. Its value: the dual's cost -obj (JAX: the
    derivative by the envelope theorem), except for the exact LP on the host, where it is the
    primal's sum_k lam_k J_k: at a vertex x of the hull the dual's optimal set is unbounded
    (any slope in a cone), an active-set solver (DAQP, warm-started) may return a huge
    (y, y0) and x'y + y0 then cancels to a few digits (seen: 53.97 for 54), while lam is exact.
    The relaxation bounds |y| by the penalty: its dual cost is accurate."""
    xp = jnp if isinstance(sol.y, jax.Array) else np
    ok = (sol.status == int(Status.SOLVED)) | (sol.status == int(Status.SOLVED_INACCURATE))
    lam = xp.where(data.mask, sol.y[: data.size], 0.0)
    u = xp.where(ok, lam @ data.u, xp.nan)
    value = xp.where(ok, lam @ data.cost if (xp is np and not relaxed) else -sol.obj, xp.inf)
    residual = xp.where(ok, xp.max(xp.abs(x - lam @ data.x)), xp.inf)
    status = sol.status
    for dual, primal in _PRIMAL.items():
        status = xp.where(sol.status == dual, primal, status)
    return DataStep(u, value, lam, xp.asarray(status).astype(xp.int32), residual)


def _check(where, data: PolicyData, x, n_axes=1):
    if not isinstance(data, PolicyData):
        raise TypeError(f"{where}: argument 'data' must be a PolicyData, got "
                        f"{type(data).__name__}")
    n = data.x.shape[-1]
    if np.ndim(x) != n_axes or np.shape(x)[-1] != n:
        want = f"({n},)" if n_axes == 1 else f"(B, {n})"
        raise ValueError(f"{where}: argument 'x' must have shape {want}, got {np.shape(x)}")


def data_policy(data: PolicyData, x: Float[Arr, " n"], backend="jax-ipm",
                settings=None, penalty=None) -> DataStep:
    """(10.8)-(10.10) at one state x [n]: the input, Q^M(x), lambda* and the status. A JAX
    backend ("jax-ipm", the default, or "jax") is pure: jit, vmap and grad through it; a host
    backend ("daqp", "clarabel", ...) runs on the host (under jit by a callback). For many
    states use `data_policy_batch`; for a loop on the host, `HostDataPolicy`. penalty: the
    relaxation of `envelope_lp` (default None: the thesis' LP)."""
    _check("data_policy", data, x)
    P, A, l, u = envelope_lp(data, penalty)
    x = jnp.asarray(x, data.x.dtype)
    sol = solve_qp(P, envelope_cost(x), A, l, u, backend=backend, settings=settings,
                   check=False)
    return _step(data, x, sol, penalty is not None)


def data_policy_batch(data: PolicyData, X: Float[Arr, "B n"], backend="jax-ipm",
                      settings=None, penalty=None) -> DataStep:
    """(10.8)-(10.10) at B states X [B, n], in one call sharing one set-up (the dual's matrix
    holds the data; only its cost differs per state). JAX backends: one vmapped solve (a
    single device program; jit it to fuse the set-up); host backends: one session, a loop.
    Returns a DataStep with a leading batch axis."""
    _check("data_policy_batch", data, X, n_axes=2)
    P, A, l, u = envelope_lp(data, penalty)
    solver = _solver(backend, settings)
    if getattr(solver, "host", False):
        state = init(solver, np.asarray(P), np.asarray(A))
        host = PolicyData(*map(np.asarray, data))
        steps = [_step(host, x, solve(state, envelope_cost(x), np.asarray(l), np.asarray(u)),
                       penalty is not None) for x in np.asarray(X, np.float64)]
        return DataStep(*(np.stack(v) for v in zip(*steps)))
    state = init(solver, P, A)
    Xj = jnp.asarray(X, jnp.asarray(P).dtype)
    return jax.vmap(lambda x: _step(data, x, solve(state, envelope_cost(x), l, u)))(Xj)
