"""End-to-end runs of the Chapter 10 experiments through the `jlmpc` command (subprocess):
the keys the issue names, the properties re-checked from results.json, the figures."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tests.helpers import figures_problems

pytestmark = pytest.mark.e2e


def _run(name, tmp_path, *extra, timeout=600):
    proc = subprocess.run([sys.executable, "-m", "experiments.cli", "run", name, "--quick",
                           "--out", str(tmp_path), *extra], capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads((tmp_path / "results.json").read_text())


def test_ch10_double_integrator_quick(tmp_path):
    res = _run("ch10-double-integrator", tmp_path, "--samples", "64")
    t1, t2 = res["table_10_1"], res["table_10_2"]
    assert len(t1) == len(t2) == 11
    assert t1[0]["x0"] == [-1.0, 3.0]
    J, Q = np.array([r["J"] for r in t1]), np.array([r["Q"] for r in t1])
    assert np.all(J <= Q + 1e-6 * Q)                          # Proposition 3
    assert abs(Q[0] - res["optimal_cost"]) <= 1e-6 * Q[0]     # the stored optimal trajectory
    QM1 = np.array([r["QM1"] for r in t2])
    assert np.all(QM1 <= Q + 1e-6 * Q)                        # more data: a lower envelope
    np.testing.assert_allclose([r["J1"] for r in t2], J, rtol=1e-6)
    rows = {r["quantity"]: r for r in res["comparison"]}
    assert rows["Proposition 1: constraints satisfied on all loops"]["verdict"] == "match"
    assert rows["Proposition 2: every loop reaches |x|^2 <= 1e-10"]["verdict"] == "match"
    props = res["propositions"]
    assert props["usable"] == props["states"] == props["next_in_CS"] == props["inputs_in_U"]
    for name in ("fig10_1_closed_loops", "table10_costs"):
        assert (tmp_path / f"{name}.png").stat().st_size > 0
    assert figures_problems(tmp_path) == []


@pytest.mark.slow   # 23 s idle, ~90 s loaded: 8 racing-LMPC laps on the MJX car, 2 data-based
@pytest.mark.parametrize("extra", [(), ("--lmpc-plan", "data", "--lmpc-backend", "clarabel")],
                         ids=["default", "data-plan-clarabel"])
def test_ch10_racing_oval_quick(tmp_path, extra):
    res = _run("ch10-racing-oval", tmp_path, *extra, timeout=1200)
    assert set(res["summary"]) == {"exact", "relaxed"}
    for s in res["summary"].values():
        kinds = [lap["kind"] for lap in s["lap_times"]]
        assert kinds[:2] == ["path", "path"] and "lmpc" in kinds
        assert s["data_steps"] > 0
        assert s["data_steps_used"] + s["data_steps_lmpc"] == s["data_steps"]
        assert sum(s["data_steps_rejected"].values()) == s["data_steps_lmpc"]
        assert s["data_config"]["max_spread"] == [0.005, None]     # JSON's null: no bound
    assert isinstance(res["track_violations"], dict)
    assert figures_problems(tmp_path) == []
