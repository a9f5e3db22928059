"""End-to-end run of `sensitivity-ch6` through the `jlmpc` command (subprocess): the
results.json keys the issue names, the figures, and the gradient-vs-FD numbers re-checked
from the arrays in the JSON. The library's gradients are tested fast in
tests/robust/test_sensitivity.py."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tests.helpers import figures_problems

pytestmark = pytest.mark.e2e


@pytest.mark.slow  # ~80-110 s on the loaded 2-core CPU (mostly compilation)
def test_sensitivity_ch6_quick(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "experiments.cli", "run", "sensitivity-ch6",
                           "--quick", "--out", str(tmp_path)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    res = json.loads((tmp_path / "results.json").read_text())
    for key in ("grad_wbar", "fd_wbar", "grad_x0", "fd_x0", "rel_err", "valid", "n_valid"):
        assert key in res
    R = res["R"]
    valid = np.array(res["valid"], bool)
    assert valid.shape == (R,) and res["n_valid"] == int(valid.sum())
    g, fd = np.array(res["grad_wbar"]), np.array(res["fd_wbar"])
    gx, fx = np.array(res["grad_x0"]), np.array(res["fd_x0"])
    assert gx.shape == fx.shape == (R, 2)
    # invalid loops carry zeros, never numbers
    assert np.all(g[~valid] == 0) and np.all(gx[~valid] == 0)
    # where no active set changed between the +/- evaluations, the median loop agrees with
    # its central difference (recomputed here from the arrays)
    reg = res["regularised"]
    smooth = valid & np.array(reg["fd_valid"], bool) & ~np.array(reg["changed_wbar"], bool)
    assert smooth.any()
    rel = np.abs(g - fd)[smooth] / np.maximum(np.abs(fd[smooth]), 1e-6)
    assert np.median(rel) <= 1e-5
    assert reg["sweep"]["loops"] > 0 and len(reg["sweep"]["mean_cost"]) == len(
        reg["sweep"]["wbar"])
    for name in ("cost_vs_wbar", "gradient_vs_fd"):
        assert (tmp_path / f"{name}.png").stat().st_size > 0
    assert figures_problems(tmp_path) == []
