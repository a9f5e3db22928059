"""The robust Q-function (7.15)-(7.17) and the safe policy (7.21), batched.

Predicted trees: for each stored time t, the predicted states of the policy pi_t^j at levels
k = 0..N-1 with their inputs, and the level-N states (`Trees`; all trees of one batch have the
same level sizes). The columns of X^j (7.13) are the level 0..N-1 states, U^j (7.19) their
inputs. The cost-to-go of a level-k state v (7.15) is

    J_k(v) = h(v, u(v)) + min_{gamma >= 0, 1'gamma = 1, V_{k+1} gamma = A v + B u(v)}
             J_{k+1}' gamma,      J_N(v) = Q^{j-1}(v)   (7.16)

with V_{k+1} the level-(k+1) states of the same tree (the thesis' vertices of the (k+1)-step
robust reachable set; we keep every scenario state: the same hull, and each is a valid column
of X^j). All LPs of one level, over every tree, are ONE batched call (`stdlp.solve_std_lp`).

    Q^j(x) = min_{lambda in Lambda^j(x)} J^j' lambda      (7.17), one LP per state, batched
    kappa^{j,*}(x) = U^j lambda^*(x)                      (7.21)
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.policy_robust.stdlp import StdLPSolution, solve_std_lp
from jlmpc.policy_robust.vertex_set import VertexSafeSet, padded
from jlmpc.shapes import Arr, Float
from jlmpc.solvers import INF, Status, solve_qp


def safe_policy_facets(cs: VertexSafeSet):
    """(7.17)/(7.21) precomputed for a fixed X^j: Q^j's lower facets over the lifted columns
    (X^j, J^j) and each facet's barycentric map (`jlmpc.databased.envelope`: (7.17) is the
    barycentric LP (10.8) of Chapter 10 with the columns of X^j as samples). Host, once per
    iteration; then `safe_policy_envelope`."""
    from jlmpc.databased import PolicyData, envelope

    X, U, J = (np.asarray(v, np.float64) for v in cs)
    return envelope(PolicyData(X, U, J, np.ones(len(J), bool)))


def safe_policy_envelope(env, xs: Float[Arr, "B n"]):
    """kappa^{j,*}(x) (7.21) for a batch of states from `safe_policy_facets`: (u [B, m],
    Q [B], status [B]) as `safe_policy`; a matrix product, an argmax and one (n+1) x (n+1) map
    per state (jit, vmap, any device). u is an optimal input of (7.21) where the LP's lambda
    is not unique (tested against Clarabel); outside CS^j status PRIMAL_INFEASIBLE, u NaN."""
    from jlmpc.databased import envelope_policy

    s = envelope_policy(env, xs)
    return s.u, s.value, s.status


class Trees(NamedTuple):
    """states[k] [T, n_k, n] and inputs[k] [T, n_k, m] for k < N; states[N] [T, n_N, n]."""

    states: tuple
    inputs: tuple

    @property
    def horizon(self) -> int:
        return len(self.inputs)

    def columns(self):
        """(X, U) of (7.13), (7.19): every level-0..N-1 state of every tree, as rows."""
        X = np.concatenate([np.asarray(s).reshape(-1, s.shape[-1])
                            for s in self.states[:-1]])
        U = np.concatenate([np.asarray(u).reshape(-1, u.shape[-1]) for u in self.inputs])
        return X, U


class QFunctionFailed(RuntimeError):
    """An LP of (7.15)-(7.17) did not reach SOLVED (the statuses say which)."""


def _lifted(X):
    X = jnp.asarray(X)
    return jnp.concatenate([X.T, jnp.ones((1, X.shape[0]), X.dtype)], axis=0)   # [n+1, K]


@partial(jax.jit, static_argnames=("eps", "max_iter"))
def barycentric(X: Float[Arr, "K n"], J: Float[Arr, " K"], xs: Float[Arr, "B n"],
                eps: float = 1e-9, max_iter: int = 60) -> StdLPSolution:
    """(7.17) at a batch of states: min J'lambda, X'lambda = x, 1'lambda = 1, lambda >= 0.
    States outside conv(X) end MAX_ITER (test membership by the facets first)."""
    X = jnp.asarray(X)
    mu = jnp.mean(X, axis=0)                  # centred: (X - mu)'lambda = x - mu
    xs = jnp.asarray(xs)
    xc = xs - mu.reshape((1,) * (xs.ndim - 1) + (-1,))
    b = jnp.concatenate([xc, jnp.ones(xs.shape[:-1] + (1,), xs.dtype)], axis=-1)
    return solve_std_lp(J, _lifted(X - mu[None, :]), b, eps, max_iter)


@partial(jax.jit, static_argnames=("eps", "max_iter"))
def safe_policy(cs: VertexSafeSet, xs: Float[Arr, "B n"], eps: float = 1e-9,
                max_iter: int = 60):
    """kappa^{j,*}(x) = U^j lambda^*(x) (7.21) for a batch of states: (u [B, m], Q [B], status
    [B]); u is NaN where the LP did not reach SOLVED. lambda is rescaled to sum to 1 (the LP
    meets 1'lambda = 1 to its tolerance, ~1e-9), so u is a convex combination of the stored
    inputs: within U's bounds to rounding (unscaled, inputs at |u| = 1 came out 1 + 3e-9)."""
    sol = barycentric(cs.X, cs.J, xs, eps, max_iter)
    lam = sol.x / jnp.sum(sol.x, axis=-1, keepdims=True)
    return lam @ jnp.asarray(cs.U), sol.obj, sol.status


def cost_to_go(problem, trees: Trees, prev: VertexSafeSet, eps: float = 1e-9,
               max_iter: int = 60):
    """J_k of every tree state by the backward recursion (7.15)-(7.16): one batched LP call
    per level. An LP the batched interior point leaves unsolved (a state on the boundary of
    a hull: no interior) is re-solved by Clarabel, status -1 in the returned statuses; if
    Clarabel fails too, QFunctionFailed. Returns (J list [T, n_k], k = 0..N, statuses)."""
    A, B = jnp.asarray(problem.A), jnp.asarray(problem.B)
    N = trees.horizon
    VN = jnp.asarray(trees.states[N])
    T, nN, n = VN.shape
    pp = padded(prev)
    sol = barycentric(pp.X, pp.J, VN.reshape(-1, n), eps, max_iter)
    J = [None] * (N + 1)
    statuses = [None] * (N + 1)
    obj, st = np.array(sol.obj), np.array(sol.status)
    for i in np.where(st != Status.SOLVED.value)[0]:      # boundary states: Clarabel
        obj[i], st[i] = clarabel_barycentric(prev.X, prev.J, VN.reshape(-1, n)[i], True), -1
    J[N], statuses[N] = obj.reshape(T, nN), st.reshape(T, nN)
    for k in range(N - 1, -1, -1):
        V, U = jnp.asarray(trees.states[k]), jnp.asarray(trees.inputs[k])
        Vn = np.asarray(trees.states[k + 1])
        o, s_ = _level(A, B, V, U, jnp.asarray(Vn), jnp.asarray(J[k + 1]), eps, max_iter)
        o, s_ = np.array(o), np.array(s_)
        for t, i in zip(*np.where(s_ != Status.SOLVED.value)):
            target = problem.A @ np.asarray(V[t, i]) + problem.B @ np.asarray(U[t, i])
            o[t, i], s_[t, i] = clarabel_barycentric(Vn[t], J[k + 1][t], target, True), -1
        J[k] = np.asarray(problem.stage_cost(V, U)) + o
        statuses[k] = s_
    return J, statuses


@partial(jax.jit, static_argnames=("eps", "max_iter"))
def _level(A, B, V, U, Vnext, Jnext, eps, max_iter):
    """The LPs (7.15) of one level over all trees, one batched call: objectives [T, n_k]."""
    T, nk, n = V.shape
    mu = jnp.mean(Vnext, axis=1, keepdims=True)                      # centred, per tree
    target = V @ A.T + U @ B.T - mu                                  # [T, nk, n]
    Vnext = Vnext - mu
    b = jnp.concatenate([target, jnp.ones((T, nk, 1), V.dtype)], axis=-1)
    Al = jnp.concatenate([jnp.swapaxes(Vnext, 1, 2),
                          jnp.ones((T, 1, Vnext.shape[1]), V.dtype)], axis=1)  # [T, n+1, K]
    c = jnp.broadcast_to(Jnext[:, None, :], (T, nk, Jnext.shape[1]))
    Al = jnp.broadcast_to(Al[:, None], (T, nk) + Al.shape[1:])
    sol = solve_std_lp(c, Al, b, eps, max_iter)
    return sol.obj, sol.status


def cost_to_go_one_by_one(problem, trees: Trees, prev: VertexSafeSet):
    """The same recursion with one Clarabel LP per state (the reference and the baseline)."""
    N = trees.horizon
    VN = np.asarray(trees.states[N])
    J = [None] * (N + 1)
    J[N] = np.array([[clarabel_barycentric(prev.X, prev.J, v, True) for v in tree]
                     for tree in VN])
    for k in range(N - 1, -1, -1):
        V, U, Vn = (np.asarray(a) for a in (trees.states[k], trees.inputs[k],
                                            trees.states[k + 1]))
        h = np.asarray(problem.stage_cost(jnp.asarray(V), jnp.asarray(U)))
        J[k] = np.array([[h[t, i] + clarabel_barycentric(Vn[t], J[k + 1][t],
                                                         problem.A @ V[t, i] + problem.B @ U[t, i],
                                                         True)
                          for i in range(V.shape[1])] for t in range(V.shape[0])])
    return J


def clarabel_barycentric(X, J, x, accept_inaccurate: bool = False) -> float:
    """min J'lambda over Lambda(x) (7.17)/(7.15) by Clarabel (tight); raises if not SOLVED
    (or SOLVED_INACCURATE, where accepted: states on a hull's boundary to ~1e-8)."""
    return clarabel_lambda(X, J, x, accept_inaccurate)[0]


def clarabel_safe_policy(cs: VertexSafeSet, x, accept_inaccurate: bool = True):
    """kappa^{j,*}(x) = U^j lambda^*(x) (7.21) at one state by Clarabel: (u [m], Q^j(x)). The
    fallback where the batched LP ends MAX_ITER (degenerate LPs, e.g. over nearly duplicated
    columns with different J, stall just above its 1e-9 tolerance); lambda is clipped at 0 and
    rescaled to sum 1 (u in conv{U_i})."""
    obj, lam = clarabel_lambda(cs.X, cs.J, x, accept_inaccurate)
    lam = np.maximum(lam, 0.0)
    return (lam / lam.sum()) @ np.asarray(cs.U, float), obj      # in conv{U_i}, as above


def clarabel_lambda(X, J, x, accept_inaccurate: bool = False):
    """`clarabel_barycentric` with the minimiser: (objective, lambda [K])."""
    X, J, x = np.asarray(X, float), np.asarray(J, float), np.asarray(x, float)
    K, n = X.shape
    Aeq = np.vstack([X.T, np.ones((1, K)), np.eye(K)])
    lo = np.concatenate([x, [1.0], np.zeros(K)])
    hi = np.concatenate([x, [1.0], np.full(K, INF)])
    res = solve_qp(np.zeros((K, K)), J, Aeq, lo, hi, backend="clarabel")
    ok = (Status.SOLVED, Status.SOLVED_INACCURATE) if accept_inaccurate else (Status.SOLVED,)
    if res.status not in ok:
        raise QFunctionFailed(f"clarabel_barycentric: {Status(res.status).name}")
    return float(res.obj), np.asarray(res.x, float)
