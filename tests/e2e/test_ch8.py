"""End-to-end run of `ch8-tube --quick` through the `jlmpc` command (subprocess): the keys
the issue names and the properties re-checked from results.json."""

import json
import subprocess
import sys

import numpy as np
import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def test_ch8_tube_quick(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "experiments.cli", "run", "ch8-tube", "--quick",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    res = json.loads((tmp_path / "results.json").read_text())
    J = np.asarray(res["iteration_cost"])
    assert len(J) == 7 and res["failure"] is None
    assert np.all(np.diff(J) <= 1e-9 * J[:-1])
    assert np.all(J >= res["optimal_cost"] * (1 - 1e-9))
    np.testing.assert_allclose(res["relative_gap"], (J - res["optimal_cost"]) / res["optimal_cost"])
    mc = res["monte_carlo"]
    assert mc["loops"] == 100 and mc["loops_with_violation"] == 0 and mc["qp_failures"] == 0
    assert mc["errors_outside_E"] == 0
    assert res["rpi_margin"] <= 1e-9
    for name in ("fig8_1_iteration_cost", "fig8_2_trajectories", "fig8_3_monte_carlo"):
        assert (tmp_path / f"{name}.png").stat().st_size > 0
