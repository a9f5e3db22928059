"""Chapter 5: time-varying LMPC for minimum-time problems (docs/TIME_VARYING.md).

goal.py        point goal x_F (5.3) or goal set X_F (Remark 7); indicator stage cost (5.8)
safe_set.py    shift delta (5.6), SS_t (5.5)/(5.21), Q (5.9)/(5.23), CS (5.7)/(5.22), Qbar
               (5.11)/(5.24)
problem.py     MinTimeProblem (5.1)-(5.3), open-loop simulation, Assumption 3 check
lm.py          batched box-constrained Levenberg-Marquardt (vmap-able): feasibility problems
reach.py       terminal-point and arrival feasibility problems, one vmapped batch
hull.py        the relaxed FTOCP (5.15) as a jlmpc.nlp OCP, solved by jlmpc.nlp.solve_ocp
policies.py    MI TV-LMPC (5.12)-(5.14), relaxed TV-LMPC (5.15)-(5.17), learning loop
assumptions.py sampling check of Assumption 6 (App. 5.7.2), check of Assumption 4 (5.7.1)
The example problems of Section 5.6 are in `jlmpc.examples`.
"""

from jlmpc.timevarying.assumptions import Assumption4Result as Assumption4Result
from jlmpc.timevarying.assumptions import Assumption6Result as Assumption6Result
from jlmpc.timevarying.assumptions import (
    check_assumption4_double_integrator as check_assumption4_double_integrator,
)
from jlmpc.timevarying.assumptions import sample_assumption6 as sample_assumption6
from jlmpc.timevarying.goal import Goal as Goal
from jlmpc.timevarying.goal import box_goal as box_goal
from jlmpc.timevarying.goal import goal_residual as goal_residual
from jlmpc.timevarying.goal import goal_vertices as goal_vertices
from jlmpc.timevarying.goal import in_goal as in_goal
from jlmpc.timevarying.goal import indicator_cost as indicator_cost
from jlmpc.timevarying.goal import point_goal as point_goal
from jlmpc.timevarying.hull import hull_ocp as hull_ocp
from jlmpc.timevarying.hull import solve_hull as solve_hull
from jlmpc.timevarying.memory_helpers import memory_from as memory_from
from jlmpc.timevarying.policies import TVLMPC as TVLMPC
from jlmpc.timevarying.policies import LearnResult as LearnResult
from jlmpc.timevarying.policies import Plan as Plan
from jlmpc.timevarying.policies import TVIterationResult as TVIterationResult
from jlmpc.timevarying.policies import learn_tv as learn_tv
from jlmpc.timevarying.policies import mixed_integer_step as mixed_integer_step
from jlmpc.timevarying.policies import relaxed_step as relaxed_step
from jlmpc.timevarying.policies import run_tv_iteration as run_tv_iteration
from jlmpc.timevarying.problem import MinTimeProblem as MinTimeProblem
from jlmpc.timevarying.problem import open_loop as open_loop
from jlmpc.timevarying.problem import trajectory_violation as trajectory_violation
from jlmpc.timevarying.reach import ReachResult as ReachResult
from jlmpc.timevarying.reach import solve_reach as solve_reach
from jlmpc.timevarying.safe_set import TVConvexQ as TVConvexQ
from jlmpc.timevarying.safe_set import TVSafeSet as TVSafeSet
from jlmpc.timevarying.safe_set import best_time as best_time
from jlmpc.timevarying.safe_set import compact as compact
from jlmpc.timevarying.safe_set import segment_inputs as segment_inputs
from jlmpc.timevarying.safe_set import shift_delta as shift_delta
from jlmpc.timevarying.safe_set import tv_convex_q as tv_convex_q
from jlmpc.timevarying.safe_set import tv_safe_set as tv_safe_set
from jlmpc.timevarying.safe_set import tv_sampled_q as tv_sampled_q

__all__ = [
    "Assumption4Result", "Assumption6Result", "Goal", "LearnResult", "MinTimeProblem", "Plan",
    "ReachResult", "TVConvexQ", "TVIterationResult", "TVLMPC", "TVSafeSet", "best_time",
    "box_goal", "check_assumption4_double_integrator", "compact", "goal_residual", "goal_vertices",
    "hull_ocp", "in_goal", "indicator_cost", "learn_tv", "memory_from", "mixed_integer_step",
    "open_loop", "point_goal", "relaxed_step", "run_tv_iteration", "sample_assumption6",
    "segment_inputs", "shift_delta", "solve_hull", "solve_reach", "trajectory_violation",
    "tv_convex_q", "tv_safe_set", "tv_sampled_q",
]
