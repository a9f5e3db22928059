"""Chapter 8 (jlmpc.tube): the tube sets (8.6) and Assumption 15, bad input, the tube QP
against Clarabel, recursive feasibility under sampled disturbances, the iteration cost, the
batched closed loops against the host loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jlmpc.polytopes
import jlmpc.tube.loop
from jlmpc.costs import quadratic_cost
from jlmpc.examples import double_integrator
from jlmpc.learning import LinearProblem, Trajectory
from jlmpc.polytopes import as_h, support, vertices
from jlmpc.sets import box, polytope
from jlmpc.solvers import IPM, IPMSettings, Status, init, solve_batch, solve_qp
from jlmpc.tube import (
    HostTube,
    TubeLMPC,
    batched_tube_loop,
    check_nominal_trajectory,
    first_nominal_trajectory,
    host_tube_loop,
    learn_tube,
    nominal_terminal,
    robust_optimum,
    rpi_margin,
    tube_bounds,
    tube_sets,
)
from rollouts.disturbances import box_uniform, box_vertices

X_S = np.array([-14.0, 2.0])


@pytest.fixture(scope="module")
def setup():
    problem = LinearProblem(double_integrator(), quadratic_cost(np.eye(2), 10 * np.eye(1)),
                            box(-15.0, 15.0, dim=2), box(-5.0, 5.0, dim=1))
    sets = tube_sets(problem.system, problem.state_set, problem.input_set,
                     box(-0.1, 0.1, dim=2), np.eye(2), 10 * np.eye(1))
    first = first_nominal_trajectory(problem, sets, X_S)
    dist = np.asarray(box_uniform(jax.random.PRNGKey(0), -0.1 * np.ones(2), 0.1 * np.ones(2),
                                  (3, 40)))
    res = learn_tube(problem, sets, X_S, first, 3, 3, dist)
    return problem, sets, first, res


def test_error_set_is_robust_positive_invariant(setup):
    _, sets, _, _ = setup
    assert rpi_margin(sets.A_cl, sets.E, sets.W) <= 1e-9
    # independently: every vertex of A_cl E + W (sums of vertices) satisfies E's rows
    VE, VW = sets.E_vertices, vertices(sets.W)
    succ = (VE @ sets.A_cl.T)[:, None] + VW[None]
    H, h = as_h(sets.E)
    assert np.all(succ.reshape(-1, 2) @ H.T <= h + 1e-9)
    # the test can fail: half of E is not invariant
    half = polytope(H, 0.5 * h)
    assert rpi_margin(sets.A_cl, half, sets.W) > 1e-3
    # K is the LQR gain of (I, 10) in the thesis' sign (A - B K stable)
    assert np.max(np.abs(np.linalg.eigvals(sets.A_cl))) < 1


def test_tightened_sets_8_6(setup):
    problem, sets, _, _ = setup
    VE = sets.E_vertices
    # X_bar + E in X: the sum of X_bar's and E's supports equals X's along X's rows (exact)
    HX, hX = as_h(problem.state_set)
    for d, hd in zip(HX, hX):
        assert abs(support(sets.X_bar, d) + np.max(VE @ d) - hd) <= 1e-8
    # U_bar + (-K E) = U along U's rows; Assumption 15: U contains -K E
    HU, hU = as_h(problem.input_set)
    KE = -VE @ sets.K.T
    for d, hd in zip(HU, hU):
        assert abs(support(sets.U_bar, d) + np.max(KE @ d) - hd) <= 1e-8
    assert np.all(np.asarray(problem.input_set.contains(KE)))


@pytest.mark.parametrize("W, match", [
    (box(0.01, 0.1, dim=2), "origin"),
    (polytope(np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]), np.ones(3)), "bounded"),
    (np.ones(2), "Box or Polytope"),
    (box(-0.1, 0.1, dim=3), "dimension"),
])
def test_bad_disturbance_set_is_a_named_error_before_any_lp(setup, monkeypatch, W, match):
    problem = setup[0]

    def no_lp(*a, **k):
        raise AssertionError("an LP was solved")

    monkeypatch.setattr(jlmpc.polytopes, "solve_qp", no_lp)
    with pytest.raises(ValueError, match=f"argument 'W'.*{match}|{match}.*'W'"):
        tube_sets(problem.system, problem.state_set, problem.input_set, W)


def test_first_trajectory_violating_tightened_sets_is_refused(setup, monkeypatch):
    problem, sets, first, _ = setup
    # feasible for X (|x1| <= 15) but not for X_bar = X - E (|x1| <= 14.09): shift by -0.5
    x = np.asarray(first.x).copy()
    x[0] = [-14.5, 2.0]
    x[1] = np.asarray(problem.system.A) @ x[0] + np.asarray(problem.system.B) @ first.u[0]
    bad = Trajectory(x[:2], np.asarray(first.u[:1]))
    assert np.all(np.asarray(problem.state_set.contains(bad.x)))

    def no_solver(*a, **k):
        raise AssertionError("a solver was set up")

    monkeypatch.setattr(jlmpc.tube.loop, "init", no_solver)
    with pytest.raises(ValueError, match="first_trajectory.*tightened|outside E"):
        learn_tube(problem, sets, np.array([-14.5, 2.0]), bad, 3, 1, np.zeros((1, 5, 2)))
    # a nominal start outside x_S - E
    with pytest.raises(ValueError, match="outside E"):
        check_nominal_trajectory(problem, sets, first, X_S + 1.0, 1e-8)


def _qp_cases(setup, ipm: bool):
    """The batched path's QP (facet-form terminal) on the JAX interior point against Clarabel
    (ipm), and the facet form against the thesis' barycentric form (8.13) on Clarabel."""
    problem, sets, _, res = setup
    lmpc = TubeLMPC(problem.system, problem.cost, sets, 3)
    loop = res.loops[-1]
    cases = [(loop.x[0], np.zeros(2), np.zeros(1), True)] + [
        (loop.x[t], loop.xbar[t - 1], loop.ubar[t - 1], False) for t in (1, 4, 8)]
    sols = []
    for facets in (True, False):
        qp, lay, tb = lmpc.qp(nominal_terminal(res.memory, problem.goal, facets=facets))
        L, U = zip(*(tube_bounds(tb, *c, xp=np) for c in cases))
        nz = lay.base.num_variables
        sl = np.r_[0: nz - lay.base.K, nz: nz + 1]     # states, inputs, ubar_{-1}
        rc = [solve_qp(qp.P, qp.q, qp.A, lk, uk, backend="clarabel") for lk, uk in zip(L, U)]
        assert all(r.status == Status.SOLVED for r in rc)
        sols.append([(r.x[sl], r.obj) for r in rc])
        if not (facets and ipm):
            continue
        state = init(IPM(IPMSettings(eps=1e-10, max_iter=80)), jnp.asarray(qp.P),
                     jnp.asarray(qp.A))
        rj = solve_batch(state, jnp.asarray(qp.q), jnp.asarray(np.stack(L)),
                         jnp.asarray(np.stack(U)))
        for k, r in enumerate(rc):
            assert int(rj.status[k]) == Status.SOLVED
            np.testing.assert_allclose(np.asarray(rj.x[k])[sl], r.x[sl], atol=1e-7)
            assert abs(float(rj.obj[k]) - r.obj) <= 1e-9 * abs(r.obj)
    for (xf, of), (xh, oh) in zip(*sols):
        np.testing.assert_allclose(xf, xh, atol=1e-7)
        assert abs(of - oh) <= 1e-9 * abs(oh)


def test_tube_qp_facet_form_equals_barycentric_form(setup):
    _qp_cases(setup, ipm=False)


@pytest.mark.slow
def test_tube_qp_jax_ipm_equals_clarabel(setup):
    _qp_cases(setup, ipm=True)


def test_recursive_feasibility_under_sampled_disturbances(setup):
    problem, sets, _, res = setup
    lmpc = TubeLMPC(problem.system, problem.cost, sets, 3)
    tube = HostTube(lmpc, nominal_terminal(res.memory, problem.goal))
    V = np.asarray(box_vertices(-0.1 * np.ones(2), 0.1 * np.ones(2)))
    rng = np.random.default_rng(1)
    seqs = [V[rng.integers(0, 4, 30)] for _ in range(3)] + [
        np.asarray(box_uniform(jax.random.PRNGKey(2), -0.1 * np.ones(2), 0.1 * np.ones(2),
                               (30,)))] + [np.tile(V[0], (30, 1))]
    for W in seqs:
        lp = host_tube_loop(tube, X_S, W, stop_at_goal=False)
        assert lp.failure is None
        assert np.all(lp.status == Status.SOLVED)
        assert np.all(np.asarray(problem.state_set.contains(lp.x, 1e-9)))
        assert np.all(np.asarray(problem.input_set.contains(lp.u, 1e-9)))
        assert np.all(np.asarray(sets.E.contains(lp.x - lp.xbar, 1e-7)))      # (8.15e)
        # the stored nominal trajectory is feasible for the nominal system (8.17)-(8.18)
        check_nominal_trajectory(problem, sets, lp.nominal, X_S, goal_tol=1e-8)


def test_iteration_cost_non_increasing_and_above_the_optimum(setup):
    problem, sets, _, res = setup
    J = np.asarray(res.iteration_cost)
    assert res.ok and len(J) == 4
    assert np.all(np.diff(J) <= 1e-9 * J[:-1])
    opt = robust_optimum(problem, sets, X_S, N=40)
    # every stored nominal trajectory is feasible for (8.19): J^j >= J*
    assert np.all(J >= opt["dare_terminal"] * (1 - 1e-9))
    assert abs(opt["dare_terminal"] - opt["zero_terminal"]) <= 1e-7 * opt["dare_terminal"]


@pytest.mark.slow
def test_batched_loops_equal_host_loops(setup):
    problem, sets, _, res = setup
    lmpc = TubeLMPC(problem.system, problem.cost, sets, 3)
    term = nominal_terminal(res.memory, problem.goal, facets=True)
    run = batched_tube_loop(lmpc, term, IPMSettings(eps=1e-10, max_iter=80))
    B, T = 3, 30
    W = np.asarray(box_uniform(jax.random.PRNGKey(3), -0.1 * np.ones(2), 0.1 * np.ones(2),
                               (B, T)))
    r = run(np.tile(X_S, (B, 1)), W)
    host = HostTube(lmpc, term)
    for b in range(B):
        lp = host_tube_loop(host, X_S, W[b], stop_at_goal=False)
        assert lp.failure is None and np.all(np.asarray(r.status[b]) == Status.SOLVED)
        # while the nominal state is large the two agree to the QPs' accuracy
        np.testing.assert_allclose(np.asarray(r.x[b, :12]), lp.x[:12], atol=1e-8)
        np.testing.assert_allclose(np.asarray(r.xbar[b, :12]), lp.xbar[:12], atol=1e-8)
        # near the goal (|xbar| ~ 1e-4) the relative tolerances of both solvers leave
        # absolute differences of ~1e-7 (docs/TUBE.md)
        np.testing.assert_allclose(np.asarray(r.x[b]), lp.x, atol=2e-6)
        np.testing.assert_allclose(np.asarray(r.ubar[b]), lp.ubar, atol=2e-6)
