"""End-to-end runs of the Chapter 7 experiments (`--quick`, subprocess; slow: ~1 min each):
the issue's keys and the properties re-checked from results.json."""

import json
import subprocess
import sys

import numpy as np
import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def _run(name, tmp_path, timeout=600):
    proc = subprocess.run([sys.executable, "-m", "experiments.cli", "run", name, "--quick",
                           "--out", str(tmp_path)], capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads((tmp_path / "results.json").read_text())


def test_ch7_iterative_quick(tmp_path):
    res = _run("ch7-iterative", tmp_path)
    c = np.array(res["iteration_cost"])
    assert len(c) == 3 and np.all(np.diff(c) <= 1e-6 * c[:-1])
    assert np.all(c[1:] <= np.array(res["q_prev_at_x0"]) + 1e-6)       # Theorem 19
    assert (tmp_path / "fig7_3_safe_set_q.png").exists()


def test_ch7_domain_quick(tmp_path):
    res = _run("ch7-domain", tmp_path)
    assert len(res["x0"]) == 3 and all(abs(x[1]) < 1e-9 for x in res["x0"])
    assert all(res["nested"]) and all(res["q_non_increasing"])
    assert res["violations"] == 0 and res["arrived"] == res["monte_carlo_loops"]


def test_ch7_safe_policy_quick(tmp_path):
    res = _run("ch7-safe-policy", tmp_path)
    assert res["violations"] == 0 and res["arrived"] == res["loops"]
