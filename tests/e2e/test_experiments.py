"""End-to-end runs of the Chapter 4 and 5 experiments through the `jlmpc` command
(subprocess: tests never import `experiments`); the CLI contract and the reported numbers,
re-checked from results.json where the JSON carries the arrays."""

import json
import subprocess
import sys

import numpy as np
import pytest

from jlmpc.examples import DUBINS_GOAL
from jlmpc.nlp.dubins import dubins_step
from tests.helpers import figures_problems

pytestmark = pytest.mark.e2e


@pytest.mark.slow  # ~20 s; tests/policies/test_local_lmpc.py covers ch4-dubins by default
def test_ch4_dubins_cli(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "experiments.cli", "run", "ch4-dubins",
                           "--iterations", "2", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Table" in proc.stdout or "thesis" in proc.stdout
    res = json.loads((tmp_path / "results.json").read_text())
    d = res["iteration_durations"]
    assert d[0] == 39 and len(d) == 3
    assert all(b <= a for a, b in zip(d, d[1:])) and d[1] < 39
    assert res["ok"] and res["non_increasing"] and not res["failures"]
    assert res["iteration_cost"] == [float(v) for v in d]
    assert len(res["step_time_s"]) == d[1] + d[2]
    # the last trajectory, re-checked here from the JSON
    x, u = np.array(res["last_trajectory"]["x"]), np.array(res["last_trajectory"]["u"])
    assert len(u) == d[-1]
    for t in range(len(u)):
        np.testing.assert_allclose(x[t + 1], dubins_step(x[t], u[t]), atol=1e-9)
    assert np.linalg.norm(x[-1] - DUBINS_GOAL) <= 1e-6
    rows = {r["quantity"]: r for r in res["comparison"]}
    assert rows["converged duration (steps)"]["thesis"] == 16
    for name in ("fig4_7_trajectories", "fig4_8_inputs", "fig4_9_speed"):
        assert (tmp_path / f"{name}.png").stat().st_size > 0
    assert figures_problems(tmp_path) == []   # labels, ticks, mathtext (test_figures.py)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ch5-double-integrator", "ch5-dubins-racing", "ch5-obstacle"])
def test_experiment_cli_quick(name, tmp_path):
    subprocess.run([sys.executable, "-m", "experiments.cli", "run", name, "--quick", "--out",
                    str(tmp_path)], check=True, capture_output=True, timeout=600)
    out = json.loads((tmp_path / "results.json").read_text())
    rows = {r["quantity"]: r for r in out["comparison"]}
    assert rows["iteration costs non-increasing (Theorems 11-13)"]["ours"] is True
    assert any(f.suffix == ".png" for f in tmp_path.iterdir())
    assert figures_problems(tmp_path) == []
    conv = [r for q, r in rows.items() if q.startswith("converged T^j")]
    assert conv and all(r["ours"] <= r["thesis"] + 1 for r in conv)
