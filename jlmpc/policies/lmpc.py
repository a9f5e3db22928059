"""LMPC policies for linear systems (Chapter 4).

- `ConvexLMPC`: (4.19)-(4.20), terminal constraint in the convex safe set CS^{j-1} (4.8) and
  terminal cost the convex Q-function (4.14), one QP per time step;
- `MixedIntegerLMPC`: (4.16)-(4.18), terminal state one of the stored states SS^{j-1} (4.6)
  with terminal cost Q^{j-1} (4.11), solved exactly as one QP per candidate terminal state,
  then an argmin.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from jlmpc.condensed import condense
from jlmpc.costs import QuadraticCost
from jlmpc.ftocp import Layout, TerminalHull, TerminalPoint, build_ftocp
from jlmpc.memory import Memory, require_nonempty
from jlmpc.policies._facets import HostFacetLMPC
from jlmpc.policies._host import FTOCPSolution, HostFTOCP
from jlmpc.safe_sets import lower_hull_indices
from jlmpc.sets import Box, Polytope
from jlmpc.solvers import QP, Status, solve_qp
from jlmpc.systems import LinearSystem
from jlmpc.terminals import facet_form, padded_hull

ACTIVE_SET = "active-set"   # the host backend of `ConvexLMPC.host_facets`


@dataclass(frozen=True)
class ConvexLMPC:
    """pi_c^{LMPC,j}(x) = u*_{t|t} of (4.19): linear system, convex cost and constraints."""

    system: LinearSystem
    cost: QuadraticCost
    state_set: Box | Polytope
    input_set: Box | Polytope
    N: int

    def qp(self, x, terminal: TerminalHull, host: bool = False) -> tuple[QP, Layout]:
        """(4.19) from state x [n] with the given hull (pure; `jit`/`vmap` friendly; `host`:
        NumPy arrays, built without JAX, `build_ftocp`)."""
        return build_ftocp(self.system, self.cost, self.state_set, self.input_set, self.N, x,
                           terminal, host=host)

    def host(self, terminal: TerminalHull, backend: str = "clarabel",
             settings=None) -> HostFTOCP | HostFacetLMPC:
        """A CPU solver for (4.19) with this hull (default Clarabel: the QP is LP-like). The
        hull's masked (padding) points are dropped from the host QP (`unpadded`): the same
        solutions, a smaller problem; the solution's `lam` holds the unmasked points'
        multipliers, in order.

        backend "active-set": the same problem in facet form, condensed, solved by DAQP and
        polished to its exact KKT point (`HostFacetLMPC`, jlmpc/policies/_facets.py; `lam`
        empty), Clarabel on the full QP where that fails; `settings` unused."""
        if backend == ACTIVE_SET:
            return self.host_facets(terminal)
        qp, lay = self.qp(np.zeros(self.system.n), terminal, host=True)
        if isinstance(terminal, TerminalHull):
            qp, lay = unpadded(qp, lay, terminal.mask)
        return HostFTOCP(qp, lay, backend, settings)

    def host_facets(self, terminal: TerminalHull) -> HostFacetLMPC | HostFTOCP:
        """The "active-set" host of (4.19) (`host`). The hull may hold every stored point
        (NumPy, unpruned): qhull keeps the lower-envelope vertices. Degenerate hulls (qhull
        fails) get the Clarabel host of the pruned, padded hull."""
        P, V, mask = (np.asarray(a) for a in terminal)
        P, V = np.asarray(P[mask], np.float64), np.asarray(V[mask], np.float64)

        def fallback():
            keep = lower_hull_indices(P, V)
            return self.host(padded_hull(P[keep], V[keep]), "clarabel")

        from scipy.spatial import QhullError

        try:
            H_T, h_T, G, g = facet_form(P, V)
        except (QhullError, ValueError):
            return fallback()
        cd = condense(self.system, self.cost, self.state_set, self.input_set, self.N)
        return HostFacetLMPC(cd, H_T, h_T, G, g, self.system.m, fallback)

    def __call__(self, x, terminal: TerminalHull, backend: str = "osqp", settings=None):
        """Pure policy: x [n] -> (u [m], (status, x_pred, u_pred, lam, obj))."""
        qp, lay = self.qp(x, terminal)
        res = solve_qp(*qp, backend=backend, settings=settings)
        z = jnp.asarray(res.x)
        return lay.inputs(z)[0], (res.status, lay.states(z), lay.inputs(z),
                                  lay.multipliers(z), res.obj)


def unpadded(qp: QP, lay: Layout, mask) -> tuple[QP, Layout]:
    """The FTOCP (4.19) without the multipliers of masked hull points (NumPy).

    A masked point's lam_i is fixed to 0 by its row `0 <= lam_i <= 0` and its column of the
    hull rows is zero, so deleting lam_i and that row leaves every other variable's problem
    unchanged. mask [K] bool; the hull multipliers are the last K variables and their bound
    rows the last K rows (`build_ftocp`)."""
    keep = np.asarray(mask, bool)
    if keep.all():
        return qp, lay
    P, q, A, l, u = (np.asarray(a, np.float64) for a in qp)
    nz, nc, K = P.shape[0], A.shape[0], lay.K
    cols = np.concatenate([np.ones(nz - K, bool), keep])
    rows = np.concatenate([np.ones(nc - K, bool), keep])
    return (QP(P[np.ix_(cols, cols)], q[cols], A[np.ix_(rows, cols)], l[rows], u[rows]),
            lay._replace(K=int(keep.sum())))


class HostMixedInteger:
    """(4.16) on a CPU backend: one FTOCP structure, the terminal equality rows' bounds set to
    each candidate stored state in turn (one persistent, warm-started solver)."""

    def __init__(self, lmpc: MixedIntegerLMPC, points, values, backend: str = "clarabel",
                 settings=None):
        qp, lay = build_ftocp(lmpc.system, lmpc.cost, lmpc.state_set, lmpc.input_set, lmpc.N,
                              np.zeros(lmpc.system.n), TerminalPoint(np.zeros(lmpc.system.n)),
                              host=True)
        self.host = HostFTOCP(qp, lay, backend, settings)
        self.points = np.asarray(points, dtype=np.float64)
        self.values = np.asarray(values, dtype=np.float64)

    def solve(self, x0) -> FTOCPSolution:
        """The best of the candidate problems: min over i of V_i(x0) + J_i.

        The minimum is certified only if every candidate was solved or proved infeasible;
        a candidate that failed otherwise (e.g. MAX_ITER) makes the result SOLVED_INACCURATE
        (or that failure's status when no candidate was solved)."""
        lay = self.host.layout
        n = lay.n
        best, best_val, total_time, iters = None, np.inf, 0.0, 0
        failure = None
        l, u = self.host.qp.l.copy(), self.host.qp.u.copy()
        for p, v in zip(self.points, self.values):
            l[-n:] = u[-n:] = p
            sol = self.host.solve(x0, l, u)
            total_time += sol.solve_time
            iters += sol.iterations
            if sol.ok and sol.obj + v < best_val:
                best, best_val = sol, sol.obj + v
            elif not sol.ok and sol.status != int(Status.PRIMAL_INFEASIBLE):
                failure = failure if failure is not None else sol.status
        if best is None:
            status = int(Status.PRIMAL_INFEASIBLE) if failure is None else failure
            return FTOCPSolution(np.full(lay.m, np.nan), np.full((lay.N + 1, n), np.nan),
                                 np.full((lay.N, lay.m), np.nan), np.zeros(0), np.inf,
                                 status, iters, total_time)
        status = int(Status.SOLVED) if failure is None else int(Status.SOLVED_INACCURATE)
        return best._replace(obj=best_val, iterations=iters, solve_time=total_time,
                             status=status)


@dataclass(frozen=True)
class MixedIntegerLMPC:
    """pi^{LMPC,j}(x) = u*_{t|t} of (4.16): x_{t+N} in SS^{j-1}, terminal cost Q^{j-1}."""

    system: LinearSystem
    cost: QuadraticCost
    state_set: Box | Polytope
    input_set: Box | Polytope
    N: int

    def host(self, memory: Memory, goal=None, backend: str = "clarabel",
             settings=None) -> HostMixedInteger:
        """Candidates: every stored state (and x_F if `goal` is given), cost-to-go (4.10)."""
        require_nonempty(memory, "MixedIntegerLMPC.host")
        pts, vals, mask = (np.asarray(a) for a in memory.flat())
        pts, vals = pts[mask], vals[mask]
        if goal is not None:
            pts = np.vstack([pts, np.asarray(goal)[None]])
            vals = np.append(vals, 0.0)
        return HostMixedInteger(self, pts, vals, backend, settings)
