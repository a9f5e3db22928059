"""Smoke runs of the `jlmpc` command (a subprocess: tests never import `experiments`)."""

import json
import subprocess
import sys

import pytest

from tests.helpers import figures_problems

pytestmark = pytest.mark.e2e


def run_cli(*args, timeout=600):
    proc = subprocess.run([sys.executable, "-m", "experiments.cli", *args], capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


def test_list_names_the_experiments():
    out = run_cli("list")
    assert "ch4-clqr" in out and "ch3-feasibility" in out


def test_unknown_experiment_is_a_clear_error():
    proc = subprocess.run([sys.executable, "-m", "experiments.cli", "run", "nope"],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "unknown experiment 'nope'" in proc.stderr


def test_ch4_clqr_smoke(tmp_path):
    out = run_cli("run", "ch4-clqr", "--iterations", "3", "--out", str(tmp_path))
    assert "relative gap" in out and "thesis" in out
    res = json.loads((tmp_path / "results.json").read_text())
    for key in ("experiment", "iteration_cost", "optimal_cost", "thesis", "wall_time_s",
                "config"):
        assert key in res
    J = res["iteration_cost"]
    assert len(J) == 4 and all(b <= a * (1 + 1e-9) for a, b in zip(J, J[1:]))
    assert J[-1] >= res["optimal_cost"] * (1 - 1e-9)
    assert res["config"]["iterations"] == 3 and res["config"]["N"] == 3
    assert len(res["runs"]) == 2 and res["runs"][1]["x0"] == [-15.0, 0.0]
    assert (tmp_path / "fig4_6_iteration_cost.png").stat().st_size > 0
    assert figures_problems(tmp_path) == []   # labels, ticks, mathtext (test_figures.py)


def test_ch3_feasibility_smoke(tmp_path):
    run_cli("run", "ch3-feasibility", "--grid-step", "15", "--out", str(tmp_path))
    res = json.loads((tmp_path / "results.json").read_text())
    by_n = {r["N"]: r for r in res["runs"]}
    assert not by_n[2]["completed"] and by_n[3]["completed"] and by_n[4]["completed"]
    assert by_n[4]["cost"] >= res["optimal_cost"]
    assert (tmp_path / "fig3_1_feasibility.png").exists()
    assert figures_problems(tmp_path) == []


@pytest.mark.slow
def test_ch4_clqr_full_reaches_the_optimum(tmp_path):
    run_cli("run", "ch4-clqr", "--out", str(tmp_path))
    res = json.loads((tmp_path / "results.json").read_text())
    for run in res["runs"]:
        assert run["ok"] and run["non_increasing"]
        assert 0 <= run["relative_gap"][-1] < 1e-6
