"""The nonlinear finite-time optimal control problem (FTOCP) solved by the SQP.

    minimise    sum_{k=0}^{N-1} l(x_k, u_k, p) + V(x_N, w, p)
    subject to  x_0 = x(t)                                         (initial state, (4.21e))
                x_{k+1} = f(x_k, u_k, p),        k = 0..N-1       (dynamics, (4.21b))
                g(x_k, u_k, p) <= 0,              k = 0..N-1       (stage constraints)
                h(x_k, p) <= 0,                   k = 1..N         (state constraints, e.g. the
                                                                    ellipse obstacle (4.26c);
                                                                    k = 1..N-1 with
                                                                    state_ineq_at_N=False)
                e(x_N, w, p) = 0                                   (terminal equalities)
                c(x_N, w, p) <= 0                                  (terminal inequalities)
                x_lb <= x_k <= x_ub,  u_lb <= u_k <= u_ub,  w_lb <= w <= w_ub   (boxes, (4.21c))

The decision vector is `z = [x_0 .. x_N, u_0 .. u_{N-1}, w]` (the ordering of
`jlmpc.ftocp.Layout`); `w` holds `num_extra` extra decision variables, e.g. the convex
multipliers lambda of the relaxed LMPC (5.15) or of the local convex Q-function: then
`e = x_N - points' lambda, 1'lambda - 1` and `V = values' lambda`, with `0 <= lambda` by
`w_lb`. A terminal point (4.21d)/(5.12) is `x_lb[N] = x_ub[N] = point`.

`p` is any pytree of arrays (parameters: stored points, obstacle, goal...): it is traced,
so the same `OCP` compiles once per shape of `p`, and a batch of problems that differ only in
`p`, `x0`, bounds and guesses is one `vmap` (`solve_ocp_batch`). Every callable must be a pure
JAX function; `None` means "absent".
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True, eq=False)
class OCP:
    """A nonlinear FTOCP (see the module docstring). Sizes and callables are static.

    Attributes:
      n, m, N: state size, input size, horizon.
      dynamics: f(x [n], u [m], p) -> [n].
      stage_cost: l(x, u, p) -> scalar, summed over k = 0..N-1 (None: 0).
      terminal_cost: V(x_N, w [num_extra], p) -> scalar (None: 0).
      stage_ineq: g(x, u, p) -> [ng], constrained <= 0 for k = 0..N-1.
      state_ineq: h(x, p) -> [nh], constrained <= 0 for k = 1..N (x_0 is given).
      terminal_eq: e(x_N, w, p) -> [ne], constrained = 0.
      terminal_ineq: c(x_N, w, p) -> [nc], constrained <= 0.
      num_extra: size of w.
      state_ineq_at_N: whether h also constrains x_N (default True: k = 1..N); False gives
        k = 1..N-1, for a terminal set that replaces X at step N (the relaxed LMPC (5.15),
        whose x_N lies in the convex hull of stored states).
    """

    n: int
    m: int
    N: int
    dynamics: Callable
    stage_cost: Callable | None = None
    terminal_cost: Callable | None = None
    stage_ineq: Callable | None = None
    state_ineq: Callable | None = None
    terminal_eq: Callable | None = None
    terminal_ineq: Callable | None = None
    num_extra: int = 0
    state_ineq_at_N: bool = True

    def __post_init__(self):
        for name in ("n", "m", "N"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"OCP: argument {name!r} must be a positive int, got {v!r}")
        if not isinstance(self.num_extra, (int, np.integer)) or self.num_extra < 0:
            raise ValueError(f"OCP: argument 'num_extra' must be an int >= 0, got "
                             f"{self.num_extra!r}")
        if not callable(self.dynamics):
            raise ValueError(f"OCP: argument 'dynamics' must be callable f(x, u, p), got "
                             f"{type(self.dynamics).__name__}")
        for name in ("stage_cost", "terminal_cost", "stage_ineq", "state_ineq", "terminal_eq",
                     "terminal_ineq"):
            v = getattr(self, name)
            if v is not None and not callable(v):
                raise ValueError(f"OCP: argument {name!r} must be callable or None, got "
                                 f"{type(v).__name__}")

    @property
    def num_variables(self) -> int:
        """nz = (N+1) n + N m + num_extra."""
        return (self.N + 1) * self.n + self.N * self.m + self.num_extra

    def split(self, z):
        """z [..., nz] -> (x [..., N+1, n], u [..., N, m], w [..., num_extra])."""
        n, m, N = self.n, self.m, self.N
        nx = (N + 1) * n
        lead = z.shape[:-1]
        x = z[..., :nx].reshape(*lead, N + 1, n)
        u = z[..., nx:nx + N * m].reshape(*lead, N, m)
        w = z[..., nx + N * m:]
        return x, u, w

    def join(self, x, u, w=None):
        """(x [..., N+1, n], u [..., N, m], w [..., num_extra]) -> z [..., nz]."""
        lead = x.shape[:-2]
        if w is None:
            w = jnp.zeros((*lead, self.num_extra), x.dtype)
        return jnp.concatenate([x.reshape(*lead, -1), u.reshape(*lead, -1), w], axis=-1)


class Bounds(NamedTuple):
    """Box bounds of the FTOCP: x_lb/x_ub [N+1, n] (row 0 is ignored: x_0 = x(t)),
    u_lb/u_ub [N, m], w_lb/w_ub [num_extra]; +-inf where absent. A pytree: traced, so
    candidates of a batch may differ (e.g. a terminal point x_lb[N] = x_ub[N])."""

    x_lb: object
    x_ub: object
    u_lb: object
    u_ub: object
    w_lb: object
    w_ub: object


def _stage(name, value, shape, default, dtype):
    """Broadcasts a bound given per stage ([n]) or per step ([N+1, n]) to `shape`."""
    xp = jnp if isinstance(value, jax.core.Tracer) else np   # host arrays: no eager ops
    if value is None:
        return np.full(shape, default, dtype)
    arr = xp.asarray(value, dtype)
    try:
        return xp.broadcast_to(arr, shape)
    except ValueError:
        raise ValueError(f"make_bounds: argument {name!r} must broadcast to shape {shape} "
                         f"(give [{shape[-1]}] or {shape}), got {tuple(arr.shape)}") from None


def make_bounds(ocp: OCP, x_lb=None, x_ub=None, u_lb=None, u_ub=None, w_lb=None, w_ub=None,
                dtype=None) -> Bounds:
    """`Bounds` for `ocp`, each given as one row (repeated over the horizon) or per step."""
    dtype = dtype or jnp.result_type(float)
    n, m, N, nw = ocp.n, ocp.m, ocp.N, ocp.num_extra
    b = Bounds(
        _stage("x_lb", x_lb, (N + 1, n), -jnp.inf, dtype),
        _stage("x_ub", x_ub, (N + 1, n), jnp.inf, dtype),
        _stage("u_lb", u_lb, (N, m), -jnp.inf, dtype),
        _stage("u_ub", u_ub, (N, m), jnp.inf, dtype),
        _stage("w_lb", w_lb, (nw,), -jnp.inf, dtype),
        _stage("w_ub", w_ub, (nw,), jnp.inf, dtype),
    )
    for lo, hi, name in ((b.x_lb, b.x_ub, "x"), (b.u_lb, b.u_ub, "u"), (b.w_lb, b.w_ub, "w")):
        bad = np.argwhere(np.asarray(lo) > np.asarray(hi))
        if bad.size:
            i = tuple(int(v) for v in bad[0])
            raise ValueError(f"make_bounds: arguments '{name}_lb' and '{name}_ub' must satisfy "
                             f"lb <= ub, but {name}_lb{list(i)} = {float(lo[i]):.6g} > "
                             f"{name}_ub{list(i)} = {float(hi[i]):.6g}")
    return b


class Guess(NamedTuple):
    """An initial guess (warm start): x [N+1, n], u [N, m], w [num_extra]."""

    x: object
    u: object
    w: object


def shift_guess(x, u, w=None, x_last=None, u_last=None) -> Guess:
    """Warm start from the previous solution shifted by one step (the candidate of the
    recursive-feasibility proofs, (4.71)-(4.77)): [x_1 .. x_N, x_last], [u_1 .. u_{N-1},
    u_last]; by default the last state and input are repeated. Works on batches ([..., N+1, n])."""
    x, u = jnp.asarray(x), jnp.asarray(u)
    x_last = x[..., -1, :] if x_last is None else jnp.asarray(x_last, x.dtype)
    u_last = u[..., -1, :] if u_last is None else jnp.asarray(u_last, u.dtype)
    xs = jnp.concatenate([x[..., 1:, :], x_last[..., None, :]], axis=-2)
    us = jnp.concatenate([u[..., 1:, :], u_last[..., None, :]], axis=-2)
    w = jnp.zeros((*x.shape[:-2], 0), x.dtype) if w is None else jnp.asarray(w, x.dtype)
    return Guess(xs, us, w)
