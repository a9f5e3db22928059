"""A lower bound on every iteration cost J^j(x0) of the certainty-equivalent system (7.4): the
disturbance-free optimum

    min sum_{k<T} h(x_k, u_k)   s.t.  x_{k+1} = A x_k + B u_k, x_k in X, u_k in U, x_T in O.

Every closed loop of (7.4), (7.24) is such a trajectory (constraints hold, it ends in O, and
h = 0 in O under u = K x), so J^j(x0) >= this optimum for every j and every controller: for
Section 7.5.1 it tells whether a printed cost can come from a given stage cost at all
(docs/POLICY_ROBUST.md, "Table 7.1 gap").

    nominal_optimum(problem, x0)                 # the problem's h (the max-affine pieces), an LP
    nominal_optimum(problem, x0, squared=True)   # w_x |x|_O,2^2 + w_u |u|_KO,2^2, a QP

`squared=True` is a candidate reading of Section 7.5 (it solves "N + 1 = 4 QPs" and calls the
optimal value function "piece-wise quadratic"), not the typeset h = 10 |x|_O + |u|_KO.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jlmpc.polytopes import from_vertices
from jlmpc.solvers import INF, Status, solve_qp


class NominalOptimum(NamedTuple):
    cost: float
    x: np.ndarray       # [T+1, n]
    u: np.ndarray       # [T, m]


def nominal_optimum(problem, x0, horizon: int = 30, squared: bool = False) -> NominalOptimum:
    """The disturbance-free optimum from x0 over `horizon` steps with x_T in O (see module
    docstring); raises ValueError if that problem is infeasible."""
    n, m, T = problem.n, problem.m, int(horizon)
    A, B = problem.A, problem.B
    KO = from_vertices(problem.O_vertices @ problem.K.T)
    HK, hK = np.asarray(KO.H, float), np.asarray(KO.h, float)
    if squared:
        nd, ne = n, m                       # projections d_k in O, e_k in KO
    else:
        nd, ne = 1, 1                       # epigraph variables of the two max-affine pieces
    ox, ou = 0, (T + 1) * n
    od = ou + T * m
    oe = od + T * nd
    nz = oe + T * ne

    def col(o, k, w):
        return slice(o + k * w, o + (k + 1) * w)

    rows, lo, hi = [], [], []

    def add(R, a, b):
        rows.append(np.atleast_2d(R))
        lo.append(np.broadcast_to(a, (np.atleast_2d(R).shape[0],)).astype(float))
        hi.append(np.broadcast_to(b, (np.atleast_2d(R).shape[0],)).astype(float))

    R = np.zeros((n, nz))
    R[:, col(ox, 0, n)] = np.eye(n)
    add(R, np.asarray(x0, float), np.asarray(x0, float))
    P = np.zeros((nz, nz))
    q = np.zeros(nz)
    for k in range(T):
        R = np.zeros((n, nz))
        R[:, col(ox, k + 1, n)] = -np.eye(n)
        R[:, col(ox, k, n)] = A
        R[:, col(ou, k, m)] = B
        add(R, 0.0, 0.0)
        R = np.zeros((len(problem.hx), nz))
        R[:, col(ox, k, n)] = problem.Hx
        add(R, -INF, problem.hx)
        R = np.zeros((len(problem.hu), nz))
        R[:, col(ou, k, m)] = problem.Hu
        add(R, -INF, problem.hu)
        if squared:
            R = np.zeros((len(problem.hO), nz))
            R[:, col(od, k, n)] = problem.HO
            add(R, -INF, problem.hO)
            R = np.zeros((len(hK), nz))
            R[:, col(oe, k, m)] = HK
            add(R, -INF, hK)
            Mx = np.zeros((n, nz))
            Mx[:, col(ox, k, n)] = np.eye(n)
            Mx[:, col(od, k, n)] = -np.eye(n)
            Mu = np.zeros((m, nz))
            Mu[:, col(ou, k, m)] = np.eye(m)
            Mu[:, col(oe, k, m)] = -np.eye(m)
            P += 2.0 * (problem.w_x * Mx.T @ Mx + problem.w_u * Mu.T @ Mu)
        else:
            G, g = np.asarray(problem.cost_x.G), np.asarray(problem.cost_x.g)
            R = np.zeros((len(g), nz))
            R[:, col(ox, k, n)] = G
            R[:, od + k] = -1.0
            add(R, -INF, g)                 # s_k >= G x_k - g
            G, g = np.asarray(problem.cost_u.G), np.asarray(problem.cost_u.g)
            R = np.zeros((len(g), nz))
            R[:, col(ou, k, m)] = G
            R[:, oe + k] = -1.0
            add(R, -INF, g)
            q[od + k] = problem.w_x
            q[oe + k] = problem.w_u
    R = np.zeros((len(problem.hO), nz))
    R[:, col(ox, T, n)] = problem.HO
    add(R, -INF, problem.hO)
    r = solve_qp(P, q, np.vstack(rows), np.concatenate(lo), np.concatenate(hi),
                 backend="clarabel")
    if r.status != Status.SOLVED:
        raise ValueError(f"nominal_optimum: no trajectory of {T} steps from {x0} ends in O "
                         f"(status {r.status})")
    z = np.asarray(r.x)
    return NominalOptimum(float(r.obj), z[:ou].reshape(T + 1, n), z[ou:od].reshape(T, m))
