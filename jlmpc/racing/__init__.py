"""Racing LMPC (Chapter 9): local convex safe set and Q-function in s (9.5)-(9.7), system
identification (9.12)-(9.14), the affine time-varying model (9.15)-(9.17), the local LMPC
QP (9.8)-(9.11) and the racing loop (Section 9.4). See docs/RACING.md."""

from jlmpc.racing.atv import ATVModel, atv_model
from jlmpc.racing.config import RacingConfig
from jlmpc.racing.lmpc import RACING_OSQP, LocalLMPC, QPLayout, StepData, StepSolution, qp_layout
from jlmpc.racing.loop import RaceResult, race
from jlmpc.racing.safe_set import LocalConvexSafeSet, local_convex_safe_set
from jlmpc.racing.sysid import (
                                epanechnikov,
                                kinematics,
                                kinematics_jacobian,
                                local_linear_regression,
                                velocity_models,
)

__all__ = [
    "ATVModel", "LocalConvexSafeSet", "LocalLMPC", "QPLayout", "RACING_OSQP", "StepSolution", "RaceResult", "RacingConfig",
    "StepData", "atv_model", "epanechnikov", "kinematics", "kinematics_jacobian",
    "local_convex_safe_set", "local_linear_regression", "qp_layout", "race", "velocity_models",
]
