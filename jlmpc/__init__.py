"""jlmpc: Learning Model Predictive Control (Rosolia, 2019) in JAX.

The declared public API: the names below, and the public names of the subpackages
(`jlmpc.solvers`, `jlmpc.policies`, `jlmpc.robust`, `jlmpc.timevarying`, `jlmpc.racing`,
`jlmpc.nlp`, `jlmpc.databased`) and of the modules imported here (`jlmpc.closed_loop`,
`jlmpc.examples`,
`jlmpc.polytopes`, `jlmpc.terminals`, ...). Names starting with an underscore, and modules
whose name does, are private. tests/test_api.py pins this list.
"""

__version__ = "0.1.0"

from jlmpc import closed_loop as closed_loop
from jlmpc import databased as databased
from jlmpc import examples as examples
from jlmpc import gradients as gradients
from jlmpc import nlp as nlp
from jlmpc import policies as policies
from jlmpc import polytopes as polytopes
from jlmpc import robust as robust
from jlmpc import solvers as solvers
from jlmpc import terminals as terminals
from jlmpc import timevarying as timevarying
from jlmpc.costs import QuadraticCost as QuadraticCost
from jlmpc.costs import quadratic_cost as quadratic_cost
from jlmpc.ftocp import Layout as Layout
from jlmpc.ftocp import build_ftocp as build_ftocp
from jlmpc.ftocp import set_initial_state as set_initial_state
from jlmpc.ftocp import with_initial_state as with_initial_state
from jlmpc.learning import LearningResult as LearningResult
from jlmpc.learning import LinearProblem as LinearProblem
from jlmpc.learning import Trajectory as Trajectory
from jlmpc.learning import learn as learn
from jlmpc.learning import run_closed_loop as run_closed_loop
from jlmpc.memory import Memory as Memory
from jlmpc.memory import add_iteration as add_iteration
from jlmpc.memory import cost_to_go as cost_to_go
from jlmpc.memory import empty_memory as empty_memory
from jlmpc.policies import MPC as MPC
from jlmpc.policies import ConvexLMPC as ConvexLMPC
from jlmpc.policies import MixedIntegerLMPC as MixedIntegerLMPC
from jlmpc.policies.local_lmpc import LocalLMPC as LocalLMPC
from jlmpc.policies.local_lmpc import NonlinearTask as NonlinearTask
from jlmpc.policies.local_lmpc import learn_local as learn_local
from jlmpc.qfunctions import convex_q as convex_q
from jlmpc.qfunctions import local_q as local_q
from jlmpc.qfunctions import sampled_q as sampled_q
from jlmpc.safe_sets import in_sampled_safe_set as in_sampled_safe_set
from jlmpc.safe_sets import local_safe_set as local_safe_set
from jlmpc.sets import Box as Box
from jlmpc.sets import Polytope as Polytope
from jlmpc.sets import box as box
from jlmpc.sets import polytope as polytope
from jlmpc.solvers import QP as QP
from jlmpc.solvers import Solution as Solution
from jlmpc.solvers import Status as Status
from jlmpc.solvers import solve_qp as solve_qp
from jlmpc.solvers import usable as usable
from jlmpc.systems import LinearSystem as LinearSystem
from jlmpc.systems import NonlinearSystem as NonlinearSystem
from jlmpc.systems import linear_system as linear_system
from jlmpc.terminals import NoTerminal as NoTerminal
from jlmpc.terminals import PolyhedralTerminal as PolyhedralTerminal
from jlmpc.terminals import TerminalEpigraph as TerminalEpigraph
from jlmpc.terminals import TerminalHull as TerminalHull
from jlmpc.terminals import TerminalPoint as TerminalPoint
from jlmpc.terminals import TerminalSet as TerminalSet
from jlmpc.terminals import polyhedral_terminal as polyhedral_terminal
from jlmpc.terminals import terminal_epigraph as terminal_epigraph
from jlmpc.terminals import terminal_hull as terminal_hull

#: Subpackages imported on first use (PEP 562): `jlmpc.racing` pulls SciPy's sparse package
#: and the car model (~0.15 s of every process's start-up) that most scripts never need.
_LAZY = ("racing",)


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return importlib.import_module(f"jlmpc.{name}")
    raise AttributeError(f"module 'jlmpc' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "Box", "ConvexLMPC", "Layout", "LearningResult", "LinearProblem", "LinearSystem", "LocalLMPC",
    "MPC", "Memory", "MixedIntegerLMPC", "NoTerminal", "NonlinearSystem", "NonlinearTask",
    "PolyhedralTerminal", "Polytope", "QP", "QuadraticCost", "Solution", "Status",
    "TerminalEpigraph", "TerminalHull", "TerminalPoint", "TerminalSet", "Trajectory",
    "add_iteration", "box", "build_ftocp", "closed_loop", "convex_q", "cost_to_go", "databased",
    "empty_memory", "examples", "gradients", "in_sampled_safe_set", "learn", "learn_local",
    "linear_system", "local_q",
    "local_safe_set", "nlp", "policies", "polyhedral_terminal", "polytope", "polytopes",
    "quadratic_cost", "racing", "robust", "run_closed_loop", "sampled_q", "set_initial_state",
    "solve_qp", "solvers", "terminal_epigraph", "terminal_hull", "terminals", "timevarying",
    "usable", "with_initial_state",
]
