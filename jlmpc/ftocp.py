"""The finite-time optimal control problem (FTOCP) as a canonical QP.

One builder serves the MPC (3.2), the convex LMPC (4.19) and the fixed-terminal-point
subproblems of the mixed-integer LMPC (4.16). Decision vector, for horizon N:

    z = [x_0, ..., x_N, u_0, ..., u_{N-1}, lam_1, ..., lam_K]

Rows of `l <= A z <= u`, in order:

    initial state   x_0 = x(t)                              n rows     (4.16e)
    dynamics        x_{k+1} - A_k x_k - B_k u_k = c_k      n N rows   (4.16b)
    state set       G_x x_k in [lo_x, hi_x], k = 1..N-1                (4.16c)
    input set       G_u u_k in [lo_u, hi_u], k = 0..N-1                (4.16c)
    terminal        one of the `Terminal*` blocks below                (3.2d)/(4.16d)/(4.19e)

Only the first n rows depend on the measured state, so a receding-horizon loop updates
`l[:n] = u[:n] = x(t)` and nothing else (`with_initial_state`). Shapes are fixed by
(n, m, N, K), so the builder is a pure `jnp` function that `jit`s and `vmap`s.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.costs import QuadraticCost
from jlmpc.sets import Box, Polytope, host_rows
from jlmpc.solvers import INF, QP
from jlmpc.terminals import (
    NoTerminal,
    Terminal,
    TerminalEpigraph,
    TerminalHull,
    TerminalPoint,
    TerminalSet,
)

__all__ = ["Layout", "NoTerminal", "Terminal", "TerminalEpigraph", "TerminalHull",
           "TerminalPoint", "TerminalSet", "build_ftocp", "ftocp_value", "layout_of",
           "set_initial_state", "to_numpy", "with_initial_state"]


class Layout(NamedTuple):
    """Static sizes and slices of the decision vector."""

    n: int
    m: int
    N: int
    K: int  # trailing variables: hull multipliers lam [K], or the epigraph variable t [1]

    @property
    def num_variables(self) -> int:
        return self.n * (self.N + 1) + self.m * self.N + self.K

    def states(self, z):
        """z [..., nz] -> predicted states [..., N+1, n]."""
        n, N = self.n, self.N
        return z[..., : n * (N + 1)].reshape(*z.shape[:-1], N + 1, n)

    def inputs(self, z):
        """z [..., nz] -> predicted inputs [..., N, m]."""
        s = self.n * (self.N + 1)
        return z[..., s: s + self.m * self.N].reshape(*z.shape[:-1], self.N, self.m)

    def multipliers(self, z):
        """z [..., nz] -> lam [..., K]."""
        return z[..., self.num_variables - self.K:]


def _per_step(xp, M, N):
    M = xp.asarray(M)
    return xp.broadcast_to(M, (N, *M.shape[-2:])) if M.ndim == 2 else M


def layout_of(n: int, m: int, N: int, terminal: Terminal) -> Layout:
    K = int(np.shape(terminal.points)[0]) if isinstance(terminal, TerminalHull) else \
        1 if isinstance(terminal, TerminalEpigraph) else 0
    return Layout(n, m, N, K)


def build_ftocp(dynamics, cost: QuadraticCost, state_set: Box | Polytope,
                input_set: Box | Polytope, N: int, x0, terminal: Terminal = NoTerminal(),
                offset=None, host: bool = False) -> tuple[QP, Layout]:
    """Emits the FTOCP (3.2)/(4.16)/(4.19) for affine dynamics as a canonical QP.

    Args:
      dynamics: (A, B) with A [n, n] or [N, n, n], B [n, m] or [N, n, m] (time-varying for
        linearised systems); or any object with `.A` and `.B`.
      cost: stage cost h (quadratic); the objective is sum_{k<N} h(x_k, u_k) + terminal.
      state_set, input_set: X and U.
      N: horizon (static int).
      x0 [n]: the measured state.
      terminal: NoTerminal(), TerminalSet, TerminalHull, TerminalPoint or TerminalEpigraph.
      offset: c_k [n] or [N, n], affine term of the dynamics (default 0).
      host: NumPy arrays built by NumPy (for the host solvers: the same values, without JAX's
        tracing and compilation; not traceable); default JAX arrays from a jitted builder.

    Returns:
      (qp, layout). `qp.obj + stage-cost constants` is the FTOCP value; use `ftocp_value`.
    """
    A_dyn, B_dyn = (dynamics.A, dynamics.B) if hasattr(dynamics, "A") else dynamics
    A_dyn, B_dyn = jnp.asarray(A_dyn), jnp.asarray(B_dyn)
    n, m = A_dyn.shape[-1], B_dyn.shape[-1]
    if not isinstance(N, int) or N < 1:
        raise ValueError(f"build_ftocp: argument 'N' must be a positive int, got {N!r}")
    if np.shape(x0) != (n,):
        raise ValueError(f"build_ftocp: argument 'x0' must have shape ({n},), got "
                         f"{np.shape(x0)}")
    if state_set.dim != n:
        raise ValueError(f"build_ftocp: argument 'state_set' must have dimension {n}, got "
                         f"{state_set.dim}")
    if input_set.dim != m:
        raise ValueError(f"build_ftocp: argument 'input_set' must have dimension {m}, got "
                         f"{input_set.dim}")
    if isinstance(terminal, TerminalSet) and terminal.region.dim != n:
        raise ValueError(f"build_ftocp: terminal region must have dimension {n}, got "
                         f"{terminal.region.dim}")
    if isinstance(terminal, TerminalHull) and (np.ndim(terminal.points) != 2
                                               or np.shape(terminal.points)[1] != n):
        raise ValueError(f"build_ftocp: terminal hull 'points' must have shape (K, {n}), "
                         f"got {np.shape(terminal.points)}")
    if not isinstance(terminal, (NoTerminal, TerminalSet, TerminalHull, TerminalPoint,
                                 TerminalEpigraph)):
        raise ValueError(f"build_ftocp: argument 'terminal' must be NoTerminal, TerminalSet, "
                         f"TerminalHull, TerminalPoint or TerminalEpigraph, got "
                         f"{type(terminal).__name__}")
    if isinstance(terminal, TerminalEpigraph):
        for name in ("H", "G"):
            M = getattr(terminal, name)
            if np.ndim(M) != 2 or np.shape(M)[1] != n:
                raise ValueError(f"build_ftocp: terminal epigraph {name!r} must have shape "
                                 f"(rows, {n}), got {np.shape(M)}")
        if np.shape(terminal.h) != np.shape(terminal.H)[:1] or \
                np.shape(terminal.g) != np.shape(terminal.G)[:1]:
            raise ValueError(f"build_ftocp: terminal epigraph 'h' / 'g' must have shapes "
                             f"{np.shape(terminal.H)[:1]} / {np.shape(terminal.G)[:1]}, got "
                             f"{np.shape(terminal.h)} / {np.shape(terminal.g)}")
    lay = layout_of(n, m, N, terminal)
    if host:
        return _build_with(np, np.asarray(A_dyn), np.asarray(B_dyn), cost, state_set,
                           input_set, N, np.asarray(x0), terminal, offset), lay
    return _build(A_dyn, B_dyn, cost, state_set, input_set, N, x0, terminal, offset), lay


def _set(M, idx, v):
    """M with M[idx] = v: in place for a NumPy array (the host build owns it), `.at` else."""
    if isinstance(M, np.ndarray):
        M[idx] = v
        return M
    return M.at[idx].set(v)


def _add(M, idx, v):
    if isinstance(M, np.ndarray):
        M[idx] += v
        return M
    return M.at[idx].add(v)


def _set_rows(xp, set_):
    """(G, lo, hi) of `set_.rows()` as arrays of module xp (NumPy: no JAX dispatch)."""
    return set_.rows() if xp is jnp else host_rows(set_)


def _build_with(xp, A_dyn, B_dyn, cost, state_set, input_set, N, x0, terminal, offset) -> QP:
    """The QP of `build_ftocp` with array module xp: `jnp` (traced by `_build`) or `np` (the
    host build, `build_ftocp_host`: the same arrays, without tracing or compilation)."""
    n, m = A_dyn.shape[-1], B_dyn.shape[-1]
    lay = layout_of(n, m, N, terminal)
    dtype = xp.result_type(A_dyn, B_dyn, xp.asarray(x0), xp.asarray(cost.Q))
    As = xp.asarray(_per_step(xp, A_dyn, N)).astype(dtype)
    Bs = xp.asarray(_per_step(xp, B_dyn, N)).astype(dtype)
    c = xp.zeros((N, n), dtype) if offset is None else xp.broadcast_to(
        xp.asarray(offset, dtype), (N, n))
    nx, nu, K = n * (N + 1), m * N, lay.K
    nz = lay.num_variables
    eye_n = xp.eye(n, dtype=dtype)

    def blkdiag(Ms):  # [N, a, b] -> block-diagonal [N a, N b]
        k, a, b = Ms.shape
        return xp.einsum("kl,kij->kilj", xp.eye(k, dtype=dtype), Ms).reshape(k * a, k * b)

    # cost: 1/2 z'Pz + q'z with P = 2 blkdiag(Q, ..., Q, P_f, R, ..., R, 0)
    Q, R = xp.asarray(cost.Q).astype(dtype), xp.asarray(cost.R).astype(dtype)
    x_ref, u_ref = xp.asarray(cost.x_ref), xp.asarray(cost.u_ref)
    Pf = (xp.asarray(terminal.P, dtype) if isinstance(terminal, TerminalSet)
          and terminal.P is not None else xp.zeros((n, n), dtype))
    Pxx = blkdiag(xp.concatenate([xp.broadcast_to(Q, (N, n, n)), Pf[None]]))
    Puu = xp.kron(xp.eye(N, dtype=dtype), R)
    P = xp.zeros((nz, nz), dtype)
    P = _set(P, (slice(None, nx), slice(None, nx)), 2 * Pxx)
    P = _set(P, (slice(nx, nx + nu), slice(nx, nx + nu)), 2 * Puu)
    qx = xp.concatenate([xp.tile(-2 * Q @ x_ref, N), -2 * Pf @ x_ref])
    if isinstance(terminal, TerminalHull):
        qlam = xp.where(xp.asarray(terminal.mask), xp.asarray(terminal.values, dtype), 0.0)
    elif isinstance(terminal, TerminalEpigraph):
        qlam = xp.ones((1,), dtype)  # the epigraph variable t is the terminal cost
    else:
        qlam = xp.zeros((0,), dtype)
    q = xp.concatenate([qx, xp.tile(-2 * R @ u_ref, N), qlam]).astype(dtype)

    blocks_A, blocks_l, blocks_u = [], [], []

    def add(rows, lo, hi):
        rows = xp.asarray(rows).astype(dtype)  # set rows may be float64 with a float32 system
        blocks_A.append(rows)
        blocks_l.append(xp.broadcast_to(xp.asarray(lo, dtype), rows.shape[:1]))
        blocks_u.append(xp.broadcast_to(xp.asarray(hi, dtype), rows.shape[:1]))

    def at_states(G, first, count):  # G acting on x_first .. x_{first+count-1}
        rows = xp.kron(xp.eye(count, dtype=dtype), xp.asarray(G))
        return _set(xp.zeros((rows.shape[0], nz), dtype),
                    (slice(None), slice(n * first, n * (first + count))), rows)

    def clip(v):
        return xp.clip(xp.asarray(v), -INF, INF)

    x0 = xp.asarray(x0, dtype)
    add(at_states(eye_n, 0, 1), x0, x0)
    dyn = xp.zeros((n * N, nz), dtype)
    dyn = _set(dyn, (slice(None), slice(None, n * N)), -blkdiag(As))
    dyn = _add(dyn, (slice(None), slice(n, nx)), xp.eye(n * N, dtype=dtype))
    dyn = _set(dyn, (slice(None), slice(nx, nx + nu)), -blkdiag(Bs))
    add(dyn, c.reshape(-1), c.reshape(-1))

    Gx, lox, hix = _set_rows(xp, state_set)
    if N > 1:
        add(at_states(Gx, 1, N - 1), xp.tile(clip(lox), N - 1), xp.tile(clip(hix), N - 1))
    Gu, lou, hiu = _set_rows(xp, input_set)
    urows = _set(xp.zeros((Gu.shape[0] * N, nz), dtype), (slice(None), slice(nx, nx + nu)),
                 xp.kron(xp.eye(N, dtype=dtype), xp.asarray(Gu)))
    add(urows, xp.tile(clip(lou), N), xp.tile(clip(hiu), N))

    if isinstance(terminal, TerminalSet):
        Gf, lof, hif = _set_rows(xp, terminal.region)
        add(at_states(Gf, N, 1), clip(lof), clip(hif))
    elif isinstance(terminal, TerminalPoint):
        pt = xp.asarray(terminal.point, dtype)
        add(at_states(eye_n, N, 1), pt, pt)
    elif isinstance(terminal, TerminalHull):
        pts = xp.asarray(terminal.points, dtype)
        mask = xp.asarray(terminal.mask)
        hull = xp.zeros((n + 1, nz), dtype)
        hull = _set(hull, (slice(None, n), slice(n * N, nx)), eye_n)
        hull = _set(hull, (slice(None, n), slice(nx + nu, None)), -pts.T)
        hull = _set(hull, (n, slice(nx + nu, None)), 1.0)
        one = _set(xp.zeros(n + 1, dtype), n, 1.0)
        add(hull, one, one)
        lam_rows = _set(xp.zeros((K, nz), dtype), (slice(None), slice(nx + nu, None)),
                        xp.eye(K, dtype=dtype))
        add(lam_rows, 0.0, xp.where(mask, INF, 0.0))
    elif isinstance(terminal, TerminalEpigraph):
        H, G = xp.asarray(terminal.H, dtype), xp.asarray(terminal.G, dtype)
        add(at_states(H, N, 1), -INF, xp.asarray(terminal.h, dtype))
        epi = _set(at_states(G, N, 1), (slice(None), nx + nu), -1.0)
        add(epi, -INF, xp.asarray(terminal.g, dtype))

    return QP(P, q, xp.concatenate(blocks_A), xp.concatenate(blocks_l),
              xp.concatenate(blocks_u))


@partial(jax.jit, static_argnames=("N",))
def _build(A_dyn, B_dyn, cost, state_set, input_set, N, x0, terminal, offset) -> QP:
    return _build_with(jnp, A_dyn, B_dyn, cost, state_set, input_set, N, x0, terminal, offset)


def set_initial_state(l, u, x):
    """The bounds (l, u) [nc] with the initial-state rows (the first n) fixed to x [n]; for a
    batch of states x [B, n], bounds [B, nc]. Every QP of this project whose first n rows are
    x_0 = x (the FTOCP here, the robust LP of (6.12)) changes with the state only there.
    NumPy bounds give NumPy copies, JAX bounds JAX arrays."""
    n = np.shape(x)[-1]
    if isinstance(l, np.ndarray) and isinstance(u, np.ndarray):
        shape = np.shape(x)[:-1] + l.shape[-1:]
        l, u = np.array(np.broadcast_to(l, shape)), np.array(np.broadcast_to(u, shape))
        l[..., :n] = x
        u[..., :n] = x
        return l, u
    if jnp.ndim(x) == 1:
        return l.at[:n].set(x), u.at[:n].set(x)
    B = jnp.shape(x)[0]
    L = jnp.broadcast_to(l, (B, jnp.shape(l)[-1])).at[:, :n].set(x)
    U = jnp.broadcast_to(u, (B, jnp.shape(u)[-1])).at[:, :n].set(x)
    return L, U


def with_initial_state(qp: QP, x0) -> QP:
    """The same FTOCP from another measured state: only `l[:n]`, `u[:n]` change."""
    l, u = set_initial_state(qp.l, qp.u, x0)
    return qp._replace(l=l, u=u)


def ftocp_value(obj, cost: QuadraticCost, N: int, terminal: Terminal = NoTerminal()):
    """The FTOCP objective from a QP objective: adds the constants that the canonical form
    drops (x_ref'Qx_ref + u_ref'Ru_ref per stage, and the terminal cost's)."""
    const = N * (cost.x_ref @ cost.Q @ cost.x_ref + cost.u_ref @ cost.R @ cost.u_ref)
    if isinstance(terminal, TerminalSet) and terminal.P is not None:
        const = const + cost.x_ref @ jnp.asarray(terminal.P) @ cost.x_ref
    return obj + const


def to_numpy(qp: QP) -> QP:
    """Host copy of a QP (float64), for the CPU backends' fast path."""
    return QP(*(np.array(jax.device_get(a), dtype=np.float64) for a in qp))
