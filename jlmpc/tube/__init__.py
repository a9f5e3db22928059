"""Certainty equivalent (tube) LMPC, Chapter 8 (docs/TUBE.md).

tightening.py  error dynamics (8.3)-(8.5) with the LQR gain, the robust positive invariant E
               (Assumption 15, Chapter 2's mRPI), the tightened X - E, U - (-K E) (8.6)
nominal.py     the nominal data: Assumption 16's check, the first nominal trajectory, CS^j
               (8.12) and Q^j (8.13) as Chapter 4's terminal blocks
lmpc.py        the robust LMPC (8.14)-(8.15) as one QP structure; the feedback (8.16)
optimum.py     the optimum of (8.8)/(8.19) by a long-horizon QP with the DARE tail
loop.py        Algorithm 2 in closed loop (host, Clarabel; batched, JAX interior point) and
               the learning loop `learn_tube`
"""

from jlmpc.tube.lmpc import TubeBounds as TubeBounds
from jlmpc.tube.lmpc import TubeLayout as TubeLayout
from jlmpc.tube.lmpc import TubeLMPC as TubeLMPC
from jlmpc.tube.lmpc import feedback as feedback
from jlmpc.tube.lmpc import tube_bounds as tube_bounds
from jlmpc.tube.loop import BatchedTubeLoops as BatchedTubeLoops
from jlmpc.tube.loop import HostTube as HostTube
from jlmpc.tube.loop import TubeLearning as TubeLearning
from jlmpc.tube.loop import TubeLoop as TubeLoop
from jlmpc.tube.loop import batched_tube_loop as batched_tube_loop
from jlmpc.tube.loop import host_tube_loop as host_tube_loop
from jlmpc.tube.loop import learn_tube as learn_tube
from jlmpc.tube.nominal import check_nominal_trajectory as check_nominal_trajectory
from jlmpc.tube.nominal import first_nominal_trajectory as first_nominal_trajectory
from jlmpc.tube.nominal import nominal_problem as nominal_problem
from jlmpc.tube.nominal import nominal_terminal as nominal_terminal
from jlmpc.tube.optimum import robust_optimum as robust_optimum
from jlmpc.tube.tightening import TubeSets as TubeSets
from jlmpc.tube.tightening import check_disturbance_set as check_disturbance_set
from jlmpc.tube.tightening import rpi_margin as rpi_margin
from jlmpc.tube.tightening import tube_sets as tube_sets

__all__ = [
    "BatchedTubeLoops",
    "HostTube",
    "TubeBounds",
    "TubeLMPC",
    "TubeLayout",
    "TubeLearning",
    "TubeLoop",
    "TubeSets",
    "batched_tube_loop",
    "check_disturbance_set",
    "check_nominal_trajectory",
    "feedback",
    "first_nominal_trajectory",
    "host_tube_loop",
    "learn_tube",
    "nominal_problem",
    "nominal_terminal",
    "robust_optimum",
    "rpi_margin",
    "tube_bounds",
    "tube_sets",
]
