"""The LMPC (7.23) and Algorithm 1 (7.24).

Problem (7.23) for N_t = p: a disturbance-feedback policy u_k = g_k + sum_{s<k} M_ks w_s (7.23h)
for k < p, the safe policy kappa^{j-1} (7.23i)-(7.23j) for k >= p; the cost on the nominal
(certainty-equivalent) trajectory (7.23a), (7.23c); robust constraints (7.23f)-(7.23g) by
enumerating the disturbance vertices (l^k scenario states at level k). Two exact reductions
keep the LP small:

* the scenario states past level p need no multipliers: a state in CS^{j-1} can be kept there
  by any policy of SP^{j-1} for every later disturbance (Proposition 6), so the robust
  constraints of levels p..N reduce to x_p(w) in CS^{j-1} for the l^p level-p states (facets of
  conv X^{j-1});
* the safe pairs {(x, U lambda) : lambda in Lambda(x)} of (7.20) are conv{(X_i, U_i)}, so the
  nominal steps k >= p are (x_k, u_k) in that polytope (its facets);
* Q^{j-1}(x_N) with x_N in CS^{j-1} is (7.17) split exactly (`vertex_set.QSplit`): the planes
  of the lower facets of most columns, each a row with one epigraph variable, and one
  multiplier for each of the few columns that would make nearly vertical facets (nearly
  duplicated columns with different J; as plain planes, rows with |a| up to 7e6 on CS^11 of
  Section 7.5.2, where Clarabel and the interior point failed: `build_problem`'s `terminal`).

States are condensed (affine in x_t and the variables), so an LP is `l <= A z <= u` with only
the bounds depending on x_t: l = lo - Ax x_t - c. Algorithm 1 pads the N + 1 LPs to one shape
and solves them as ONE batched call (`backend="jax-ipm"`), then picks the least cost.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.policy_robust.qfunction import QFunctionFailed, clarabel_safe_policy, safe_policy
from jlmpc.policy_robust.vertex_set import (
    HForm,
    QSplit,
    VertexSafeSet,
    hull_hform,
    padded,
    q_pieces,
    q_split,
)
from jlmpc.solvers import INF, IPM, Status, solve_qp, usable


class SafeSetForms(NamedTuple):
    """Facet forms of the data of iteration j - 1 used by (7.23): CS (conv X), the safe pairs
    (conv (X, U)), Q^{j-1} pieces (G x - g: the max of the lower facets' planes, nearly
    vertical ones dropped; `terminal="planes"` only), the vertex set itself, and Q^{j-1} split
    exactly into bounded-slope planes and a few columns with multipliers (`QSplit`, the
    default terminal cost)."""

    cs: HForm
    graph: HForm
    qG: np.ndarray
    qg: np.ndarray
    data: VertexSafeSet
    q: QSplit | None = None


def safe_set_forms(data: VertexSafeSet) -> SafeSetForms:
    X, U = np.asarray(data.X), np.asarray(data.U)
    q = q_pieces(data)
    return SafeSetForms(hull_hform(X), hull_hform(np.column_stack([X, U])),
                        np.asarray(q.G), np.asarray(q.g), data, q_split(data))


TERMINALS = ("split", "planes", "barycentric")


class LMPCProblem(NamedTuple):
    """One LP of (7.23) for N_t = p: rows l <= A z <= u with l = lo - Ax x - c, u = hi - Ax x - c;
    cost q'z. `g`, `M`, `ub` index the policy variables (for the first input and the tree)."""

    p: int
    q: np.ndarray
    A: np.ndarray
    Ax: np.ndarray
    c: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    g: list
    M: dict
    ub: list

    def bounds(self, x):
        off = self.Ax @ np.asarray(x, float) + self.c
        return self.lo - off, self.hi - off


class _Rows:
    def __init__(self, D):
        self.D, self.rows, self.lo, self.hi = D, [], [], []

    def add(self, R, lo, hi):
        R = np.atleast_2d(R)
        self.rows.append(R)
        self.lo.append(np.broadcast_to(lo, (R.shape[0],)))
        self.hi.append(np.broadcast_to(hi, (R.shape[0],)))

    def le(self, H, expr, h):                       # H expr <= h
        if H.shape[0]:
            self.add(H @ expr, -INF, h)

    def eq(self, E, expr, e):
        if E.shape[0]:
            self.add(E @ expr, e, e)


def _terminal_split(forms: SafeSetForms, terminal: str) -> QSplit | None:
    """The split of Q^{j-1} the terminal rows use (None: the plain planes)."""
    if terminal == "planes":
        return None
    if terminal == "barycentric":                   # every column a multiplier: (7.17) itself
        n = np.shape(forms.data.X)[1]
        return QSplit(np.zeros((0, n)), np.zeros(0),
                      HForm(np.zeros((0, n)), np.zeros(0), np.zeros((0, n)), np.zeros(0)),
                      np.asarray(forms.data.X, float), np.asarray(forms.data.J, float),
                      np.zeros(0, int))
    return forms.q if forms.q is not None else q_split(forms.data)


def build_problem(problem, forms: SafeSetForms, p: int, terminal: str = "split") -> LMPCProblem:
    """The LP of (7.23) for N_t = p (see the module docstring). `terminal` is the form of
    Q^{j-1}(x_N) and of x_N in CS^{j-1}: "split" (default; exact: `QSplit`, bounded-slope
    planes of most columns plus multipliers for the few columns that make nearly vertical
    facets), "barycentric" (exact: (7.17) with one multiplier per column, K more variables:
    the reference), "planes" (the max of the lower facets' planes with x_N in CS^{j-1}: exact
    up to the dropped nearly vertical facets, but rows with slopes up to 1e7 on the larger safe
    sets, where Clarabel and the interior point fail: docs/POLICY_ROBUST.md)."""
    n, m, N, Wv = problem.n, problem.m, problem.N, problem.W_vertices
    A, B = problem.A, problem.B
    if not 0 <= p <= N:
        raise ValueError(f"build_problem: argument 'p' must be in 0..{N}, got {p}")
    if terminal not in TERMINALS:
        raise ValueError(f"build_problem: argument 'terminal' must be one of {TERMINALS}, "
                         f"got {terminal!r}")
    split = _terminal_split(forms, terminal)
    # variable layout
    nz = 0
    g = []
    for _ in range(p):
        g.append(np.arange(nz, nz + m))
        nz += m
    M = {}
    for k in range(p):
        for s in range(k):
            M[(k, s)] = np.arange(nz, nz + m * n).reshape(m, n)
            nz += m * n
    ub = []
    for _ in range(p, N):
        ub.append(np.arange(nz, nz + m))
        nz += m
    tx, tu = np.arange(nz, nz + N), np.arange(nz + N, nz + 2 * N)
    tQ = nz + 2 * N
    nz += 2 * N + 1
    r2 = 0 if split is None else len(split.J2)
    mu = np.arange(nz, nz + r2)                     # multipliers of the columns in S2
    nz += r2
    D = nz + n + 1                                  # [z; x; 1]
    xcols, one = np.arange(nz, nz + n), nz + n

    def u_df(k, seq):
        E = np.zeros((m, D))
        E[:, g[k]] = np.eye(m)
        for s in range(k):
            w = Wv[seq[s]] if seq is not None else np.zeros(n)
            for i in range(m):
                E[i, M[(k, s)][i]] += w
        return E

    rows = _Rows(D)
    x0 = np.zeros((n, D))
    x0[:, xcols] = np.eye(n)
    level = [((), x0)]
    for k in range(p):
        for seq, S in level:
            if k >= 1:
                rows.le(problem.Hx, S, problem.hx)
            rows.le(problem.Hu, u_df(k, seq), problem.hu)
        nxt = []
        for seq, S in level:
            base = A @ S + B @ u_df(k, seq)
            for i in range(problem.l):
                S2 = base.copy()
                S2[:, one] += Wv[i]
                nxt.append((seq + (i,), S2))
        level = nxt
    if p >= 1:
        for _, S in level:
            rows.le(forms.cs.H, S, forms.cs.h)
            rows.eq(forms.cs.E, S, forms.cs.e)
    # nominal path
    xs, us = [x0], []
    for k in range(N):
        if k < p:
            u = u_df(k, None)
        else:
            u = np.zeros((m, D))
            u[:, ub[k - p]] = np.eye(m)
            pair = np.vstack([xs[k], u])
            rows.le(forms.graph.H, pair, forms.graph.h)
            rows.eq(forms.graph.E, pair, forms.graph.e)
        us.append(u)
        xs.append(A @ xs[k] + B @ u)
    if split is None:
        rows.le(forms.cs.H, xs[N], forms.cs.h)
        rows.eq(forms.cs.E, xs[N], forms.cs.e)
    Gx, gx = np.asarray(problem.cost_x.G), np.asarray(problem.cost_x.g)
    Gu, gu = np.asarray(problem.cost_u.G), np.asarray(problem.cost_u.g)
    for k in range(N):
        R = problem.w_x * (Gx @ xs[k])
        R[:, tx[k]] -= 1.0
        rows.add(R, -INF, problem.w_x * gx)
        R = problem.w_u * (Gu @ us[k])
        R[:, tu[k]] -= 1.0
        rows.add(R, -INF, problem.w_u * gu)
    if split is None:
        R = forms.qG @ xs[N]
        R[:, tQ] -= 1.0
        rows.add(R, -INF, forms.qg)
    else:
        _split_rows(rows, split, xs[N], mu, tQ, one)
    Rm = np.vstack(rows.rows)
    q = np.zeros(nz)
    q[tx] = q[tu] = 1.0
    q[tQ] = 1.0
    if r2:
        q[mu] = split.J2
    return LMPCProblem(p, q, Rm[:, :nz], Rm[:, xcols], Rm[:, one], np.concatenate(rows.lo),
                       np.concatenate(rows.hi), g, M, ub)


def _split_rows(rows: _Rows, split: QSplit, xN, mu, tQ, one) -> None:
    """t_Q >= theta Q1(y) and x_N = theta y + X2' mu (`QSplit`) in the perspective variable
    Y = theta y = x_N - X2' mu, theta = 1 - 1'mu: G Y - g theta <= t_Q, H Y <= h theta,
    E Y = e theta, mu >= 0, theta >= 0 (so x_N is in conv(S1 u S2) = CS^{j-1}). The cost adds
    J2' mu. Without S1 (the barycentric form): Y = 0, theta = 0, t_Q = 0."""
    n, D = xN.shape
    Y = xN.copy()
    Y[:, mu] -= split.X2.T
    th = np.zeros((1, D))
    th[0, one] = 1.0
    th[0, mu] -= 1.0
    if mu.size:
        I = np.zeros((mu.size, D))
        I[np.arange(mu.size), mu] = 1.0
        rows.add(I, 0.0, INF)
    if split.S1.size == 0:
        rows.add(Y, 0.0, 0.0)
        rows.add(th, 0.0, 0.0)
        T = np.zeros((1, D))
        T[0, tQ] = 1.0
        rows.add(T, 0.0, 0.0)
        return
    if mu.size:
        rows.add(th, 0.0, INF)
    R = split.G @ Y - np.outer(split.g, th)
    R[:, tQ] -= 1.0
    rows.add(R, -INF, 0.0)
    hull = split.hull
    if hull.H.shape[0]:
        rows.add(hull.H @ Y - np.outer(hull.h, th), -INF, 0.0)
    if hull.E.shape[0]:
        rows.add(hull.E @ Y - np.outer(hull.e, th), 0.0, 0.0)


class Algorithm1(NamedTuple):
    """The N + 1 problems of (7.23) padded to one shape: q [N+1, nz], A [N+1, nc, nz]."""

    problems: tuple
    q: np.ndarray
    A: np.ndarray
    Ax: np.ndarray
    c: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    def bounds(self, x):
        """l, u [..., N+1, nc] at states x [..., n]."""
        off = np.einsum("pcn,...n->...pc", self.Ax, np.asarray(x, float)) + self.c
        return self.lo - off, self.hi - off


def algorithm1_problems(problem, forms: SafeSetForms, terminal: str = "split") -> Algorithm1:
    probs = tuple(build_problem(problem, forms, p, terminal) for p in range(problem.N + 1))
    nz = max(pr.q.size for pr in probs)
    nc = max(pr.A.shape[0] + nz - pr.q.size for pr in probs)
    nc = -(-nc // 512) * 512                          # rows in steps of 512: fewer compilations
    n = problem.n
    P = len(probs)
    q, A = np.zeros((P, nz)), np.zeros((P, nc, nz))
    Ax, c = np.zeros((P, nc, n)), np.zeros((P, nc))
    lo, hi = np.full((P, nc), -INF), np.full((P, nc), INF)
    for i, pr in enumerate(probs):
        r, v = pr.A.shape
        q[i, :v] = pr.q
        A[i, :r, :v], Ax[i, :r], c[i, :r] = pr.A, pr.Ax, pr.c
        lo[i, :r], hi[i, :r] = pr.lo, pr.hi
        pad = np.arange(v, nz)                       # padding variables fixed at 0
        A[i, r + np.arange(pad.size), pad] = 1.0
        lo[i, r:r + pad.size] = hi[i, r:r + pad.size] = 0.0
    return Algorithm1(probs, q, A, Ax, c, lo, hi)


class Step(NamedTuple):
    """Algorithm 1 at one state: u the input (7.24), cost J^LMPC, p the chosen N_t, z its
    solution, objs/status of the N + 1 problems."""

    u: np.ndarray
    cost: float
    p: int
    z: np.ndarray
    objs: np.ndarray
    status: np.ndarray


class LMPCInfeasible(RuntimeError):
    """No N_t in 0..N gave a usable solution (the state is outside C^j (7.25))."""


@jax.jit
def _ipm_batch(q, A, lo, hi):
    def one(q, A, lo, hi):
        return solve_qp(jnp.zeros((A.shape[1], A.shape[1]), A.dtype), q, A, lo, hi,
                        backend=IPM())
    return jax.vmap(one)(q, A, lo, hi)


class BatchSolution(NamedTuple):
    """x [B*(N+1), nz], obj, status; `fallback` [B*(N+1)] True where Clarabel re-solved it."""

    x: np.ndarray
    obj: np.ndarray
    status: np.ndarray
    fallback: np.ndarray


def solve_algorithm1(alg: Algorithm1, xs, fallback: bool = True, backend: str = "jax-ipm"):
    """All N + 1 problems at a batch of states xs [B, n] in ONE call. backend "jax-ipm": one
    batched call of the JAX interior point on the padded problems (jit, vmap; the accelerator
    path); "daqp": the unpadded problems on the host by DAQP (dual active set; 1.2 ms for the
    4 LPs of Section 7.5 on this project's 2-core CPU, where the batched interior point took
    37 ms and Clarabel 23 ms: docs/BENCHMARKS.md). DAQP's tolerances are absolute (1e-6):
    the predicted states of its solutions can sit ~1e-7 outside CS^{j-1}, where the safe
    policy's LP of the next tree fails, so the closed loops (`iteration.closed_loop`) keep the
    interior point. With `fallback`, problems that end unusable are re-solved by Clarabel
    and marked: for the interior point those it ends neither SOLVED nor PRIMAL_INFEASIBLE
    (MAX_ITER at the boundary of C^j, where the LP is degenerate); for DAQP every one not
    SOLVED (its infeasibility verdicts are checked, not trusted)."""
    if backend not in ("jax-ipm", "daqp"):
        raise ValueError(f"solve_algorithm1: argument 'backend' must be 'jax-ipm' or 'daqp', "
                         f"got {backend!r}")
    xs = np.atleast_2d(np.asarray(xs, float))
    Bn, P = xs.shape[0], alg.q.shape[0]
    nz, nc = alg.q.shape[1], alg.A.shape[1]
    if backend == "daqp":
        return _host_algorithm1(alg, xs, fallback), (Bn, P)
    lo, hi = alg.bounds(xs)                                      # [B, P, nc]
    A = np.broadcast_to(alg.A, (Bn, P, nc, nz)).reshape(-1, nc, nz)
    q = np.broadcast_to(alg.q, (Bn, P, nz)).reshape(-1, nz)
    lo, hi = lo.reshape(-1, nc), hi.reshape(-1, nc)
    sol = _ipm_batch(jnp.asarray(q), jnp.asarray(A), jnp.asarray(lo), jnp.asarray(hi))
    x, obj = np.array(sol.x), np.array(sol.obj)
    status = np.array(sol.status)
    fb = np.zeros(status.shape, bool)
    if fallback:
        redo = np.where((status != Status.SOLVED.value)
                        & (status != Status.PRIMAL_INFEASIBLE.value))[0]
        for i in redo:
            r = solve_qp(np.zeros((nz, nz)), q[i], A[i], lo[i], hi[i], backend="clarabel")
            x[i], obj[i], status[i], fb[i] = np.asarray(r.x), float(r.obj), int(r.status), True
    return BatchSolution(x, obj, status, fb), (Bn, P)


def _host_algorithm1(alg: Algorithm1, xs, fallback: bool) -> BatchSolution:
    """The unpadded problems by DAQP, state by state, in the padded layout of `BatchSolution`
    (x beyond each problem's variables 0)."""
    Bn, P, nz = xs.shape[0], len(alg.problems), alg.q.shape[1]
    x, obj = np.zeros((Bn * P, nz)), np.full(Bn * P, np.nan)
    status, fb = np.zeros(Bn * P, np.int32), np.zeros(Bn * P, bool)
    for b, xb in enumerate(xs):
        for p, pr in enumerate(alg.problems):
            i = b * P + p
            lo, hi = pr.bounds(xb)
            Z = np.zeros((pr.q.size,) * 2)
            r = solve_qp(Z, pr.q, pr.A, lo, hi, backend="daqp", check=False)
            if fallback and int(r.status) != Status.SOLVED.value:
                r = solve_qp(Z, pr.q, pr.A, lo, hi, backend="clarabel", check=False)
                fb[i] = True
            status[i], obj[i] = int(r.status), float(r.obj)
            x[i, :pr.q.size] = np.nan_to_num(np.asarray(r.x))
    return BatchSolution(x, obj, status, fb)


def first_input(pr: LMPCProblem, z) -> np.ndarray:
    return np.asarray(z)[pr.g[0]] if pr.p >= 1 else np.asarray(z)[pr.ub[0]]


def select(alg: Algorithm1, sol, shape):
    """Algorithm 1's argmin over N_t per state: list of Step (None where none is usable)."""
    Bn, P = shape
    obj = np.asarray(sol.obj).reshape(Bn, P)
    st = np.asarray(sol.status).reshape(Bn, P)
    z = np.asarray(sol.x).reshape(Bn, P, -1)
    out = []
    for b in range(Bn):
        ok = np.asarray(usable(st[b]))
        if not ok.any():
            out.append(None)
            continue
        o = np.where(ok, obj[b], np.inf)
        p = int(np.argmin(o))
        pr = alg.problems[p]
        zz = z[b, p, :pr.q.size]
        out.append(Step(first_input(pr, zz), float(o[p]), p, zz, obj[b], st[b]))
    return out


def algorithm1(alg: Algorithm1, x, fallback: bool = True) -> Step:
    """Algorithm 1 at one state (7.24); raises LMPCInfeasible if no N_t is usable."""
    sol, shape = solve_algorithm1(alg, x, fallback)
    step = select(alg, sol, shape)[0]
    if step is None:
        raise LMPCInfeasible(f"algorithm1: no N_t usable at x = {np.asarray(x).tolist()} "
                             f"(statuses {[Status(int(s)).name for s in np.ravel(sol.status)]})")
    return step


def algorithm1_one_by_one(alg: Algorithm1, x, backend: str = "clarabel"):
    """The N + 1 unpadded problems solved one by one (the reference): [(obj, status, z)]."""
    out = []
    for pr in alg.problems:
        lo, hi = pr.bounds(x)
        r = solve_qp(np.zeros((pr.q.size,) * 2), pr.q, pr.A, lo, hi, backend=backend)
        out.append((float(r.obj) if r.status == Status.SOLVED else np.inf, int(r.status),
                    np.asarray(r.x)))
    return out


def predicted_tree(problem, pr: LMPCProblem, z, x, u0, prev: VertexSafeSet):
    """The predicted policy's scenario states and inputs, levels 0..N (7.12): the disturbance
    feedback (g, M) at the vertex sequences for k < p; the safe policy kappa^{j-1,*} (7.21)
    past p (the applied u0 at the root; the batched LP, Clarabel at the nodes where it stalls).
    Returns per-level (states [l^k, n], inputs [l^k, m])."""
    n, N, Wv, l = problem.n, problem.N, problem.W_vertices, problem.l
    A, B = problem.A, problem.B
    z = np.asarray(z)
    states, inputs = [np.asarray(x, float)[None]], []
    seqs = [()]
    for k in range(N):
        V = states[k]
        if k == 0:
            U = np.asarray(u0, float)[None]
        elif k < pr.p:
            U = np.stack([z[pr.g[k]] + sum(z[pr.M[(k, s)]] @ Wv[seq[s]] for s in range(k))
                          for seq in seqs])
        else:
            U, _, st = safe_policy(padded(prev), jnp.asarray(V))
            U = np.array(U)
            for i in np.nonzero(np.asarray(st) != Status.SOLVED.value)[0]:
                try:                                   # the batched LP stalled: Clarabel
                    U[i] = clarabel_safe_policy(prev, V[i])[0]
                except QFunctionFailed as e:
                    raise RuntimeError(f"predicted_tree: the safe policy's LP failed at the "
                                       f"level-{k} node {V[i].tolist()} ({e})") from e
        inputs.append(U)
        nxt = (V @ A.T + U @ B.T)[:, None, :] + Wv[None]
        states.append(nxt.reshape(-1, n))
        seqs = [s + (i,) for s in seqs for i in range(l)]
    return states, inputs


def explore(problem, alg: Algorithm1, direction, fixed=None, margin: float = 1e-6):
    """x0^j = argmin_{x in C^j, b x = 0} a x (Section 7.5.2), C^j of (7.25): per N_t the LP of
    (7.23) with x a variable, then the best over N_t; moved back by `margin` along a."""
    a = np.asarray(direction, float)
    n = problem.n
    fixed = np.array([[0.0, 1.0]]) if fixed is None else np.atleast_2d(fixed)
    best = None
    for pr in alg.problems:
        nz = pr.q.size
        Afull = np.vstack([np.column_stack([pr.A, pr.Ax]),
                           np.column_stack([np.zeros((len(fixed), nz)), fixed])])
        lo = np.concatenate([pr.lo - pr.c, np.zeros(len(fixed))])
        hi = np.concatenate([pr.hi - pr.c, np.zeros(len(fixed))])
        q = np.concatenate([np.zeros(nz), a])
        r = solve_qp(np.zeros((nz + n,) * 2), q, Afull, lo, hi, backend="clarabel")
        if r.status == Status.SOLVED and (best is None or r.obj < best[0]):
            best = (float(r.obj), np.asarray(r.x)[nz:])
    if best is None:
        raise LMPCInfeasible("explore: no N_t gives a feasible LP")
    return best[1] + margin * a / np.linalg.norm(a)          # a x is minimised: back inside
