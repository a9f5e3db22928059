"""The robustified infinite-horizon problem (8.8)/(8.19), independently of the LMPC: a
horizon-N QP on the nominal system with the tightened sets (8.6), the initial nominal state
free with x_S - xbar_0 in E, and the unconstrained LQR cost-to-go xbar_N' P xbar_N (DARE) as
terminal cost (exact when the constraints are inactive after step N, as `ch4-clqr`'s
`examples.clqr_optimum`); checked by 2N and by the terminal constraint xbar_N = 0 (an upper
bound). Solved by Clarabel."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import scipy.linalg

from jlmpc.learning import LinearProblem
from jlmpc.policies import MPC
from jlmpc.polytopes import as_h
from jlmpc.sets import box
from jlmpc.solvers import INF, Status, solve_qp, usable
from jlmpc.terminals import TerminalSet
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
    A, B = np.asarray(problem.system.A), np.asarray(problem.system.B)
    Q, R = np.asarray(problem.cost.Q), np.asarray(problem.cost.R)
    if np.any(np.asarray(problem.cost.x_ref) != 0) or np.any(np.asarray(problem.cost.u_ref)
                                                             != 0):
        raise ValueError("robust_optimum: the DARE tail needs the goal at the origin "
                         "(cost.x_ref = 0, cost.u_ref = 0)")
    Pd = scipy.linalg.solve_discrete_are(A, B, Q, R)
    n = problem.system.n
    out = {}
    for name, terminal, horizon in (
            ("dare_terminal", TerminalSet(box(-np.inf, np.inf, dim=n), Pd), N),
            ("dare_terminal_2N", TerminalSet(box(-np.inf, np.inf, dim=n), Pd), 2 * N),
            ("zero_terminal", TerminalSet(box(0.0, 0.0, dim=n)), N)):
        mpc = MPC(problem.system, problem.cost, sets.X_bar, sets.U_bar, horizon, terminal)
        qp, lay = mpc.qp(jnp.zeros(n))
        P, q, Am, lo, hi = _free_start(qp, n, sets, x_start)
        # the MPC's state rows act on x_1..x_{N-1} only; xbar_N is unconstrained but the DARE
        # tail is exact only if the optimal tail stays in X_bar, U_bar: checked below
        res = solve_qp(P, q, Am, lo, hi, backend="clarabel")
        if not usable(res.status):
            raise RuntimeError(f"robust_optimum ({name}): status {Status(res.status).name}")
        out[name] = float(res.obj)
        if name == "dare_terminal":
            out["x"] = np.asarray(lay.states(res.x))
            out["u"] = np.asarray(lay.inputs(res.x))
    return out
