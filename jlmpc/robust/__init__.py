"""Robust LMPC for uncertain linear systems (Chapter 6, docs/ROBUST.md).

lmpc.py          the robust LMPC (6.12) as one LP on a disturbance-vertex scenario tree;
                 policy (6.14), domain (6.15), exploration (6.16)
pwa.py           the 1-norm distance |x|_O as exact max-affine pieces (Section 6.1)
sample_based.py  Section 6.5: realised cost-to-go (6.21), hyperplanes (6.22), CS~ and Q~
iteration.py     one learning iteration (closed loops, then CS~^j, Q~^j) and the learning
                 loop `learn_robust`; a linear first controller (iteration 0)
host_loops.py    the closed loops one LP at a time (Clarabel) over CPU processes
_processes.py    worker processes that die with their parent (SIGKILL, SIGTERM)
sensitivity.py   d(iteration cost)/d(disturbance bound), d/d(x0) of the closed loops through
                 the JAX interior point's implicit adjoint; valid mask; finite differences
parking.py       Section 6.6.5: the parking problem, DP, the sample-based LMPC
The terminal blocks (CS~, Q~ in facet form) are in `jlmpc.terminals`; the example (6.26) in
`jlmpc.examples`.
"""

from jlmpc.robust.batched_loops import BatchedStats as BatchedStats
from jlmpc.robust.batched_loops import batched_closed_loops as batched_closed_loops
from jlmpc.robust.host_loops import HostLoops as HostLoops
from jlmpc.robust.host_loops import default_solver as default_solver
from jlmpc.robust.host_loops import disturbance_weights as disturbance_weights
from jlmpc.robust.host_loops import host_closed_loops as host_closed_loops
from jlmpc.robust.iteration import EXECUTORS as EXECUTORS
from jlmpc.robust.iteration import RobustIterationResult as RobustIterationResult
from jlmpc.robust.iteration import RobustLearning as RobustLearning
from jlmpc.robust.iteration import RobustProblem as RobustProblem
from jlmpc.robust.iteration import RobustRecord as RobustRecord
from jlmpc.robust.iteration import closed_loop_runner as closed_loop_runner
from jlmpc.robust.iteration import closed_loops as closed_loops
from jlmpc.robust.iteration import learn_robust as learn_robust
from jlmpc.robust.iteration import linear_iteration as linear_iteration
from jlmpc.robust.iteration import next_terminal as next_terminal
from jlmpc.robust.iteration import realised_costs as realised_costs
from jlmpc.robust.iteration import reduced_terminal as reduced_terminal
from jlmpc.robust.iteration import resolve_executor as resolve_executor
from jlmpc.robust.iteration import robust_linear_gain as robust_linear_gain
from jlmpc.robust.iteration import robust_problem as robust_problem
from jlmpc.robust.iteration import run_robust_iteration as run_robust_iteration
from jlmpc.robust.lmpc import RobustInfo as RobustInfo
from jlmpc.robust.lmpc import RobustLMPC as RobustLMPC
from jlmpc.robust.pwa import distance_1norm_pieces as distance_1norm_pieces
from jlmpc.robust.reduction import ReducedLifted as ReducedLifted
from jlmpc.robust.reduction import reduce_lifted as reduce_lifted
from jlmpc.robust.sample_based import Hyperplanes as Hyperplanes
from jlmpc.robust.sample_based import RolloutData as RolloutData
from jlmpc.robust.sample_based import convex_safe_set_q as convex_safe_set_q
from jlmpc.robust.sample_based import fit_hyperplanes as fit_hyperplanes
from jlmpc.robust.sample_based import realised_cost_to_go as realised_cost_to_go
from jlmpc.robust.sample_based import sample_based_sets as sample_based_sets
from jlmpc.robust.sensitivity import BoundLP as BoundLP
from jlmpc.robust.sensitivity import FiniteDifferences as FiniteDifferences
from jlmpc.robust.sensitivity import LoopInfo as LoopInfo
from jlmpc.robust.sensitivity import LoopModel as LoopModel
from jlmpc.robust.sensitivity import Sensitivity as Sensitivity
from jlmpc.robust.sensitivity import closed_loop_costs as closed_loop_costs
from jlmpc.robust.sensitivity import finite_differences as finite_differences
from jlmpc.robust.sensitivity import loop_cost as loop_cost
from jlmpc.robust.sensitivity import loop_model as loop_model
from jlmpc.robust.sensitivity import sensitivity as sensitivity

__all__ = [
    "BatchedStats", "EXECUTORS", "batched_closed_loops", "resolve_executor",
    "BoundLP", "FiniteDifferences", "HostLoops", "Hyperplanes", "LoopInfo", "LoopModel",
    "ReducedLifted", "RobustInfo", "RobustIterationResult", "RobustLMPC", "RobustLearning",
    "RobustProblem", "RobustRecord", "RolloutData", "Sensitivity", "closed_loop_costs",
    "closed_loop_runner", "closed_loops", "convex_safe_set_q", "default_solver",
    "distance_1norm_pieces", "disturbance_weights", "finite_differences", "fit_hyperplanes",
    "host_closed_loops", "learn_robust", "linear_iteration", "loop_cost", "loop_model",
    "next_terminal", "realised_cost_to_go", "realised_costs", "reduce_lifted",
    "reduced_terminal", "robust_linear_gain", "robust_problem", "run_robust_iteration",
    "sample_based_sets", "sensitivity"
]
