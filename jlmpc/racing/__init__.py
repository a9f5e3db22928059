"""Racing LMPC (Chapter 9): local convex safe set and Q-function in s (9.5)-(9.7), system
identification (9.12)-(9.14) and, beside it, a dynamic bicycle model identified by gradient
descent (identify.py, prediction.py), the affine time-varying model (9.15)-(9.17), the local
LMPC QP (9.8)-(9.11) through the solver layer, the racing loop (Section 9.4) and its data-based
laps (the local data-based policy (10.11)-(10.12), Section 10.4.2). See docs/RACING.md and
docs/DATABASED.md.
"""

from jlmpc.racing.atv import ATVModel as ATVModel
from jlmpc.racing.atv import atv_model as atv_model
from jlmpc.racing.atv import atv_model_bicycle as atv_model_bicycle
from jlmpc.racing.config import RacingConfig as RacingConfig
from jlmpc.racing.databased import DataBasedConfig as DataBasedConfig
from jlmpc.racing.databased import DataBasedRacer as DataBasedRacer
from jlmpc.racing.databased import stored_lap as stored_lap
from jlmpc.racing.identify import BicycleTheta as BicycleTheta
from jlmpc.racing.identify import FitResult as FitResult
from jlmpc.racing.identify import Windows as Windows
from jlmpc.racing.identify import fit_bicycle as fit_bicycle
from jlmpc.racing.identify import from_bicycle as from_bicycle
from jlmpc.racing.identify import prediction_loss as prediction_loss
from jlmpc.racing.identify import to_bicycle as to_bicycle
from jlmpc.racing.identify import velocity_rollout as velocity_rollout
from jlmpc.racing.identify import velocity_step as velocity_step
from jlmpc.racing.identify import windows as windows
from jlmpc.racing.lmpc import RACING_OSQP as RACING_OSQP
from jlmpc.racing.lmpc import QPLayout as QPLayout
from jlmpc.racing.lmpc import RacingLMPC as RacingLMPC
from jlmpc.racing.lmpc import StepData as StepData
from jlmpc.racing.lmpc import StepSolution as StepSolution
from jlmpc.racing.lmpc import qp_layout as qp_layout
from jlmpc.racing.loop import RaceResult as RaceResult
from jlmpc.racing.loop import RaceState as RaceState
from jlmpc.racing.loop import crossing_times as crossing_times
from jlmpc.racing.loop import race as race
from jlmpc.racing.prediction import bicycle_predict as bicycle_predict
from jlmpc.racing.prediction import regression_predict as regression_predict
from jlmpc.racing.prediction import regression_velocity as regression_velocity
from jlmpc.racing.safe_set import LocalConvexSafeSet as LocalConvexSafeSet
from jlmpc.racing.safe_set import local_convex_safe_set as local_convex_safe_set
from jlmpc.racing.sysid import epanechnikov as epanechnikov
from jlmpc.racing.sysid import kinematics as kinematics
from jlmpc.racing.sysid import kinematics_jacobian as kinematics_jacobian
from jlmpc.racing.sysid import local_linear_regression as local_linear_regression
from jlmpc.racing.sysid import velocity_models as velocity_models

__all__ = [
    "ATVModel", "BicycleTheta", "DataBasedConfig", "DataBasedRacer", "FitResult",
    "LocalConvexSafeSet", "QPLayout", "RACING_OSQP", "RaceResult", "RaceState", "RacingConfig",
    "RacingLMPC", "StepData", "StepSolution", "Windows", "atv_model", "atv_model_bicycle",
    "bicycle_predict", "crossing_times", "epanechnikov", "fit_bicycle", "from_bicycle",
    "kinematics", "kinematics_jacobian", "local_convex_safe_set", "local_linear_regression",
    "prediction_loss", "qp_layout", "race", "regression_predict", "regression_velocity",
    "stored_lap", "to_bicycle", "velocity_models", "velocity_rollout", "velocity_step",
    "windows",
]
