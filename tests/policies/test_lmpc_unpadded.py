"""The host (4.19) without the padded hull multipliers (`unpadded`) against the padded QP."""

import numpy as np
import pytest

from jlmpc.examples import clqr_problem
from jlmpc.policies import ConvexLMPC
from jlmpc.policies.lmpc import unpadded
from jlmpc.solvers import solve_qp
from jlmpc.terminals import padded_hull

CLQR = clqr_problem()


def test_unpadded_host_equals_padded_qp():
    rng = np.random.default_rng(3)
    # 5 points of a convex bowl (real) + 11 masked padding points (padded_hull: 16)
    pts = np.array([[0.0, 0.0], [-4.0, 1.0], [-8.0, 2.0], [-2.0, -1.0], [3.0, -1.5]])
    vals = np.array([0.0, 30.0, 120.0, 9.0, 20.0])
    hull = padded_hull(pts, vals)
    assert hull.points.shape[0] == 16
    lmpc = ConvexLMPC(CLQR.system, CLQR.cost, CLQR.state_set, CLQR.input_set, 3)
    host = lmpc.host(hull, "clarabel")
    assert host.layout.K == 5 and host.qp.P.shape[0] == 2 * 4 + 3 + 5
    for x in rng.uniform([-6.0, -1.0], [2.0, 1.0], size=(4, 2)):
        qp, lay = lmpc.qp(x, hull)
        ref = solve_qp(*qp, backend="clarabel")
        sol = host.solve(x)
        assert sol.ok and int(ref.status) == int(sol.status)
        assert sol.obj == pytest.approx(float(ref.obj), rel=1e-7, abs=1e-7)
        np.testing.assert_allclose(sol.u0, np.asarray(lay.inputs(ref.x))[0], atol=1e-5)
        np.testing.assert_allclose(sol.lam, np.asarray(lay.multipliers(ref.x))[:5], atol=1e-5)


def test_unpadded_keeps_an_unpadded_qp():
    hull = padded_hull(np.zeros((16, 2)), np.zeros(16))
    qp, lay = ConvexLMPC(CLQR.system, CLQR.cost, CLQR.state_set, CLQR.input_set, 3).qp(
        np.zeros(2), hull)
    assert unpadded(qp, lay, hull.mask) == (qp, lay)
