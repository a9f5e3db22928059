"""The Chapter 6 learning loop in the library (`learn_robust`, `robust_linear_gain`,
`linear_iteration`, `run_robust_iteration`) on the double integrator (6.26), small R: every property
is recomputed here from the returned arrays (states in X, inputs in U, arrival in O, the
domain growing under exploration, the LMPC value non-increasing, nested sample-based safe
sets, sampled states inside outer bounds of the reachable sets)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from jlmpc.examples import ROBUST_U_BOUND, ROBUST_W_BOUND, ROBUST_X_BOUND, robust_double_integrator
from jlmpc.polytopes import from_vertices
from jlmpc.robust.iteration import (
    learn_robust,
    linear_iteration,
    next_terminal,
    realised_costs,
    robust_linear_gain,
    run_robust_iteration,
)
from jlmpc.robust.sample_based import RolloutData, sample_based_sets
from jlmpc.solvers import Status
from jlmpc.terminals import polyhedral_terminal
from rollouts.disturbances import box_uniform

W = ROBUST_W_BOUND


@pytest.fixture(scope="module")
def prob():
    return robust_double_integrator(mrpi_epsilon=1e-2)


def _sampler(R, T):
    return lambda k: box_uniform(k, [-W] * 2, [W] * 2, (R, T))


def _check_closed_loops(prob, res):
    """X, U, the dynamics and arrival in O, from the arrays."""
    A, B = np.asarray(prob.ctrl.A), np.asarray(prob.ctrl.B)
    done = (res.arrival >= 0) & ~res.failed
    assert done.any()
    for r in np.nonzero(done)[0]:
        a = res.arrival[r]
        x, u = res.x[r, :a + 1], res.u[r, :a]
        assert np.all(np.abs(x) <= ROBUST_X_BOUND + 1e-7)
        assert np.all(np.abs(u) <= ROBUST_U_BOUND + 1e-7)
        w = x[1:] - x[:-1] @ A.T - u @ B.T       # the disturbances the loop saw
        assert np.all(np.abs(w) <= W + 1e-9)
        assert bool(prob.O.contains(jnp.asarray(x[-1]), 1e-9))
        assert not np.any(np.asarray(prob.O.contains(jnp.asarray(x[:-1]), 1e-9)))
    return done


def test_exploration_grows_the_domain_and_stays_safe(prob):
    """Section 6.6.3, R = 10, two iterations: x0^1 ~ -2.00 (Table 6.1), x0^2 further left
    (the domain grows, Theorem 16), every sampled loop safe and arriving in O."""
    out = learn_robust(prob, 2, jax.random.PRNGKey(0), _sampler(10, 25), direction=[-1.0, 0.0],
                       margin=1e-6, workers=1)
    assert [r.iteration for r in out.iterations] == [1, 2]
    x0 = [r.x0[0] for r in out.iterations]
    assert abs(x0[0] - (-2.0)) < 0.05 and x0[1] < x0[0]
    for r in out.iterations:
        assert r.x0_status == Status.SOLVED and r.lp_rows > 0 and r.lp_vars > 0
        done = _check_closed_loops(prob, r.result)
        np.testing.assert_allclose(r.result.x[done, 0], np.broadcast_to(r.x0, (done.sum(), 2)))
    # the next terminal contains every stored state of both iterations
    pts = np.vstack([p for p, _ in out.lifted])
    assert bool(jnp.all(out.terminal.contains(jnp.asarray(pts), 1e-9)))
    assert out.iterations[1].terminal is out.iterations[0].updated


def test_improvement_value_is_non_increasing(prob):
    """Section 6.6.4's loop (fixed x0, iteration 0 from a robustly feasible LQR gain), R = 10:
    the LMPC value J^LMPC(x0) of (6.12) cannot increase (more stored points only lower Q~
    and enlarge CS~), recomputed realised costs are finite for completed loops."""
    p = robust_double_integrator(w_x=0.1, mrpi_epsilon=1e-2)
    x0 = np.array([-9.9, 0.0])
    K, r = robust_linear_gain(p, x0, 120)
    assert r >= 1.0 and K.shape == (1, 2)
    key, k = jax.random.split(jax.random.PRNGKey(0))
    lifted0, J0, arrival0 = linear_iteration(p, K, x0, _sampler(10, 120)(k))
    assert np.all(arrival0 > 0) and np.all(np.isfinite(J0))
    out = learn_robust(p, 2, key, _sampler(10, 40), x0=x0, lifted=[lifted0], workers=1)
    v = [rec.lmpc_value for rec in out.iterations]
    assert len(v) == 2 and v[1] <= v[0] * (1 + 1e-9)
    for rec in out.iterations:
        done = _check_closed_loops(p, rec.result)
        J = realised_costs(p, rec.result)
        assert np.all(np.isfinite(J[done])) and np.all(np.isnan(J[~done]))
    with pytest.raises(ValueError, match="exactly one of 'x0'"):
        learn_robust(p, 1, key, _sampler(2, 5))


def test_sample_based_sets_are_nested_and_inside_the_reachable_sets(prob):
    """Section 6.6.2 (ch6-approximation, small): CS~ from R = 20 roll-outs contains CS~ from
    their first 5 (nested on one stream), and the sampled states at time t lie inside an
    outer bound of the exact reachable set R_t (vertex propagation with any admissible
    input; R_1 = A x0 + B u0 + W exactly)."""
    lp = prob.ctrl.lp(polyhedral_terminal(prob.O))
    x0, _ = prob.ctrl.explore(lp, [-1.0, 0.0], 1e-6)
    ws = _sampler(20, 20)(jax.random.PRNGKey(3))
    res = run_robust_iteration(prob, polyhedral_terminal(prob.O), x0, ws, workers=1)
    data = res.data

    def subset(R):
        return RolloutData(data.x[:R], data.u[:R], data.valid[:R])

    small = sample_based_sets(prob.stage_cost, subset(5), prob.O_vertices)
    big = next_terminal([sample_based_sets(prob.stage_cost, subset(20), prob.O_vertices)[:2]])
    assert bool(jnp.all(big.contains(jnp.asarray(small[0]), 1e-9)))
    A, B = np.asarray(prob.ctrl.A), np.asarray(prob.ctrl.B)
    VW = np.array([[a, b] for a in (-W, W) for b in (-W, W)])
    VU = np.array([[-ROBUST_U_BOUND], [ROBUST_U_BOUND]])
    outer = (A @ x0 + B @ res.u[0, 0])[None] + VW
    valid = np.asarray(data.valid)
    for t in range(1, int(res.arrival.max()) + 1):
        xt = res.x[:, t][valid[:, t]]
        H = from_vertices(outer)
        assert np.all(np.asarray(H.contains(jnp.asarray(xt), 1e-7))), t
        pts = (outer @ A.T)[:, None, None, :] + (VU @ B.T)[None, :, None, :] + VW[None, None]
        pts = pts.reshape(-1, 2)
        outer = pts[ConvexHull(pts).vertices]
