"""The "active-set" host of (4.19) (facet form, condensed, DAQP + polish) against the full QP."""

import numpy as np
import pytest

from jlmpc.condensed import condense
from jlmpc.examples import clqr_first_trajectory, clqr_problem
from jlmpc.learning import learn
from jlmpc.policies import ConvexLMPC, _facets
from jlmpc.solvers import solve_qp
from jlmpc.terminals import TerminalHull, padded_hull

CLQR = clqr_problem()
LMPC = ConvexLMPC(CLQR.system, CLQR.cost, CLQR.state_set, CLQR.input_set, 3)
# lifted points of a convex bowl around x_F = 0 (the goal, value 0, is one of them)
PTS = np.array([[0.0, 0.0], [-4.0, 1.0], [-8.0, 2.0], [-2.0, -1.0], [3.0, -1.5], [1.0, 2.0],
                [-6.0, -0.5]])
VALS = np.array([3.0 * p @ p for p in PTS]) + np.array([0, 1.0, 0, 2.0, 0, 1.0, 0.5])


def test_condensed_states_and_cost_are_the_full_qps():
    rng = np.random.default_rng(0)
    cd = condense(CLQR.system, CLQR.cost, CLQR.state_set, CLQR.input_set, 3)
    A, B = np.asarray(CLQR.system.A), np.asarray(CLQR.system.B)
    qp, lay = LMPC.qp(np.zeros(2), padded_hull(PTS, VALS))
    P, q = np.asarray(qp.P), np.asarray(qp.q)
    for _ in range(3):
        x0, u = rng.normal(size=2) * 3, rng.normal(size=3)
        xs = [x0]
        for k in range(3):
            xs.append(A @ xs[-1] + B @ u[k:k + 1])
        np.testing.assert_allclose(cd.states(x0, u), np.array(xs), atol=1e-12)
        z = np.zeros(P.shape[0])
        z[:8], z[8:11] = np.ravel(xs), u       # lam = 0: the stage costs only
        assert cd.objective(x0, u) == pytest.approx(0.5 * z @ P @ z + q @ z, rel=1e-12)


def test_active_set_host_equals_the_full_qp():
    rng = np.random.default_rng(3)
    hull = TerminalHull(PTS, VALS, np.ones(len(PTS), bool))
    host = LMPC.host(hull, "active-set")
    assert isinstance(host, _facets.HostFacetLMPC)
    padded = padded_hull(PTS, VALS)
    for x in rng.uniform([-6.0, -1.0], [2.0, 1.0], size=(6, 2)):
        qp, lay = LMPC.qp(x, padded)
        ref = solve_qp(*qp, backend="clarabel")
        sol = host.solve(x)
        assert sol.ok and int(ref.status) == int(sol.status)
        assert sol.obj == pytest.approx(float(ref.obj), rel=1e-7, abs=1e-7)
        np.testing.assert_allclose(sol.u0, np.asarray(lay.inputs(ref.x))[0], atol=1e-5)
        np.testing.assert_allclose(sol.x_pred, np.asarray(lay.states(ref.x)), atol=1e-5)
    assert host.fallbacks == 0


def test_a_failed_polish_falls_back_to_clarabel(monkeypatch):
    monkeypatch.setattr(_facets, "polish", lambda *a: None)
    host = LMPC.host(TerminalHull(PTS, VALS, np.ones(len(PTS), bool)), "active-set")
    x = np.array([-5.0, 0.5])
    sol = host.solve(x)
    qp, lay = LMPC.qp(x, padded_hull(PTS, VALS))
    ref = solve_qp(*qp, backend="clarabel")
    assert sol.ok and host.fallbacks == 1
    assert sol.obj == pytest.approx(float(ref.obj), rel=1e-7)


def test_learning_with_the_active_set_equals_clarabels():
    """Section 4.6.1's loop, 4 iterations: the same trajectories and costs (to 1e-9)."""
    x0 = np.array([-15.0, 1.0])
    first = clqr_first_trajectory(CLQR, x0)
    ref = learn(CLQR, x0, first, 3, 4, backend="clarabel")
    got = learn(CLQR, x0, first, 3, 4, backend="active-set")
    assert got.ok and ref.ok
    assert [len(t.x) for t in got.trajectories] == [len(t.x) for t in ref.trajectories]
    np.testing.assert_allclose(got.iteration_cost, ref.iteration_cost, rtol=1e-9)
    for a, b in zip(got.trajectories, ref.trajectories):   # near x_F the QPs are flat (cost
        np.testing.assert_allclose(a.x, b.x, atol=1e-4)      # ~1e-8): Clarabel's x is 1e-5 off
