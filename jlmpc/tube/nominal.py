"""The nominal (certainty equivalent) data of Section 8.2: stored nominal trajectories
(8.10), their convex safe set CS^j (8.12) and barycentric Q-function Q^j (8.13).

The nominal system is Chapter 4's deterministic problem on the tightened sets (8.6), so the
stored data, CS^j and Q^j are Chapter 4's (`jlmpc.memory`, `jlmpc.terminals`): this module
only adds what differs, Assumption 16's check of a nominal trajectory (its first state need
not be x_S: x_S - xbar_0 in E) and the first nominal trajectory.
"""

from __future__ import annotations

import numpy as np

from jlmpc.examples import clqr_first_trajectory
from jlmpc.learning import LinearProblem, Trajectory, check_trajectory
from jlmpc.memory import Memory
from jlmpc.terminals import TerminalEpigraph, TerminalHull, terminal_epigraph, terminal_hull
from jlmpc.tube.tightening import TubeSets

__all__ = ["check_nominal_trajectory", "first_nominal_trajectory", "nominal_problem",
           "nominal_terminal"]


def nominal_problem(problem: LinearProblem, sets: TubeSets) -> LinearProblem:
    """The certainty equivalent problem: the same system and cost on X_bar, U_bar (8.6)."""
    return LinearProblem(problem.system, problem.cost, sets.X_bar, sets.U_bar)


def check_nominal_trajectory(problem: LinearProblem, sets: TubeSets, traj: Trajectory, x_start,
                             goal_tol: float, name: str = "first_trajectory",
                             tol: float = 1e-7) -> None:
    """Assumption 16 (with (8.8)'s initial condition): x_S - xbar_0 in E, xbar+ = A xbar +
    B ubar, xbar in X_bar, ubar in U_bar (the tightened sets (8.6)), and the goal reached
    (|xbar_L - x_F|^2 <= goal_tol). Raises ValueError naming `name` and the first violation;
    pure NumPy, before any solve."""
    x = np.asarray(traj.x, dtype=float)
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] != problem.system.n:
        raise ValueError(f"argument {name!r}: states must have shape (L, {problem.system.n}), "
                         f"got {x.shape}")
    e0 = np.asarray(x_start, dtype=float) - x[0]
    if not bool(sets.E.contains(e0, tol)):
        raise ValueError(f"argument {name!r}: x_S - xbar_0 = {e0} is outside E (8.8); the "
                         f"nominal trajectory must start within the tube of x_S")
    try:
        check_trajectory(nominal_problem(problem, sets), traj, x[0], goal_tol, name, tol)
    except ValueError as err:
        raise ValueError(f"{err} (the tightened sets X_bar = X - E, U_bar = U - (-K E) of "
                         f"(8.6))") from None


def first_nominal_trajectory(problem: LinearProblem, sets: TubeSets, x_start, N: int = 10,
                             q_scale: float = 0.01, goal_tol: float = 1e-8) -> Trajectory:
    """Iteration 0 (Assumption 16): Section 4.6.1's first-trajectory MPC (terminal constraint
    x_N = 0, state weight q_scale Q) on the nominal system with the tightened sets, from
    xbar_0 = x_S (so x_S must lie in X_bar). Deliberately suboptimal."""
    return clqr_first_trajectory(nominal_problem(problem, sets), np.asarray(x_start, float), N,
                                 q_scale, goal_tol)


def nominal_terminal(memory: Memory, goal, facets: bool = False
                     ) -> TerminalHull | TerminalEpigraph:
    """CS^j (8.12) with Q^j (8.13) as the terminal block of (8.14)-(8.15): the stored nominal
    states and their cost-to-go (with the goal as a safe point of cost 0), pruned to the lower
    convex envelope (`terminal_hull(prune=True)`: CS^j and Q^j unchanged). facets=True: the
    same block in facet form (`terminal_epigraph`), for the batched JAX closed loops."""
    hull = terminal_hull(memory, goal=goal, prune=True)
    return terminal_epigraph(hull) if facets else hull
