"""QP families shared by the solver tests: MPC-shaped QPs in the FTOCP layout (with and
without a terminal hull), random QPs, and the Clarabel reference (tight)."""

from __future__ import annotations

import numpy as np

from jlmpc.solvers import INF, Status, solve_qp

SOLVED = (int(Status.SOLVED), int(Status.SOLVED_INACCURATE))


def random_qp(rng, nz=8, nc=10, feasible=True):
    M = rng.normal(size=(nz, nz))
    P = M @ M.T + 1e-3 * np.eye(nz)
    q = rng.normal(size=nz)
    A = rng.normal(size=(nc, nz))
    z0 = rng.normal(size=nz)
    Az = A @ z0
    lo = Az - rng.uniform(0.1, 1.0, nc)
    hi = Az + rng.uniform(0.1, 1.0, nc)
    lo[:2] = hi[:2] = Az[:2]                      # equalities
    hi[2] = np.inf                                # one-sided rows
    lo[3] = -np.inf
    if not feasible:                              # two contradictory copies of a row
        A[4] = A[5]
        lo[4], hi[4] = 10.0 + abs(Az[5]), 11.0 + abs(Az[5])
        lo[5], hi[5] = -11.0 - abs(Az[5]), -10.0 - abs(Az[5])
    return P, q, A, lo, hi


def kkt_residuals(P, q, A, l, u, x, y):
    """Stationarity, primal feasibility and complementarity of the OSQP-form KKT system."""
    stat = np.abs(P @ x + q + A.T @ y).max()
    Ax = A @ x
    prim = np.maximum(0, np.maximum(l - Ax, Ax - u)).max()
    upper = np.where(y > 0, np.abs(np.where(np.isfinite(u), u - Ax, 0)) * y, 0)
    lower = np.where(y < 0, np.abs(np.where(np.isfinite(l), Ax - l, 0)) * -y, 0)
    return stat, prim, max(upper.max(), lower.max())



def mpc_qp(rng, N=10, n=2, m=1, double_integrator=True, K=0, x0=None, xmax=None,
           umax=None, dense_cost=False, x_ref=None):
    """An MPC-shaped QP in the ftocp layout z = [x_0..x_N, u_0..u_{N-1}, lam_1..lam_K];
    rows: initial state, dynamics, state box (k = 1..N-1), input box, [hull rows, lam >= 0].
    Returns (P, q, A, l, u) as float64 numpy arrays."""
    if double_integrator:
        n, m = 2, 1
        Ad, Bd = np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]])
    else:
        Ad = rng.standard_normal((n, n))
        Ad = 1.1 * Ad / max(np.abs(np.linalg.eigvals(Ad)))  # mildly unstable
        Bd = rng.standard_normal((n, m))
    xmax = rng.uniform(2.0, 6.0) if xmax is None else xmax
    umax = rng.uniform(0.3, 1.5) if umax is None else umax
    if x0 is None:
        x0 = rng.uniform(-0.9, 0.9, n) * xmax
    nx, nu = n * (N + 1), m * N
    nz = nx + nu + K
    if dense_cost:
        G = rng.standard_normal((n, n))
        Q = G @ G.T + 0.1 * np.eye(n)
    else:
        Q = np.diag(rng.uniform(0.5, 2.0, n))
    R = np.diag(rng.uniform(0.05, 1.0, m))
    P = np.zeros((nz, nz))
    for k in range(N):
        P[n * k:n * (k + 1), n * k:n * (k + 1)] = 2 * Q
        P[nx + m * k:nx + m * (k + 1), nx + m * k:nx + m * (k + 1)] = 2 * R
    if K == 0:
        P[n * N:, n * N:][:n, :n] = 2 * Q * 5
    q = np.zeros(nz)
    if x_ref is not None:  # a reference outside the box makes state bounds active
        for k in range(N):
            q[n * k:n * (k + 1)] = -2 * Q @ x_ref
    rows, lo, hi = [], [], []
    E0 = np.zeros((n, nz))
    E0[:, :n] = np.eye(n)
    rows.append(E0), lo.append(x0), hi.append(x0)
    for k in range(N):
        D = np.zeros((n, nz))
        D[:, n * (k + 1):n * (k + 2)] = np.eye(n)
        D[:, n * k:n * (k + 1)] = -Ad
        D[:, nx + m * k:nx + m * (k + 1)] = -Bd
        rows.append(D), lo.append(np.zeros(n)), hi.append(np.zeros(n))
    for k in range(1, N):
        S = np.zeros((n, nz))
        S[:, n * k:n * (k + 1)] = np.eye(n)
        rows.append(S), lo.append(-xmax * np.ones(n)), hi.append(xmax * np.ones(n))
    for k in range(N):
        S = np.zeros((m, nz))
        S[:, nx + m * k:nx + m * (k + 1)] = np.eye(m)
        rows.append(S), lo.append(-umax * np.ones(m)), hi.append(umax * np.ones(m))
    if K:
        pts = rng.uniform(-0.5, 0.5, (K, n)) * xmax
        pts[0] = 0.0
        vals = rng.uniform(0.0, 10.0, K) + np.sum(pts ** 2, axis=1)
        mask = rng.uniform(size=K) < 0.8
        mask[0] = True
        q[nx + nu:] = np.where(mask, vals, 0.0)
        H = np.zeros((n + 1, nz))
        H[:n, n * N:n * (N + 1)] = np.eye(n)
        H[:n, nx + nu:] = -pts.T
        H[n, nx + nu:] = 1.0
        rows.append(H), lo.append(np.r_[np.zeros(n), 1.0]), hi.append(np.r_[np.zeros(n), 1.0])
        L = np.zeros((K, nz))
        L[:, nx + nu:] = np.eye(K)
        rows.append(L), lo.append(np.zeros(K)), hi.append(np.where(mask, INF, 0.0))
    return P, q, np.vstack(rows), np.concatenate(lo), np.concatenate(hi)


def random_mpc(seed):
    """A random mix: double integrator or random system, N in 3..20, some with a hull."""
    rng = np.random.default_rng(seed)
    di = rng.uniform() < 0.5
    kw = dict(N=int(rng.integers(3, 21)), double_integrator=di,
              n=int(rng.integers(2, 4)), m=int(rng.integers(1, 3)),
              K=int(rng.choice([0, 0, 20, 60])), dense_cost=bool(rng.uniform() < 0.3))
    return mpc_qp(rng, **kw)


def clarabel(P, q, A, l, u):
    """The reference: Clarabel at its tight defaults (1e-10)."""
    return solve_qp(P, q, A, l, u, backend="clarabel", check=False)


def rel_err(a, b):
    return abs(float(a) - float(b)) / max(1.0, abs(float(b)))


FAMILIES = {  # fixed shapes (one compilation each), random numbers
    "di_N10": dict(N=10),
    "rand_n3m2_N5_dense": dict(N=5, double_integrator=False, n=3, m=2, dense_cost=True),
    "di_N4_hull20": dict(N=4, K=20),
    "di_N20": dict(N=20),
}


def family_problems(name, count, seed0=0, infeasible_every=4):
    """`count` problems of one family; every `infeasible_every`-th starts with a velocity
    that the input bound cannot stop before the state bound (primal infeasible)."""
    out = []
    for i in range(count):
        rng = np.random.default_rng(1000 * seed0 + i)
        kw = dict(FAMILIES[name])
        x0 = None
        if infeasible_every and i % infeasible_every == infeasible_every - 1:
            xmax, umax = 2.0, 0.2
            n = kw.get("n", 2) if not kw.get("double_integrator", True) else 2
            x0 = np.full(n, 3.0 * xmax)
            kw.update(xmax=xmax, umax=umax)
        elif i % 2 == 0:  # track a reference outside the state box: state bounds active
            xmax = rng.uniform(2.0, 4.0)
            n = kw.get("n", 2) if not kw.get("double_integrator", True) else 2
            kw.update(xmax=xmax, x_ref=np.r_[1.5 * xmax, np.zeros(n - 1)])
        out.append(mpc_qp(rng, x0=x0, **kw))
    return out


def state_bound_active(P, A, l, u, x, N, n, tol=1e-7):
    """Whether any state-box row (k = 1..N-1) is active at x."""
    r0 = n + n * N
    rows = slice(r0, r0 + n * (N - 1))
    Ax = A[rows] @ x
    return bool(np.any(np.minimum(Ax - l[rows], u[rows] - Ax) < tol))


def feasible_di(seed=1, N=10, **kw):
    """A feasible double-integrator MPC QP (retries seeds until Clarabel solves it)."""
    for s in range(seed, seed + 50):
        prob = mpc_qp(np.random.default_rng(s), N=N, **kw)
        ref = clarabel(*prob)
        if ref.status == Status.SOLVED:
            return prob, ref
    raise AssertionError("no feasible problem found")


def strictly_complementary(P, q, A, l, u, ref, tol=1e-5):
    slack = np.minimum(A @ ref.x - l, u - A @ ref.x)
    eq = l == u
    return bool(np.all(eq | (np.abs(ref.y) > tol) | (slack > tol)))


def batch_of_states(P, q, A, l, u, n, X0):
    """L, U [B, nc]: the QP's bounds with the initial-state rows set to each row of X0."""
    L, U = np.tile(l, (len(X0), 1)), np.tile(u, (len(X0), 1))
    L[:, :n] = U[:, :n] = X0
    return L, U


def state_batch(seed, B=12, **kw):
    """One MPC QP (shared P, A) and B initial states, the last quarter far outside the
    region the input bound can hold (primal infeasible)."""
    rng = np.random.default_rng(seed)
    P, q, A, l, u = mpc_qp(rng, **kw)
    n = kw.get("n", 2) if not kw.get("double_integrator", True) else 2
    xmax = u[n + n * kw.get("N", 10)]  # first state-box row
    X0 = rng.uniform(-0.8, 0.8, (B, n)) * xmax
    X0[-(B // 4):] = 0.99 * xmax  # every state at the bound, moving outwards
    return (P, q, A, l, u), n, X0


def mpc_problem(rng, N=8, lp=False, x0=None, xmax=None, umax=None):
    """Double-integrator MPC in the canonical form, z = [x_0..x_N, u_0..u_{N-1}]; rows:
    x_0 = x0 (equalities), dynamics (equalities), state box (k = 1..N), input box, and one
    one-sided row per stage (x1 + x2 <= 2 xmax, upper bound only; lower bound INF). QP: a
    quadratic cost; LP (P = 0): a random linear cost (bounded: every variable is boxed)."""
    n, m = 2, 1
    Ad, Bd = np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]])
    xmax = rng.uniform(2.0, 6.0) if xmax is None else xmax
    umax = rng.uniform(0.3, 1.5) if umax is None else umax
    x0 = rng.uniform(-0.5, 0.5, n) * xmax if x0 is None else np.asarray(x0, float)
    nx, nu = n * (N + 1), m * N
    nz = nx + nu
    rows, lo, hi = [], [], []
    E0 = np.zeros((n, nz))
    E0[:, :n] = np.eye(n)
    rows.append(E0), lo.append(x0), hi.append(x0)
    for k in range(N):
        D = np.zeros((n, nz))
        D[:, n * (k + 1):n * (k + 2)] = np.eye(n)
        D[:, n * k:n * (k + 1)] -= Ad
        D[:, nx + m * k:nx + m * (k + 1)] -= Bd
        rows.append(D), lo.append(np.zeros(n)), hi.append(np.zeros(n))
    S = np.zeros((n * N, nz))
    S[:, n:nx] = np.eye(n * N)
    rows.append(S), lo.append(np.full(n * N, -xmax)), hi.append(np.full(n * N, xmax))
    U = np.zeros((nu, nz))
    U[:, nx:] = np.eye(nu)
    rows.append(U), lo.append(np.full(nu, -umax)), hi.append(np.full(nu, umax))
    C = np.zeros((N, nz))
    for k in range(N):
        C[k, n * (k + 1):n * (k + 2)] = 1.0
    rows.append(3.0 * C), lo.append(np.full(N, -INF)), hi.append(np.full(N, 6.0 * xmax))
    A, l, u = np.vstack(rows), np.concatenate(lo), np.concatenate(hi)
    if lp:
        P = np.zeros((nz, nz))
        q = rng.standard_normal(nz)
    else:
        G = rng.standard_normal((nz, nz)) / np.sqrt(nz)
        P = np.diag(rng.uniform(0.1, 2.0, nz)) + 0.1 * G @ G.T
        q = rng.standard_normal(nz)
    return P, q, A, l, u


