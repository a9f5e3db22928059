"""A robust MPC for iteration 0 of Section 7.5.1 (the thesis does not say which): the tube MPC
u_k = v_k + K (x_k - z_k) with the disturbance-free z (Chisci et al. 2001), horizon N0 and
terminal set O, its robust constraints by the vertices of the error sets
E_k = W + (A + BK) W + ... + (A + BK)^{k-1} W (exact vertex propagation):

    z_k + e in X, v_k + K e in U (e in E_k),  z_N0 + e in O (e in E_N0),  min sum h(z_k, v_k).

Its predicted policy at time t has the states z_k + vert(E_k) with the inputs v_k + K e: the
trees of (7.12) for iteration 0 (level sizes |vert E_k|, the same at every t).
"""

from __future__ import annotations

import numpy as np

from jlmpc.policy_robust.lmpc import LMPCInfeasible
from jlmpc.polytopes import robust_reachable_vertices
from jlmpc.sets import polytope
from jlmpc.solvers import INF, Status, solve_qp


def error_vertices(problem, steps: int):
    """vert(E_k), k = 0..steps (E_0 = {0})."""
    Acl = problem.A + problem.B @ problem.K
    return robust_reachable_vertices(Acl, np.zeros(problem.n), _W(problem), steps)


def _W(problem):
    from jlmpc.polytopes import from_vertices
    P = from_vertices(problem.W_vertices)
    return polytope(np.asarray(P.H), np.asarray(P.h))


def tube_lp(problem, x, N0: int, E):
    """The tube MPC LP at x: (v [N0, m], z [N0+1, n], cost) or None if infeasible."""
    n, m, A, B = problem.n, problem.m, problem.A, problem.B
    Gx, gx = np.asarray(problem.cost_x.G), np.asarray(problem.cost_x.g)
    Gu, gu = np.asarray(problem.cost_u.G), np.asarray(problem.cost_u.g)
    nv = N0 * m
    nz = nv + 2 * N0
    # z_k = A^k x + sum_i A^{k-1-i} B v_i: affine [n, nz], [n]
    Z, zc = [np.zeros((n, nz))], [np.asarray(x, float)]
    for k in range(N0):
        Zk = A @ Z[k]
        Zk[:, k * m:(k + 1) * m] += B
        Z.append(Zk)
        zc.append(A @ zc[k])
    rows, lo, hi = [], [], []

    def le(R, r0, h):
        rows.append(R)
        lo.append(np.full(R.shape[0], -INF))
        hi.append(h - r0)

    for k in range(N0 + 1):
        V = np.asarray(E[k])
        if 1 <= k < N0:
            shift = np.max(V @ problem.Hx.T, axis=0)
            le(problem.Hx @ Z[k], problem.Hx @ zc[k], problem.hx - shift)
        if k < N0:
            shift = np.max(V @ problem.K.T @ problem.Hu.T, axis=0)
            Rv = np.zeros((m, nz))
            Rv[:, k * m:(k + 1) * m] = np.eye(m)
            le(problem.Hu @ Rv, np.zeros(len(problem.hu)), problem.hu - shift)
            R = problem.w_x * Gx @ Z[k]
            R[:, nv + k] -= 1.0
            le(R, problem.w_x * Gx @ zc[k], problem.w_x * gx)
            R = problem.w_u * Gu @ Rv
            R[:, nv + N0 + k] -= 1.0
            le(R, np.zeros(len(gu)), problem.w_u * gu)
    shift = np.max(np.asarray(E[N0]) @ problem.HO.T, axis=0)
    le(problem.HO @ Z[N0], problem.HO @ zc[N0], problem.hO - shift)
    Am = np.vstack(rows)
    q = np.zeros(nz)
    q[nv:] = 1.0
    r = solve_qp(np.zeros((nz, nz)), q, Am, np.concatenate(lo), np.concatenate(hi),
                 backend="clarabel")
    if r.status != Status.SOLVED:
        return None
    v = np.asarray(r.x)[:nv].reshape(N0, m)
    z = np.array([Z[k] @ r.x + zc[k] for k in range(N0 + 1)])
    return v, z, float(r.obj)


def shortest_horizon(problem, x, N_max: int = 40) -> int:
    """The least N0 for which the tube MPC is feasible at x."""
    E = error_vertices(problem, N_max)
    for N0 in range(1, N_max + 1):
        if tube_lp(problem, x, N0, E) is not None:
            return N0
    raise LMPCInfeasible(f"shortest_horizon: no N0 <= {N_max} is feasible at {x}")


def tube_closed_loop(problem, x0, N0: int, ws=None, steps: int = 60):
    """The receding-horizon tube MPC from x0 until O: (x [T+1, n], u [T, m], trees per step as
    (states, inputs) with levels 0..N0)."""
    E = error_vertices(problem, N0)
    x = np.asarray(x0, float)
    xs, us, per = [x], [], []
    for t in range(steps):
        if problem.in_goal(x):
            break
        sol = tube_lp(problem, x, N0, E)
        if sol is None:
            raise LMPCInfeasible(f"tube_closed_loop: infeasible at step {t}, x = {x}")
        v, z, _ = sol
        states = [z[k] + np.asarray(E[k]) for k in range(N0 + 1)]
        inputs = [v[k] + np.asarray(E[k]) @ problem.K.T for k in range(N0)]
        per.append((states, inputs))
        u = v[0]
        us.append(u)
        w = np.zeros(problem.n) if ws is None else np.asarray(ws[t], float)
        x = problem.A @ x + problem.B @ u + w
        xs.append(x)
    return np.array(xs), np.array(us).reshape(-1, problem.m), per
