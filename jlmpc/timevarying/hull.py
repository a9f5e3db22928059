"""The relaxed FTOCP (5.15) as an `jlmpc.nlp.OCP`, solved by the toolkit's one SQP.

    min_{U, lam >= 0}  J' lam    s.t.  x_{k+1} = f(x_k, u_k),  u_k in U,  x_k in X (k = 1..N-1),
                                       x_N = P' lam,  1' lam = 1,  x_0 = x(t)

(the stage costs of (5.15) are the constant N here: every predicted state is outside the goal
once the N arrival problems of `reach.py` are infeasible, see `policies.relaxed_step`).
The multipliers are the OCP's `num_extra = K` extra variables w, with `terminal_eq`
[x_N - P'w, 1'w - 1], `terminal_cost` J'w and `w_lb = 0`. The box of X bounds x_1..x_N (for a
box X, x_N in the hull of stored states is in X anyway); a nonlinear `ineq` of X bounds
x_1..x_{N-1} only (`OCP(state_ineq_at_N=False)`), as (5.15) writes it.

K changes from step to step (the safe set shifts and is pruned), so the points are padded to a
bucket size (a power of two >= 8) with masked entries (w_ub = 0): one compiled OCP per bucket,
not per K. The warm start is the shifted previous solution: its inputs, the states they roll
out from x(t) (the shifted previous states, x_N extended by f), and uniform multipliers.
"""

from __future__ import annotations

from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.nlp import OCP, Guess, SQPResult, SQPSettings, make_bounds, solve_ocp
from jlmpc.timevarying.problem import MinTimeProblem, open_loop


@partial(jax.jit, static_argnums=0)
def _rollout(f, x0, u):
    return open_loop(f, x0, u)


def bucket(K: int) -> int:
    """Padded number of multipliers for K points: the next power of two, at least 8."""
    return max(8, 1 << int(np.ceil(np.log2(max(K, 1)))))


@lru_cache(maxsize=32)
def hull_ocp(problem: MinTimeProblem, N: int, K: int) -> OCP:
    """(5.15) with K multipliers (parameters p = dict(pts [K, n], J [K]))."""
    def dynamics(x, u, p):
        return problem.f(x, u)

    def terminal_eq(xN, w, p):
        return jnp.concatenate([xN - p["pts"].T @ w, jnp.atleast_1d(jnp.sum(w) - 1.0)])

    def terminal_cost(xN, w, p):
        return p["J"] @ w

    state_ineq = None
    if problem.ineq is not None:
        def state_ineq(x, p):                # X = {ineq(x) >= 0}; the OCP wants h <= 0
            return -jnp.atleast_1d(problem.ineq(x))

    return OCP(n=problem.n, m=problem.m, N=N, dynamics=dynamics, terminal_cost=terminal_cost,
               terminal_eq=terminal_eq, state_ineq=state_ineq, state_ineq_at_N=False,
               num_extra=K)


def solve_hull(problem: MinTimeProblem, N: int, x0, points, values, u_guess,
               settings: SQPSettings | None = None) -> SQPResult:
    """The relaxed FTOCP (5.15) from x0 [n] with terminal data points [K, n] and values [K]
    (the convex safe set (5.7)/(5.22) and Qbar (5.11)/(5.24)); warm start u_guess [N, m].

    Returns the `SQPResult` with w cut back to the K real multipliers; `objective` is J'lam
    (add N for the stage costs). Only `NLPStatus.CONVERGED` may be used."""
    pts = np.asarray(points, np.float64)
    vals = np.asarray(values, np.float64)
    K = pts.shape[0]
    Kp = bucket(K)
    ocp = hull_ocp(problem, N, Kp)
    P = np.zeros((Kp, problem.n))
    J = np.zeros(Kp)
    P[:K], J[:K] = pts, vals
    w_ub = np.where(np.arange(Kp) < K, np.inf, 0.0)
    bounds = make_bounds(ocp, x_lb=problem.x_lo, x_ub=problem.x_hi, u_lb=problem.u_lo,
                         u_ub=problem.u_hi, w_lb=np.zeros(Kp), w_ub=w_ub)
    x0 = np.asarray(x0, np.float64)
    u0 = np.clip(np.asarray(u_guess, np.float64), problem.u_lo, problem.u_hi)
    xg = np.asarray(_rollout(problem.f, jnp.asarray(x0), jnp.asarray(u0)))
    wg = np.where(np.arange(Kp) < K, 1.0 / K, 0.0)
    res = solve_ocp(ocp, x0, {"pts": jnp.asarray(P), "J": jnp.asarray(J)}, bounds,
                    Guess(xg, u0, wg), settings)
    return res._replace(w=res.w[:K])
