"""The robustified infinite-horizon problem (8.8)/(8.19), independently of the LMPC: a
horizon-N QP on the nominal system with the tightened sets (8.6), the initial nominal state
free with x_S - xbar_0 in E, and the unconstrained LQR cost-to-go xbar_N' P xbar_N (DARE) as
terminal cost (exact when the constraints are inactive after step N, as `ch4-clqr`'s
`examples.clqr_optimum`); checked by 2N and by the terminal constraint xbar_N = 0 (an upper
bound). Solved by Clarabel."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jlmpc.examples import dare_tail_optimum
from jlmpc.learning import LinearProblem
from jlmpc.polytopes import as_h
from jlmpc.solvers import INF
from jlmpc.tube.tightening import TubeSets

__all__ = ["robust_optimum"]


def _free_start(qp, n, sets: TubeSets, x_start):
    """The MPC QP with its x_0 = x rows replaced by xbar_0 in X_bar and x_S - xbar_0 in E."""
    P, q, A, l, u = (np.asarray(a, dtype=np.float64) for a in qp)
    HX, hX = as_h(sets.X_bar)
    HE, hE = as_h(sets.E)
    nz = P.shape[0]
    rows = np.zeros((HX.shape[0] + HE.shape[0], nz))
    rows[: HX.shape[0], :n] = HX
    rows[HX.shape[0]:, :n] = HE
    lo = np.concatenate([np.full(hX.shape, -INF), HE @ np.asarray(x_start, float) - hE])
    hi = np.concatenate([hX, np.full(hE.shape, INF)])
    return P, q, np.vstack([A[n:], rows]), np.concatenate([l[n:], lo]), \
        np.concatenate([u[n:], hi])


def robust_optimum(problem: LinearProblem, sets: TubeSets, x_start, N: int = 100) -> dict:
    """J*_{0->inf}(x_S) of (8.19). Returns {"dare_terminal", "dare_terminal_2N",
    "zero_terminal"} values and the optimal nominal states "x" [N+1, n], inputs "u" [N, m]
    of the first."""
    if np.any(np.asarray(problem.cost.x_ref) != 0) or np.any(np.asarray(problem.cost.u_ref)
                                                             != 0):
        raise ValueError("robust_optimum: the DARE tail needs the goal at the origin "
                         "(cost.x_ref = 0, cost.u_ref = 0)")
    n = problem.system.n

    def qp_of(mpc):
        # the MPC's state rows act on x_1..x_{N-1} only; xbar_N is unconstrained but the DARE
        # tail is exact only if the optimal tail stays in X_bar, U_bar (the 2N and x_N = 0 solves)
        qp, lay = mpc.qp(jnp.zeros(n))
        return _free_start(qp, n, sets, x_start), lay

    return dare_tail_optimum(problem.system, problem.cost, sets.X_bar, sets.U_bar, N, qp_of,
                             "robust_optimum")
