"""Predictive policies: MPC (3.2), the convex and mixed-integer LMPC (4.16), (4.19), and the
local LMPC for nonlinear systems (4.21)-(4.23). The terminal blocks they use are built by
`jlmpc.terminals`."""

from jlmpc.policies._host import FTOCPSolution as FTOCPSolution
from jlmpc.policies._host import HostFTOCP as HostFTOCP
from jlmpc.policies.lmpc import ConvexLMPC as ConvexLMPC
from jlmpc.policies.lmpc import HostMixedInteger as HostMixedInteger
from jlmpc.policies.lmpc import MixedIntegerLMPC as MixedIntegerLMPC
from jlmpc.policies.mpc import MPC as MPC

__all__ = ["MPC", "ConvexLMPC", "FTOCPSolution", "HostFTOCP", "HostMixedInteger",
           "MixedIntegerLMPC"]
