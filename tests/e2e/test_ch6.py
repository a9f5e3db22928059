"""End-to-end runs of the Chapter 6 experiments through the `jlmpc` command (subprocess: tests
never import `experiments`): the CLI contract (results.json keys, figures, the comparison
table) and the numbers the experiments report. The properties themselves (states in X,
nested safe sets, the inner approximation, the non-increasing LMPC value) are recomputed
from the library's returned arrays in tests/robust/test_learning.py."""

import json
import os
import subprocess
import sys

import pytest

from tests.helpers import figures_problems

pytestmark = pytest.mark.e2e


def run_cli(*args, timeout=300):
    proc = subprocess.run([sys.executable, "-m", "experiments.cli", *args], capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


def test_ch6_exploration_smoke(tmp_path):
    out = run_cli("run", "ch6-exploration", "--R", "10", "--iterations", "2", "--T", "25",
                  "--workers", "1", "--mc-loops", "30", "--out", str(tmp_path))
    assert "x0^1" in out and "thesis" in out
    res = json.loads((tmp_path / "results.json").read_text())
    x0 = [x[0] for x in res["x0"]]
    assert len(x0) == 2
    assert abs(x0[0] - (-2.0)) < 0.05                 # Table 6.1: x0^1 = -2.00
    assert x0[1] < x0[0]                              # the domain grows (Theorem 16)
    for it in res["iterations"]:
        assert it["lp_rows"] > 0 and it["lp_vars"] > 0 and it["completed"]["total"] == 10
        assert 0 <= it["envelope_gap"] <= 1e-3 * 60 and it["lifted_kept"] <= it[
            "lower_hull_points"] <= it["stored_points"]
    # issue 14: the Monte Carlo check of Theorem 14 at the last iteration
    mc = res["monte_carlo"]
    assert mc["done"] == 30 and mc["iteration"] == 2
    assert mc["x_violations"] == mc["u_violations"] == 0 and mc["arrived"] == 30
    assert (tmp_path / "fig6_5_closed_loops.png").stat().st_size > 0
    assert figures_problems(tmp_path) == []   # labels, ticks, mathtext (test_figures.py)


def test_ch6_approximation_smoke(tmp_path):
    run_cli("run", "ch6-approximation", "--Rs", "5", "20", "--monte-carlo", "20",
            "--T", "20", "--workers", "1", "--out", str(tmp_path))
    res = json.loads((tmp_path / "results.json").read_text())
    assert set(res["statistics"]) == {"5", "20"}
    for R in ("5", "20"):
        e = res["statistics"][R]["eps"]
        assert 0 <= e["low"] <= e["estimate"] <= e["high"] <= 1 and e["total"] > 0
    assert (tmp_path / "fig6_4_value_function.png").stat().st_size > 0
    assert figures_problems(tmp_path) == []


def test_ch6_improvement_smoke(tmp_path):
    run_cli("run", "ch6-improvement", "--R", "10", "--iterations", "2", "--workers", "1",
            "--out", str(tmp_path))
    res = json.loads((tmp_path / "results.json").read_text())
    v = res["lmpc_value"]
    # more stored points only lower Q~ and enlarge CS~: the LMPC value cannot increase
    assert len(v) == 2 and v[1] <= v[0] * (1 + 1e-9)
    assert len(res["worst_case_cost"]) == 3
    assert res["x0"] == [-9.9, 0.0]
    assert figures_problems(tmp_path) == []
    # batched, not a HOST_LOOP: every CPU kept (experiments/_dispatch.py)
    assert res["machine"]["cpus_allowed"] == sorted(os.sched_getaffinity(0))
