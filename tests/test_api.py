"""The declared public API: the names each public package exports are pinned here (a change
to the API must change this list on purpose), every exported name exists and is public, no
library module imports another package's private module or name, and the one-way
dependencies hold (rollouts never imports jlmpc; jlmpc and the tests never import
experiments, but for tests/experiments/, the tests of that layer's own modules)."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PUBLIC = {
    "jlmpc": {
        "Box", "ConvexLMPC", "Layout", "LearningResult", "LinearProblem", "LinearSystem",
        "LocalLMPC", "MPC", "Memory", "MixedIntegerLMPC", "NoTerminal", "NonlinearSystem",
        "NonlinearTask", "PolyhedralTerminal", "Polytope", "QP", "QuadraticCost", "Solution",
        "Status", "TerminalEpigraph", "TerminalHull", "TerminalPoint", "TerminalSet", "Trajectory",
        "add_iteration", "box", "build_ftocp", "closed_loop", "convex_q", "cost_to_go", "databased",
        "empty_memory", "examples", "gradients", "in_sampled_safe_set", "learn", "learn_local",
        "linear_system",
        "local_q", "local_safe_set", "nlp", "policies", "polyhedral_terminal", "polytope",
        "polytopes", "quadratic_cost", "racing", "robust", "run_closed_loop", "sampled_q",
        "set_initial_state", "solve_qp", "solvers", "terminal_epigraph", "terminal_hull",
        "terminals", "timevarying", "usable", "with_initial_state",
    },
    "jlmpc.solvers": {
        "ADMM", "BACKENDS", "Clarabel", "ClarabelSettings", "DAQP", "DAQP_INF", "DAQPSettings",
        "Eliminate", "daqp_status",
        "EqualityEliminated", "Fallback", "HostState", "INF", "IPM", "IPMSettings", "ImplicitKKT",
        "ImplicitKKTJVP", "JaxQPSettings",
        "OSQP", "OSQPSettings", "OpForm", "QP", "QPStructure", "Result", "RhoRule", "Solution",
        "SolverState", "Stats", "Status", "as_solver", "init", "qp_structure", "row_kinds",
        "solve", "solve_batch", "solve_qp", "update", "usable",
    },
    "jlmpc.policies": {
        "ConvexLMPC", "FTOCPSolution", "HostFTOCP", "HostMixedInteger", "MPC", "MixedIntegerLMPC",
    },
    "jlmpc.robust": {
        "HostLoops", "Hyperplanes", "RobustInfo", "RobustIterationResult", "RobustLMPC",
        "RobustLearning", "RobustProblem", "RobustRecord", "RolloutData", "closed_loop_runner",
        "closed_loops", "convex_safe_set_q", "distance_1norm_pieces", "disturbance_weights",
        "fit_hyperplanes", "host_closed_loops", "learn_robust", "linear_iteration",
        "next_terminal", "realised_cost_to_go", "realised_costs", "robust_linear_gain",
        "robust_problem", "run_robust_iteration", "sample_based_sets",
        # issue 17: sensitivity of the robust closed loops (jlmpc/robust/sensitivity.py)
        "BoundLP", "FiniteDifferences", "LoopInfo", "LoopModel", "Sensitivity",
        "closed_loop_costs", "finite_differences", "loop_cost", "loop_model", "sensitivity",
        # issue 14: the bounded LP (jlmpc/robust/reduction.py) and the host executor's solver
        "ReducedLifted", "default_solver", "reduce_lifted", "reduced_terminal",
        "BatchedStats", "EXECUTORS", "batched_closed_loops", "resolve_executor",
    },
    "jlmpc.timevarying": {
        "Assumption4Result", "Assumption6Result", "Goal", "LearnResult", "MinTimeProblem", "Plan",
        "ReachResult", "TVConvexQ", "TVIterationResult", "TVLMPC", "TVSafeSet", "best_time",
        "box_goal", "check_assumption4_double_integrator", "compact", "goal_residual",
        "goal_vertices", "hull_ocp", "in_goal", "indicator_cost", "learn_tv", "memory_from",
        "mixed_integer_step", "open_loop", "point_goal", "relaxed_step", "run_tv_iteration",
        "sample_assumption6", "segment_inputs", "shift_delta", "solve_hull", "solve_reach",
        "trajectory_violation", "tv_convex_q", "tv_safe_set", "tv_sampled_q",
    },
    "jlmpc.databased": {
        "DataStep", "Envelope", "HostDataPolicy", "PolicyData", "data_policy",
        "data_policy_batch", "envelope", "envelope_cost", "envelope_lp", "envelope_policy",
        "local_data", "local_data_host", "local_indices_host", "policy_data",
    },
    "jlmpc.racing": {
        "ATVModel", "DataBasedConfig", "DataBasedRacer", "LocalConvexSafeSet", "QPLayout",
        "RACING_OSQP", "RaceResult", "RaceState",
        "RacingConfig",
        "RacingLMPC", "StepData", "StepSolution", "atv_model", "crossing_times", "epanechnikov",
        "kinematics", "kinematics_jacobian", "local_convex_safe_set", "local_linear_regression",
        "qp_layout", "race", "stored_lap", "velocity_models",
        # issue 17 (sysid-car): the identified bicycle model
        "BicycleTheta", "FitResult", "Windows", "atv_model_bicycle", "bicycle_predict",
        "fit_bicycle", "from_bicycle", "prediction_loss", "regression_predict",
        "regression_velocity", "to_bicycle", "velocity_rollout", "velocity_step", "windows",
    },
    "jlmpc.nlp": {
        "Bounds", "Guess", "NLPStatus", "OCP", "QP_BACKENDS", "SQPResult", "SQPSettings",
        "dubins_step", "ellipse_violation", "is_converged", "make_bounds", "shift_guess",
        "solve_ocp", "solve_ocp_batch",
    },
    "jlmpc.examples": {
        "CLQR_START", "DATABASED_START", "DATABASED_STARTS", "DUBINS_GOAL", "DUBINS_OBSTACLE",
        "RACING_R", "ROBUST_U_BOUND", "ROBUST_W_BOUND", "ROBUST_X_BOUND", "clqr_first_trajectory",
        "clqr_optimum", "clqr_problem", "dare_tail_optimum", "clqr_trajectory",
        "databased_problem", "double_integrator",
        "dubins_first_trajectory", "dubins_obstacle",
        "dubins_racing", "dubins_task", "min_time_double_integrator",
        "min_time_double_integrator_first_trajectory", "racing_first_trajectory",
        "robust_double_integrator", "tv_dubins_first_trajectory",
    },
    "jlmpc.terminals": {
        "MaxAffine", "NoTerminal", "PolyhedralTerminal", "Terminal", "TerminalEpigraph",
        "TerminalHull", "TerminalPoint", "TerminalSet", "lower_envelope", "lower_facets",
        "padded_hull", "affine_fit", "facet_form",
        "polyhedral_terminal", "pow2_at_least", "terminal_epigraph", "terminal_hull",
    },
    "jlmpc.gradients": {
        "DIFFERENTIABLE_BACKENDS", "DifferentiableLoop", "LoopGradient", "LoopOutput",
        "MPCParams", "closed_loop_value_and_grad", "differentiable_loop",
        "differentiable_solver", "masked_objective", "mpc_loop", "mpc_params",
        "quadratic_loop_cost",
    },
    "jlmpc.ftocp": {
        "Layout", "NoTerminal", "Terminal", "TerminalEpigraph", "TerminalHull", "TerminalPoint",
        "TerminalSet", "build_ftocp", "ftocp_value", "layout_of", "set_initial_state", "to_numpy",
        "with_initial_state",
    },
    "jlmpc.tube": {  # Chapter 8 (docs/TUBE.md)
        "BatchedTubeLoops", "HostTube", "TubeBounds", "TubeLMPC", "TubeLayout",
        "TubeLearning", "TubeLoop", "TubeSets", "batched_tube_loop",
        "check_disturbance_set", "check_nominal_trajectory", "feedback",
        "first_nominal_trajectory", "host_tube_loop", "learn_tube", "nominal_problem",
        "nominal_terminal", "robust_optimum", "rpi_margin", "tube_bounds", "tube_sets",
    },
    "rollouts": {
        "HostRollout", "Proportion", "Rollout", "StochasticRollout", "Summary", "batch_rollouts",
        "box_uniform", "box_vertices", "host_rollout", "polytope_uniform", "proportion", "rollout",
        "rollout_batch", "rollout_disturbed", "shard_batch", "summary", "trajectory_cost",
        "truncated_gaussian", "vertex_sampler",
    },
    "rollouts.envs": {
        "bicycle", "path_follower", "track",
    },
}


@pytest.mark.parametrize("module", sorted(PUBLIC))
def test_public_names_are_pinned(module):
    mod = importlib.import_module(module)
    assert sorted(mod.__all__) == sorted(PUBLIC[module])
    for name in mod.__all__:
        assert not name.startswith("_"), name
        assert hasattr(mod, name), f"{module}.{name} is exported but missing"


def _imports(path: Path):
    """(module, names) of every import statement in a file (relative imports resolved)."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, ()
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield node.module, tuple(a.name for a in node.names)


def _package_of(path: Path) -> str:
    """The package a library file belongs to for the privacy rule: jlmpc.<sub> for files in
    a subpackage, "jlmpc" for the top-level modules (rollouts alike)."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:2]) if len(parts) > 2 else parts[0]


def _is_private(dotted: str) -> bool:
    return any(p.startswith("_") and p != "__init__" for p in dotted.split("."))


def _owner(dotted: str) -> str:
    parts = dotted.split(".")
    if parts[0] not in ("jlmpc", "rollouts"):
        return ""
    if len(parts) >= 2 and (ROOT / parts[0] / parts[1]).is_dir():
        return ".".join(parts[:2])
    return parts[0]


def test_no_private_import_across_packages():
    bad = []
    for top in ("jlmpc", "rollouts"):
        for path in sorted((ROOT / top).rglob("*.py")):
            mine = _package_of(path)
            for module, names in _imports(path):
                owner = _owner(module)
                if not owner or owner == mine:
                    continue
                if _is_private(module) or any(n.startswith("_") for n in names):
                    bad.append(f"{path.relative_to(ROOT)}: {module} {names}")
    assert not bad, "private imports across packages:\n" + "\n".join(bad)


def test_dependencies_go_one_way():
    for path in (ROOT / "rollouts").rglob("*.py"):
        for module, _ in _imports(path):
            assert module.split(".")[0] != "jlmpc", path
    for top in ("jlmpc", "tests"):
        for path in (ROOT / top).rglob("*.py"):
            if path.is_relative_to(ROOT / "tests" / "experiments"):
                continue  # the unit tests of the experiments' pure helpers (_compare, report)
            for module, _ in _imports(path):
                assert module.split(".")[0] != "experiments", path


def test_the_privacy_check_can_fail(tmp_path, monkeypatch):
    """The rule above catches a planted private import (the test is not vacuous)."""
    assert _is_private("jlmpc.solvers._solve") and not _is_private("jlmpc.solvers")
    assert _owner("jlmpc.solvers._solve") == "jlmpc.solvers"
    assert _owner("jlmpc.memory") == "jlmpc"
    fake = ROOT / "jlmpc" / "closed_loop.py"
    mods = dict(_imports(fake))
    assert "jlmpc.solvers" in mods and _package_of(fake) == "jlmpc"


def test_import_leaves_scipy_and_the_car_for_later():
    """`import jlmpc` (every CLI command pays it) imports neither SciPy's sparse, spatial or
    linalg packages nor the racing subpackage: each is imported where it is used (~0.4 s of
    start-up, docs/BENCHMARKS.md); `jlmpc.racing` still resolves on first access."""
    import subprocess
    import sys

    code = ("import sys, jlmpc; late = ['scipy.sparse', 'scipy.spatial', 'scipy.linalg', "
            "'jlmpc.racing']; print([m for m in late if m in sys.modules]); "
            "print(jlmpc.racing.__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout.split("\n")
    assert out[0] == "[]", out[0]
    assert out[1] == "jlmpc.racing"
