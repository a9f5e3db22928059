"""Nonlinear finite-time optimal control by SQP (docs/NLP.md).

- `OCP`, `Bounds`, `make_bounds`, `Guess`, `shift_guess`: the problem description (ocp.py);
- `solve_ocp`, `solve_ocp_batch`, `SQPSettings`, `SQPResult`: the SQP solver (sqp.py);
- `NLPStatus`, `is_converged`: outcomes, in the `jlmpc.solvers.Result` family (status.py);
- `dubins_step`, `ellipse_violation`: the Dubins car (4.26b) and obstacle (4.26c) (dubins.py).
"""

from jlmpc.nlp.dubins import dubins_step as dubins_step
from jlmpc.nlp.dubins import ellipse_violation as ellipse_violation
from jlmpc.nlp.ocp import OCP as OCP
from jlmpc.nlp.ocp import Bounds as Bounds
from jlmpc.nlp.ocp import Guess as Guess
from jlmpc.nlp.ocp import make_bounds as make_bounds
from jlmpc.nlp.ocp import shift_guess as shift_guess
from jlmpc.nlp.sqp import QP_BACKENDS as QP_BACKENDS
from jlmpc.nlp.sqp import SQPResult as SQPResult
from jlmpc.nlp.sqp import SQPSettings as SQPSettings
from jlmpc.nlp.sqp import solve_ocp as solve_ocp
from jlmpc.nlp.sqp import solve_ocp_batch as solve_ocp_batch
from jlmpc.nlp.status import NLPStatus as NLPStatus
from jlmpc.nlp.status import is_converged as is_converged

__all__ = [
    "Bounds", "Guess", "NLPStatus", "OCP", "QP_BACKENDS", "SQPResult", "SQPSettings",
    "dubins_step", "ellipse_violation", "is_converged", "make_bounds", "shift_guess", "solve_ocp",
    "solve_ocp_batch",
]
