"""Exact elimination of the equality rows of a QP (a null-space reduction), as a transform around
any JAX solver (`EqualityEliminated(inner)`): the inner solver iterates on the free
directions only.

For the canonical QP  min 1/2 z'Pz + q'z,  l <= Az <= u  whose rows split into equalities
E z = b (b = l_E = u_E) and the rest A_I z in [l_I, u_I], with E [me, nz] of full row rank:

    E' = [Q1 Q2] [R1; 0],   Z = Q2 [nz, nw] (orthonormal, E Z = 0),   G = Q1 R1^-T  (E G = I)

and every feasible z is  z = G b + Z w.  The reduced QP in w [nw] is

    min 1/2 w' (Z'PZ) w + (Z'q + Z'PG b)' w,   l_I - A_I G b <= (A_I Z) w <= u_I - A_I G b,

with the same inequality multipliers y_I, and the equality multipliers come back from
stationarity  P z + q + A_I' y_I + E' y_E = 0:   y_E = -G' (P z + q + A_I' y_I).

In MPC the equalities are the dynamics and the initial state (b carries x0), so the inner
solver runs on the inputs' directions: for the double integrator with N = 10, 10 variables
and 32 rows instead of 32 variables and 54 rows. Everything that depends on b is a
matrix-vector product with matrices built once here, so under `vmap` over (q, l, u) they
stay shared.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.solvers._linalg.precision import highest
from jlmpc.solvers._qp import INF, ROW_EQ, clip_bounds, float_dtype
from jlmpc.solvers._solution import Solution, Status
from jlmpc.solvers._solver.admm_structure import QPStructure, dense_structure


class Reduction(NamedTuple):
    """Matrices of the null-space reduction (arrays; the row split is static elsewhere).

    Z [nz, nw], G [nz, me], ZtPG [nw, me] = Z'PG, AIG [mI, me] = A_I G, Pr [nw, nw] = Z'PZ,
    Ar [mI, nw] = A_I Z."""

    Z: object
    G: object
    ZtPG: object
    AIG: object
    Pr: object
    Ar: object


def reduce(P, A, eq_rows, in_rows) -> Reduction:
    """The reduction of P [nz, nz], A [nc, nz] for static row index tuples (jnp; E must have
    full row rank, checked by the caller on concrete data)."""
    eq, ineq = np.asarray(eq_rows, np.int64), np.asarray(in_rows, np.int64)
    E = A[eq]
    me, nz = E.shape
    Q, R = jnp.linalg.qr(E.T, mode="complete")
    Q1, Z = Q[:, :me], Q[:, me:]
    R1 = R[:me, :me]
    G = Q1 @ jnp.linalg.inv(R1).T
    AI = A[ineq] if len(ineq) else jnp.zeros((0, nz), A.dtype)
    Pr = Z.T @ P @ Z
    return Reduction(Z, G, Z.T @ (P @ G), AI @ G, 0.5 * (Pr + Pr.T), AI @ Z)


def reduced_data(red: Reduction, eq_rows, in_rows, q, l, u):
    """(b [me], q_r [nw], l_r, u_r [mI]) of one problem q [nz], l, u [nc]; infinite bounds
    stay infinite. b is the midpoint of l_E and u_E (equal by the row classification)."""
    eq, ineq = np.asarray(eq_rows, np.int64), np.asarray(in_rows, np.int64)
    b = 0.5 * (l[eq] + u[eq])
    qr = red.Z.T @ q + red.ZtPG @ b
    shift = red.AIG @ b
    lI, uI = l[ineq], u[ineq]
    lr = jnp.where(lI <= -INF, -INF, lI - shift)
    ur = jnp.where(uI >= INF, INF, uI - shift)
    return b, qr, lr, ur


def recover(red: Reduction, P, A, eq_rows, in_rows, q, b, w, yI):
    """Full (x [nz], y [nc]) from the reduced solution w [nw], y_I [mI]."""
    eq, ineq = np.asarray(eq_rows, np.int64), np.asarray(in_rows, np.int64)
    x = red.G @ b + red.Z @ w
    AI = A[ineq]
    g = P @ x + q + AI.T @ yI
    yE = -(red.G.T @ g)
    y = jnp.zeros((A.shape[0],), x.dtype).at[ineq].set(yI).at[eq].set(yE)
    return x, y


def iteration_cost(nw: int, mI: int) -> int:
    """Multiply-adds of one ADMM iteration on the (dense) reduced problem."""
    return nw * nw + 2 * mI * nw


@functools.partial(jax.tree_util.register_dataclass, data_fields=["P", "A", "red", "inner"],
                   meta_fields=["eq_rows", "in_rows"])
@dataclasses.dataclass(frozen=True)
class EliminatedState:
    """P [nz, nz], A [nc, nz]: the raw matrices (the adjoint's cotangents go to them); red:
    the `Reduction`; inner: the inner solver's state on the reduced QP. Static: the row
    split (equality rows, the others)."""

    P: object
    A: object
    red: object
    inner: object
    eq_rows: tuple = ()
    in_rows: tuple = ()


def _split(structure: QPStructure, where: str):
    kinds = structure.row_kind if structure is not None else None
    if kinds is None or not structure.eq_full_rank:
        raise ValueError(f"{where}: the structure must know the row kinds and the equality "
                         f"rows must have full row rank (structure.eq_full_rank); got "
                         f"{'no row kinds' if kinds is None else 'eq_full_rank False'}")
    eq = tuple(i for i, k in enumerate(kinds) if k == ROW_EQ)
    ineq = tuple(i for i, k in enumerate(kinds) if k != ROW_EQ)
    return eq, ineq


@dataclass(frozen=True)
class EqualityEliminated:
    """A JAX solver on the null space of the equality rows: `inner` (e.g. `ADMM()`, `IPM()`)
    solves the reduced QP (module docstring) and the full (x, y) is recovered. The equality
    rows are those of `structure.row_kind` at `init` (they must have full row rank); a later
    solve whose l, u differ on one of them returns NUMERICAL_ERROR."""

    inner: object

    @staticmethod
    def iteration_cost(structure: QPStructure) -> int:
        """Multiply-adds of one (dense) ADMM iteration on the reduced QP of this structure."""
        me = sum(1 for k in structure.row_kind if k == ROW_EQ)
        return iteration_cost(structure.nz - me, structure.nc - me)

    @highest
    def init(self, P, A, L, U, Q, structure: QPStructure) -> EliminatedState:
        eq, ineq = _split(structure, "EqualityEliminated.init")
        dt = float_dtype(P, A)
        P, A = jnp.asarray(P, dt), jnp.asarray(A, dt)
        red = reduce(jax.lax.stop_gradient(P), jax.lax.stop_gradient(A), eq, ineq)
        Lr = Ur = Qr = None
        if L is not None:
            def one(q, l, u):
                return reduced_data(red, eq, ineq, q, clip_bounds(l, dt), clip_bounds(u, dt))[1:]

            Qr, Lr, Ur = jax.vmap(one)(*(jax.lax.stop_gradient(a) for a in (Q, L, U)))
        nw, mI = structure.nz - len(eq), len(ineq)
        st_r = dataclasses.replace(dense_structure(nw, mI),
                                   row_kind=tuple(structure.row_kind[i] for i in ineq))
        inner = self.inner.init(red.Pr, red.Ar, Lr, Ur, Qr, st_r)
        return EliminatedState(P, A, red, inner, eq, ineq)

    @staticmethod
    def _pre(s: EliminatedState, q, l, u, x0, y0):
        """One problem's reduced data: (b, q_r, l_r, u_r, w0, y0_I)."""
        dt = s.P.dtype
        ineq = np.asarray(s.in_rows, np.int64)
        q = jnp.asarray(q, dt)
        l, u = clip_bounds(l, dt), clip_bounds(u, dt)
        b, qr, lr, ur = reduced_data(s.red, s.eq_rows, s.in_rows, q, l, u)
        w0 = s.red.Z.T @ (jnp.asarray(x0, dt) - s.red.G @ b)
        return b, qr, lr, ur, w0, jnp.asarray(y0, dt)[ineq]

    @staticmethod
    def _post(s: EliminatedState, q, l, u, b, inner: Solution, inner_masks):
        """The full problem's (Solution, masks) from the reduced solution of one problem."""
        dt = s.P.dtype
        eq, ineq = np.asarray(s.eq_rows, np.int64), np.asarray(s.in_rows, np.int64)
        q = jnp.asarray(q, dt)
        l, u = clip_bounds(l, dt), clip_bounds(u, dt)
        lo_r, up_r = inner_masks
        x, y = recover(s.red, s.P, s.A, s.eq_rows, s.in_rows, q, b, inner.x, inner.y)
        not_eq = jnp.any(l[eq] != u[eq])  # the state was built for equalities on these rows
        status = jnp.where(not_eq, jnp.int32(Status.NUMERICAL_ERROR), inner.status)
        ok = (status == Status.SOLVED) | (status == Status.SOLVED_INACCURATE)
        yE = y[eq]
        lo = jnp.zeros(l.shape, bool).at[ineq].set(lo_r).at[eq].set(yE < 0)
        up = jnp.zeros(l.shape, bool).at[ineq].set(up_r).at[eq].set(yE >= 0)
        obj = 0.5 * x @ (s.P @ x) + q @ x
        nan = jnp.asarray(jnp.nan, dt)
        sol = Solution(jnp.where(ok, x, nan), jnp.where(ok, y, nan), jnp.where(ok, obj, nan),
                       status.astype(jnp.int32), inner.stats)
        return sol, (lo, up)

    @highest
    def solve(self, s: EliminatedState, q, l, u, x0, y0):
        b, qr, lr, ur, w0, y0r = self._pre(s, q, l, u, x0, y0)
        return self._post(s, q, l, u, b, *self.inner.solve(s.inner, qr, lr, ur, w0, y0r))

    @highest
    def solve_batch(self, s: EliminatedState, Q, L, U, X0, Y0):
        b, qr, lr, ur, w0, y0r = jax.vmap(self._pre, in_axes=(None, 0, 0, 0, 0, 0))(
            s, Q, L, U, X0, Y0)
        inner = self.inner.solve_batch(s.inner, qr, lr, ur, w0, y0r)
        return jax.vmap(self._post, in_axes=(None, 0, 0, 0, 0, 0, 0))(s, Q, L, U, b, *inner)
