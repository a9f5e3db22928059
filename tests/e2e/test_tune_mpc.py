"""End-to-end run of `jlmpc run tune-mpc --quick` (subprocess): the results the issue names,
re-checked from results.json: the tuned weights' closed loop from [-15, 1] recomputed here
with the host QP solver, the constraints, the cost history and the figures."""

import json
import subprocess
import sys

import numpy as np
import pytest

from jlmpc.costs import quadratic_cost
from jlmpc.examples import CLQR_START, clqr_problem
from jlmpc.policies import MPC
from jlmpc.sets import box
from jlmpc.terminals import TerminalSet
from tests.helpers import figures_problems

pytestmark = [pytest.mark.e2e, pytest.mark.slow]   # ~70 s on this CPU (compilation)


def test_tune_mpc_quick(tmp_path):
    subprocess.run([sys.executable, "-m", "experiments.cli", "run", "tune-mpc", "--quick",
                    "--out", str(tmp_path)], check=True, capture_output=True, timeout=900)
    res = json.loads((tmp_path / "results.json").read_text())
    for key in ("cost_history", "cost_before_x0_text", "cost_after_x0_text",
                "lmpc_cost_x0_text", "clqr_optimum_x0_text", "constraint_violation",
                "tuned_weights", "invalid_per_step"):
        assert key in res, key
    assert res["constraint_violation"] == {"state": 0.0, "input": 0.0}
    assert res["clqr_optimum_x0_text"] <= res["lmpc_cost_x0_text"] + 1e-6
    assert res["clqr_optimum_x0_text"] <= res["cost_after_x0_text"] + 1e-6
    assert len(res["cost_history"]) == 4 and all(np.isfinite(res["cost_history"]))
    # the tuned MPC's closed loop from [-15, 1], recomputed with Clarabel on the host
    w = res["tuned_weights"]
    pr = clqr_problem()
    mpc = MPC(pr.system, quadratic_cost(np.diag(w["Q_diag"]), np.array([[w["R"]]])),
              pr.state_set, pr.input_set, 3,
              TerminalSet(box(-np.inf, np.inf, dim=2), w["terminal_scale"] * np.eye(2)))
    x, J = np.array(CLQR_START), 0.0
    A, B = np.asarray(pr.system.A), np.asarray(pr.system.B)
    for _ in range(30):
        u = np.asarray(mpc(x, backend="clarabel")[0])
        J += x @ x + u @ u
        x = A @ x + B @ u
    J += x @ x                            # the last state at rest (quadratic_loop_cost)
    np.testing.assert_allclose(J, res["cost_after_x0_text"], rtol=1e-6)
    for name in ("cost_vs_step", "trajectories_before_after"):
        assert (tmp_path / f"{name}.png").stat().st_size > 0
    assert figures_problems(tmp_path) == []
