"""Smoke runs of the `jlmpc` command (a subprocess: tests never import `experiments`)."""

import json
import os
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
    # a HOST_LOOP experiment: JAX's CPU calls inline, the process on one CPU
    # (experiments/_dispatch.py), as machine records it, unless the environment opts out
    env = {k: os.environ.get(k, "").strip().lower()
           for k in ("JLMPC_CPU_ASYNC_DISPATCH", "JLMPC_HOST_CPU")}
    assert res["machine"]["cpu_async_dispatch"] is (env["JLMPC_CPU_ASYNC_DISPATCH"]
                                                    in {"1", "on", "true", "yes"})
    unpinned = env["JLMPC_HOST_CPU"] in {"off", "none", "no", "false"}
    assert len(res["machine"]["cpus_allowed"]) == (len(os.sched_getaffinity(0)) if unpinned
                                                   else 1)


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


def _cli(*args, env=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "experiments.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=env)


def test_list_imports_neither_jax_nor_the_extras():
    """`jlmpc list` works on the base install (no mujoco) and fast: it reads descriptions
    from the sources."""
    code = ("import sys; from experiments.cli import main; main(['list']); "
            "bad = [m for m in ('jax', 'mujoco', 'brax', 'numpy') if m in sys.modules]; "
            "assert not bad, bad")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "car-demo" in proc.stdout and "ch9-racing-oval" in proc.stdout


def test_missing_extra_is_one_line_with_the_pip_command():
    code = ("import sys; import experiments.cli as c; "
            "c.EXTRAS['mjx'] = ('no-such-distribution-jlmpc',); "
            "sys.exit(c.main(['run', 'car-demo']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "pip install 'jlmpc[mjx]'" in proc.stderr
    listing = subprocess.run([sys.executable, "-c", code.replace("['run', 'car-demo']",
                                                                 "['list']")],
                             capture_output=True, text=True, timeout=60)
    assert listing.returncode == 0 and "[needs: pip install 'jlmpc[mjx]']" in listing.stdout


@pytest.mark.parametrize("args, expected", [
    (["run", "ch4-clqr", "--N", "0"], "argument --N: expected a positive integer, got '0'"),
    (["run", "ch4-clqr", "--iterations", "-3"], "argument --iterations: expected a positive"),
    (["run", "ch4-clqr", "--goal-tol", "nan"], "argument --goal-tol: expected a finite number"),
    (["run", "ch6-exploration", "--workers", "-1"], "argument --workers: expected a positive"),
    (["run", "ch4-clqr", "--out", "/proc/x"], "argument --out: cannot write into '/proc/x'"),
    (["run", "ch4-clq"], "unknown experiment 'ch4-clq'; did you mean 'ch4-clqr'?"),
    (["lsit"], "unknown command 'lsit'; did you mean 'list'?"),
])
def test_user_errors_are_one_line_exit_2_before_any_work(args, expected, tmp_path):
    proc = _cli(*args)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert expected in proc.stderr
    assert proc.stderr.strip().count("\n") == 0, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""


def test_out_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("keep")
    proc = _cli("run", "ch4-clqr", "--out", str(f))
    assert proc.returncode == 2 and "exists and is not a folder" in proc.stderr
    assert f.read_text() == "keep"


def test_help_lists_every_experiment():
    proc = _cli("--help")
    assert proc.returncode == 0
    for name in ("ch3-feasibility", "ch4-clqr", "ch6-parking", "car-demo", "ch9-racing-lshape"):
        assert name in proc.stdout


def test_stale_outputs_removed_foreign_files_kept_results_world_readable(tmp_path):
    (tmp_path / "results.json").write_text("{\"stale\": true}")
    (tmp_path / "partial.json").write_text("{}")
    (tmp_path / "old_figure.png").write_bytes(b"old")
    (tmp_path / "figures.json").write_text(json.dumps({"figures": [{"file": "old_figure.png"}]}))
    (tmp_path / "mine.txt").write_text("user file")
    proc = _cli("run", "ch4-clqr", "--iterations", "1", "--out", str(tmp_path), timeout=600)
    assert proc.returncode == 0, proc.stderr
    res = json.loads((tmp_path / "results.json").read_text())
    assert "stale" not in res and not (tmp_path / "partial.json").exists()
    assert not (tmp_path / "old_figure.png").exists()
    assert (tmp_path / "mine.txt").read_text() == "user file"
    assert (tmp_path / "results.json").stat().st_mode & 0o777 == 0o644
    # every row carries a verdict and the tally is recorded
    for r in res["comparison"]:
        assert set(r) >= {"quantity", "ours", "thesis", "criterion", "verdict", "note"}
    assert sum(res["verdicts"].values()) == len(res["comparison"])
    assert "verdicts:" in proc.stdout and "machine" in res
