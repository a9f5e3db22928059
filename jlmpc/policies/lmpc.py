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

from jlmpc.costs import QuadraticCost
from jlmpc.ftocp import Layout, TerminalEpigraph, TerminalHull, TerminalPoint, build_ftocp
from jlmpc.memory import Memory
from jlmpc.policies._host import FTOCPSolution, HostFTOCP
from jlmpc.robust.pwa import polyhedral_terminal
from jlmpc.safe_sets import _require_nonempty, lower_hull_indices
from jlmpc.sets import Box, Polytope
from jlmpc.solvers import QP, Status, solve_qp
from jlmpc.systems import LinearSystem


def terminal_hull(memory: Memory, goal=None, prune: bool = False) -> TerminalHull:
    """The stored states and their cost-to-go as the terminal block of (4.19).

    goal [n]: the equilibrium x_F, added as a safe point of cost 0 (x_F is a feasible
      equilibrium with h(x_F, 0) = 0, Section 4.1; a closed loop that stops at
      |x - x_F| <= tol stores only states near it).
    prune: keep only the vertices of the lower convex envelope of the lifted points (x, J)
      (`lower_hull_indices`): CS^j and Q_c^j are unchanged, the QP is much smaller. Host-side,
      so the result's size depends on the data (padded with masked entries to a power of two
      so jitted builders compile a few times only); without pruning the shape is the
      memory's capacity (+1 with the goal), padded entries masked.
    """
    _require_nonempty(memory, "terminal_hull")
    pts, vals, mask = memory.flat()
    if goal is not None:
        goal = jnp.asarray(goal, pts.dtype)
        pts = jnp.concatenate([pts, goal[None]])
        vals = jnp.concatenate([vals, jnp.zeros((1,), vals.dtype)])
        mask = jnp.concatenate([mask, jnp.ones((1,), bool)])
    if not prune:
        return TerminalHull(pts, jnp.where(mask, vals, 0.0), mask)
    P, V, M = (np.asarray(a) for a in (pts, vals, mask))
    P, V = P[M], V[M]
    keep = lower_hull_indices(P, V)
    return padded_hull(P[keep], V[keep])


def terminal_epigraph(hull: TerminalHull) -> TerminalEpigraph:
    """The same terminal block in facet form (`TerminalEpigraph`): conv of the hull's points
    as H x <= h and its barycentric cost (4.14) as the max of the lower facets' planes of the
    lifted points (`jlmpc.robust.pwa`; qhull, host-side). Exactly equivalent in (4.19); the QP
    has one epigraph variable instead of K multipliers, F + p rows instead of n + 1 + K.
    Needs a full-dimensional hull (n + 1 affinely independent points)."""
    P, V, M = (np.asarray(a, dtype=float) for a in hull)
    M = M.astype(bool)
    pt = polyhedral_terminal(points=P[M], values=V[M])
    keep_h, keep_g = np.asarray(pt.h_mask), np.asarray(pt.g_mask)
    return TerminalEpigraph(jnp.asarray(np.asarray(pt.H)[keep_h]),
                            jnp.asarray(np.asarray(pt.h)[keep_h]),
                            jnp.asarray(np.asarray(pt.G)[keep_g]),
                            jnp.asarray(np.asarray(pt.g)[keep_g]))


def padded_hull(points, values, minimum: int = 16) -> TerminalHull:
    """A TerminalHull of points [k, n] and values [k], padded with masked entries to a power
    of two (at least `minimum`) so that jitted builders compile a few times only."""
    P, V = np.asarray(points), np.asarray(values)
    k = P.shape[0]
    K = max(minimum, 1 << int(np.ceil(np.log2(max(1, k)))))
    pts = np.zeros((K, P.shape[1]), P.dtype)
    vals = np.zeros((K,), V.dtype)
    pts[:k], vals[:k] = P, V
    return TerminalHull(jnp.asarray(pts), jnp.asarray(vals), jnp.asarray(np.arange(K) < k))


@dataclass(frozen=True)
class ConvexLMPC:
    """pi_c^{LMPC,j}(x) = u*_{t|t} of (4.19): linear system, convex cost and constraints."""

    system: LinearSystem
    cost: QuadraticCost
    state_set: Box | Polytope
    input_set: Box | Polytope
    N: int

    def qp(self, x, terminal: TerminalHull) -> tuple[QP, Layout]:
        """(4.19) from state x [n] with the given hull (pure; `jit`/`vmap` friendly)."""
        return build_ftocp(self.system, self.cost, self.state_set, self.input_set, self.N, x,
                           terminal)

    def host(self, terminal: TerminalHull, backend: str = "clarabel",
             settings=None) -> HostFTOCP:
        """A CPU solver for (4.19) with this hull (default Clarabel: the QP is LP-like)."""
        qp, lay = self.qp(jnp.zeros(self.system.n), terminal)
        return HostFTOCP(qp, lay, backend, settings)

    def __call__(self, x, terminal: TerminalHull, backend: str = "osqp", settings=None):
        """Pure policy: x [n] -> (u [m], (status, x_pred, u_pred, lam, obj))."""
        qp, lay = self.qp(x, terminal)
        res = solve_qp(*qp, backend=backend, settings=settings)
        z = jnp.asarray(res.x)
        return lay.inputs(z)[0], (res.status, lay.states(z), lay.inputs(z),
                                  lay.multipliers(z), res.obj)


class HostMixedInteger:
    """(4.16) on a CPU backend: one FTOCP structure, the terminal equality rows' bounds set to
    each candidate stored state in turn (one persistent, warm-started solver)."""

    def __init__(self, lmpc: MixedIntegerLMPC, points, values, backend: str = "clarabel",
                 settings=None):
        qp, lay = build_ftocp(lmpc.system, lmpc.cost, lmpc.state_set, lmpc.input_set, lmpc.N,
                              jnp.zeros(lmpc.system.n), TerminalPoint(jnp.zeros(lmpc.system.n)))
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
        _require_nonempty(memory, "MixedIntegerLMPC.host")
        pts, vals, mask = (np.asarray(a) for a in memory.flat())
        pts, vals = pts[mask], vals[mask]
        if goal is not None:
            pts = np.vstack([pts, np.asarray(goal)[None]])
            vals = np.append(vals, 0.0)
        return HostMixedInteger(self, pts, vals, backend, settings)
