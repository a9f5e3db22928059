"""End-to-end run of `sysid-car --quick` (issue 17) through the `jlmpc` command: the
results.json keys the issue names, the loss curve, prediction errors re-checked for
consistency, the two races, the figures. Slow (75 s on the 2-core CPU with another job
running: MJX compile, data laps, the L-BFGS fits, two 3-lap races); the library parts are
covered by default in tests/racing/test_sysid_gradient.py."""

import json
import math
import subprocess
import sys

import pytest

from tests.helpers import figures_problems

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def test_sysid_car_quick(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "experiments.cli", "run", "sysid-car",
                           "--quick", "--out", str(tmp_path)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "verdicts:" in proc.stdout
    res = json.loads((tmp_path / "results.json").read_text())
    for key in ("identified_params", "true_params", "prediction_error", "lap_times",
                "track_violations", "loss_curve", "comparison"):
        assert key in res, key
    ident = res["identified_params"]
    for k in ("b", "c", "mu", "iz", "iz_per_m"):
        assert math.isfinite(ident[k]) and ident[k] > 0
    assert res["true_params"]["iz_per_m"] > 0 and res["true_params"]["mu"] == 0.8
    # the descent lowered both losses
    for curve in res["loss_curve"].values():
        assert curve[-1] < curve[0]
    pe = res["prediction_error"]
    for h in ("one_step", "ten_step"):
        for model in ("identified", "kernel_regression"):
            e = pe[h][model]
            assert math.isfinite(e["normalised_velocity"]) and set(e["rms"]) == {
                "v_x", "v_y", "w_z", "e_psi", "s", "e_y"}
    by_h = res["prediction_error_by_horizon"]["identified"]["normalised_velocity"]
    assert len(by_h) == 10
    assert by_h[0] == pytest.approx(pe["one_step"]["identified"]["normalised_velocity"])
    assert by_h[9] == pytest.approx(pe["ten_step"]["identified"]["normalised_velocity"])
    # both races: the same path-following laps (same plant, seed), 3 LMPC laps each
    lt = res["lap_times"]
    assert set(lt) == {"identified", "kernel_regression"}
    n_path = res["config"]["path_laps"]
    assert lt["identified"][:n_path] == pytest.approx(lt["kernel_regression"][:n_path])
    for name, times in lt.items():
        if res["races"][name]["completed"]:
            assert len(times) == n_path + 3
    assert set(res["track_violations"]) == {"identified", "kernel_regression"}
    for name in ("loss_curve", "prediction_error", "lap_times"):
        assert (tmp_path / f"{name}.png").stat().st_size > 0
    assert figures_problems(tmp_path) == []
