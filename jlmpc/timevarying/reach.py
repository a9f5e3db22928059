"""Batched terminal-point and arrival problems: the exact pieces of the minimum-time FTOCP.

With the indicator stage cost the FTOCP's cost is a constant once the terminal state and the
arrival step are fixed, so each candidate is a *feasibility* problem:

* terminal point (5.12): x_{t+N|t} = x_k^i for a stored state of SS_{t+N} (cost N + J_k^i);
* arrival at step a (the indicator handled exactly): x_{t+a|t} in the goal, a = 1..N
  (cost a, the number of predicted states outside the goal; the goal is invariant under
  the rest input, so the remaining states stay there at no cost).

Each is solved by single shooting over the inputs with the box-constrained LM (`lm.py`),
state constraints (5.2) on x_{t+1..t+a-1} as hinge residuals; all problems of one step are
one `vmap`ped, jitted call. A candidate is feasible when its evaluated terminal error is
<= `tol` (max-norm) and its state-constraint violation <= `tol`: a certificate.

Statuses are the toolkit's `jlmpc.nlp.NLPStatus` (the same codes as the SQP's):
CONVERGED (feasible, the certificate above), INFEASIBLE (not feasible and the LM stopped at a
stationary point of the squared violation: projected gradient |J'r|_inf <= 1e-10 (1 + |r|);
locally infeasible, as the SQP's INFEASIBLE, not a proof), MAX_ITER (neither, after the fixed
`iters` LM iterations). Only CONVERGED candidates are used by the policies.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jlmpc.nlp.status import NLPStatus
from jlmpc.timevarying.lm import box_lm
from jlmpc.timevarying.problem import MinTimeProblem, open_loop, state_violation


class ReachResult(NamedTuple):
    u: jax.Array            # [B, N, m]
    terminal_error: jax.Array  # [B] max-norm distance of x_{t+a|t} to its target box
    violation: jax.Array    # [B] largest state-constraint violation on x_{t+1..t+a-1}
    feasible: jax.Array     # [B] bool (status == NLPStatus.CONVERGED)
    status: jax.Array       # [B] int32 NLPStatus codes: CONVERGED, INFEASIBLE, MAX_ITER


def residual(p, x0, lo, hi, arrival, problem: MinTimeProblem, N: int):
    u = p.reshape(N, problem.m)
    xs = open_loop(problem.f, x0, u)
    xa = xs[arrival]
    r_term = xa - jnp.clip(xa, lo, hi)
    k = jnp.arange(N + 1)
    before = (k >= 1) & (k < jnp.asarray(arrival).astype(int))
    viol = jax.vmap(lambda x: state_violation(problem, x))(xs)
    r_path = jnp.where(before[:, None], viol, 0.0).reshape(-1)
    return jnp.concatenate([r_term, r_path])


@partial(jax.jit, static_argnames=("problem", "N", "iters"))
def solve_reach(problem: MinTimeProblem, N: int, x0, lo, hi, arrival, u_guess,
                iters: int = 60, tol: float = 1e-8) -> ReachResult:
    """B problems: reach the box [lo_b, hi_b] (a point when lo_b = hi_b) at step arrival_b
    (1..N) from x0 [n], inputs in U, states in X on the way. lo, hi [B, n]; arrival [B];
    u_guess [N, m] (shared warm start, e.g. the shifted previous solution) or [B, N, m]."""
    u_lo, u_hi, _, _ = problem.arrays(x0.dtype)
    B = lo.shape[0]
    p_lo = jnp.tile(u_lo, N)
    p_hi = jnp.tile(u_hi, N)
    g = jnp.broadcast_to(u_guess, (B, N, problem.m)).reshape(B, -1)

    def one(p0, lo_b, hi_b, a_b):
        p, r = box_lm(residual, p0, p_lo, p_hi, (x0, lo_b, hi_b, a_b, problem, N), iters)
        n = problem.n
        term = jnp.max(jnp.abs(r[:n]))
        viol = jnp.max(r[n:], initial=0.0)
        grad = jax.jacfwd(residual)(p, x0, lo_b, hi_b, a_b, problem, N).T @ r
        eps = 1e-12 * (1.0 + jnp.abs(p))
        out = ((p <= p_lo + eps) & (grad > 0)) | ((p >= p_hi - eps) & (grad < 0))
        pgrad = jnp.max(jnp.abs(jnp.where(out, 0.0, grad)))
        stationary = pgrad <= 1e-10 * (1.0 + jnp.linalg.norm(r))
        return p.reshape(N, problem.m), term, viol, stationary

    u, term, viol, stationary = jax.vmap(one)(g, lo, hi, arrival)
    feas = (term <= tol) & (viol <= tol)
    status = jnp.where(feas, int(NLPStatus.CONVERGED),
                       jnp.where(stationary, int(NLPStatus.INFEASIBLE),
                                 int(NLPStatus.MAX_ITER))).astype(jnp.int32)
    return ReachResult(u, term, viol, feas, status)
