"""The solver layer: one canonical QP, solver objects, one front door, one result type.

    from jlmpc.solvers import solve_qp, init, solve, solve_batch, usable
    sol = solve_qp(P, q, A, l, u, backend="clarabel")      # or a solver object
    state = init("jax", P, A, L[:8], U[:8])                # set up once (factor, rho)
    sols = solve_batch(state, q, L, U)                     # then only vectors change
    ok = usable(sols.status)

Host solvers: `OSQP`, `Clarabel`, `Fallback`. JAX solvers (jit, vmap, differentiable by
`ImplicitKKT`): `ADMM`, `IPM`, and the transform `EqualityEliminated(inner)`. See
docs/ARCHITECTURE.md ("How a QP travels").
"""

from jlmpc.solvers._adjoint import ImplicitKKT as ImplicitKKT
from jlmpc.solvers._adjoint import ImplicitKKTJVP as ImplicitKKTJVP
from jlmpc.solvers._qp import INF as INF
from jlmpc.solvers._qp import QP as QP
from jlmpc.solvers._qp import row_kinds as row_kinds
from jlmpc.solvers._solution import Result as Result
from jlmpc.solvers._solution import Solution as Solution
from jlmpc.solvers._solution import Stats as Stats
from jlmpc.solvers._solution import Status as Status
from jlmpc.solvers._solution import usable as usable
from jlmpc.solvers._solve import BACKENDS as BACKENDS
from jlmpc.solvers._solve import HostState as HostState
from jlmpc.solvers._solve import SolverState as SolverState
from jlmpc.solvers._solve import as_solver as as_solver
from jlmpc.solvers._solve import init as init
from jlmpc.solvers._solve import qp_structure as qp_structure
from jlmpc.solvers._solve import solve as solve
from jlmpc.solvers._solve import solve_batch as solve_batch
from jlmpc.solvers._solve import solve_qp as solve_qp
from jlmpc.solvers._solve import update as update
from jlmpc.solvers._solver.admm import ADMM as ADMM
from jlmpc.solvers._solver.admm import Eliminate as Eliminate
from jlmpc.solvers._solver.admm import JaxQPSettings as JaxQPSettings
from jlmpc.solvers._solver.admm import OpForm as OpForm
from jlmpc.solvers._solver.admm import RhoRule as RhoRule
from jlmpc.solvers._solver.admm_structure import QPStructure as QPStructure
from jlmpc.solvers._solver.clarabel import Clarabel as Clarabel
from jlmpc.solvers._solver.clarabel import ClarabelSettings as ClarabelSettings
from jlmpc.solvers._solver.daqp import DAQP as DAQP
from jlmpc.solvers._solver.daqp import DAQP_INF as DAQP_INF
from jlmpc.solvers._solver.daqp import DAQPSettings as DAQPSettings
from jlmpc.solvers._solver.daqp import daqp_status as daqp_status
from jlmpc.solvers._solver.fallback import Fallback as Fallback
from jlmpc.solvers._solver.ipm import IPM as IPM
from jlmpc.solvers._solver.ipm import IPMSettings as IPMSettings
from jlmpc.solvers._solver.osqp import OSQP as OSQP
from jlmpc.solvers._solver.osqp import OSQPSettings as OSQPSettings
from jlmpc.solvers._transforms.eq_elim import EqualityEliminated as EqualityEliminated

__all__ = [
    "ADMM", "BACKENDS", "DAQP", "DAQP_INF", "DAQPSettings", "INF", "IPM", "QP", "Clarabel",
    "ClarabelSettings", "Eliminate", "EqualityEliminated", "Fallback", "HostState",
    "IPMSettings", "ImplicitKKT", "ImplicitKKTJVP",
    "JaxQPSettings", "OSQP", "OSQPSettings", "OpForm", "QPStructure", "Result", "RhoRule",
    "Solution", "SolverState", "Stats", "Status", "as_solver", "init", "qp_structure",
    "daqp_status", "row_kinds", "solve", "solve_batch", "solve_qp", "update", "usable",
]
