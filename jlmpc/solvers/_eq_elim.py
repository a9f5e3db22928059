"""Exact elimination of the equality rows of a QP (a null-space reduction), so that the ADMM
iterates on the free directions only.

For the canonical QP  min 1/2 z'Pz + q'z,  l <= Az <= u  whose rows split into equalities
E z = b (b = l_E = u_E) and the rest A_I z in [l_I, u_I], with E [me, nz] of full row rank:

    E' = [Q1 Q2] [R1; 0],   Z = Q2 [nz, nw] (orthonormal, E Z = 0),   G = Q1 R1^-T  (E G = I)

and every feasible z is  z = G b + Z w.  The reduced QP in w [nw] is

    min 1/2 w' (Z'PZ) w + (Z'q + Z'PG b)' w,   l_I - A_I G b <= (A_I Z) w <= u_I - A_I G b,

with the same inequality multipliers y_I, and the equality multipliers come back from
stationarity  P z + q + A_I' y_I + E' y_E = 0:   y_E = -G' (P z + q + A_I' y_I).

In MPC the equalities are the dynamics and the initial state (b carries x0), so the ADMM runs
on the inputs' directions: for the double integrator with N = 10, 10 variables and 32 rows
instead of 32 variables and 54 rows. Everything that depends on b is a matrix-vector product
with matrices built once here, so under `vmap` over (q, l, u) they stay shared.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jlmpc.solvers._qp import INF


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


def full_row_rank(E) -> bool:
    """Whether concrete E [me, nz] has full row rank (numpy, relative tolerance)."""
    E = np.asarray(E, np.float64)
    if E.shape[0] == 0 or E.shape[0] > E.shape[1]:
        return False
    s = np.linalg.svd(E, compute_uv=False)
    return bool(s[-1] > max(E.shape) * np.finfo(np.float64).eps * 1e3 * s[0])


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
