"""Predictive policies: MPC (3.2) and LMPC (4.16), (4.19)."""

from jlmpc.policies._host import FTOCPSolution, HostFTOCP
from jlmpc.policies.lmpc import (
                                 ConvexLMPC,
                                 HostMixedInteger,
                                 MixedIntegerLMPC,
                                 padded_hull,
                                 terminal_epigraph,
                                 terminal_hull,
)
from jlmpc.policies.mpc import MPC

__all__ = ["MPC", "ConvexLMPC", "FTOCPSolution", "HostFTOCP", "HostMixedInteger",
           "MixedIntegerLMPC", "padded_hull", "terminal_epigraph", "terminal_hull"]
