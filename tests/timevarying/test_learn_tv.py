"""Chapter 5 policies on the thesis' examples (small versions), the hull FTOCP (5.15) solved by
the toolkit's SQP (jlmpc.nlp) against IPOPT,
and the experiments through the CLI (slow)."""


import numpy as np
import pytest

from jlmpc.examples import (
    dubins_obstacle,
    dubins_racing,
    racing_first_trajectory,
)
from jlmpc.examples import min_time_double_integrator as double_integrator
from jlmpc.examples import (
    min_time_double_integrator_first_trajectory as double_integrator_first_trajectory,
)
from jlmpc.examples import tv_dubins_first_trajectory as dubins_first_trajectory
from jlmpc.nlp import NLPStatus
from jlmpc.timevarying import TVLMPC, compact, learn_tv, solve_hull, tv_safe_set
from jlmpc.timevarying.memory_helpers import memory_from


def _check_closed_loops(problem, res, strict_decrease=False):
    for r in res.iterations:
        assert r.ok, r.message
        for k in range(len(r.u)):                      # the plant, inputs in U
            np.testing.assert_allclose(problem.step_np(r.x[k], r.u[k]), r.x[k + 1], atol=1e-12)
            assert np.all(r.u[k] >= np.asarray(problem.u_lo) - 1e-9)
            assert np.all(r.u[k] <= np.asarray(problem.u_hi) + 1e-9)
        c = np.asarray(r.cost)          # the LMPC cost never increases; for the MI LMPC it
        assert np.all(np.diff(c) <= 1e-6), c    # drops by >= 1 per step (Proposition 2)
        if strict_decrease:
            assert np.all(np.diff(c) <= -1 + 1e-6), c
    assert res.monotone and not res.failures, res.failures


def test_relaxed_lmpc_double_integrator_reaches_14_steps():
    p = double_integrator()
    x, u = double_integrator_first_trajectory(p)
    res = learn_tv(TVLMPC(p, N=4, P=50, num_iterations=4, relaxed=True), x, u, 3)
    _check_closed_loops(p, res)
    assert res.steps[0] == 81 and res.steps[-1] == 14
    v = np.concatenate([r.x[:, 1] for r in res.iterations])
    assert np.all(v >= -1e-9) and np.all(v <= 4.0 + 1e-9)


@pytest.mark.slow  # ~40 s; the double-integrator test covers the relaxed LMPC in the default run
def test_relaxed_lmpc_racing_improves_and_stays_in_the_lane():
    p = dubins_racing()
    x, u = racing_first_trajectory(p)
    res = learn_tv(TVLMPC(p, N=4, P=50, num_iterations=4, relaxed=True), x, u, 3)
    _check_closed_loops(p, res)
    assert res.steps[0] == 100 and res.steps[-1] < 20
    for r in res.iterations:
        assert np.all(np.abs(r.x[:, 1]) <= 2.0 + 1e-8) and np.all(r.x[:, 2] >= -1e-8)
        lo, hi = np.asarray(p.goal.lo), np.asarray(p.goal.hi)
        assert np.all(r.x[-1] >= lo - 1e-6) and np.all(r.x[-1] <= hi + 1e-6)


@pytest.mark.slow  # ~20 s; the progress test below covers the same policy and checks
def test_mixed_integer_lmpc_obstacle_improves_and_avoids_the_ellipse():
    p = dubins_obstacle()
    x, u = dubins_first_trajectory(p)
    res = learn_tv(TVLMPC(p, N=6, P=8, num_iterations=1), x, u, 2)
    _check_closed_loops(p, res, strict_decrease=True)
    assert res.steps[0] == 39 and res.steps[1] < 39 and res.steps[2] <= res.steps[1]
    for r in res.iterations:
        ell = (r.x[:, 0] - 27) ** 2 / 64 + (r.x[:, 1] + 1) ** 2 / 36
        assert np.all(ell >= 1 - 1e-8)
        np.testing.assert_allclose(r.x[-1], [54, 0, 0], atol=1e-6)


def test_mixed_integer_lmpc_obstacle_progress_tie_breaker_reaches_16():
    # TVLMPC(progress=...): the chosen candidate re-solved by the SQP with progress *
    # sum |x_k - x_F|^2, kept only if it passes the LM certificate (docs/TIME_VARYING.md);
    # the plain policy stays at 17 on this configuration (39, 32, 25, 17)
    with pytest.raises(ValueError, match="progress"):
        TVLMPC(dubins_obstacle(), N=6, P=8, num_iterations=1, progress=-1.0)
    p = dubins_obstacle()
    x, u = dubins_first_trajectory(p)
    res = learn_tv(TVLMPC(p, N=6, P=8, num_iterations=1, progress=1e-2), x, u, 3)
    _check_closed_loops(p, res, strict_decrease=True)
    for r in res.iterations:
        ell = (r.x[:, 0] - 27) ** 2 / 64 + (r.x[:, 1] + 1) ** 2 / 36
        assert np.all(ell >= 1 - 1e-8)
        np.testing.assert_allclose(r.x[-1], [54, 0, 0], atol=1e-6)
    assert res.steps == [39, 29, 17, 16], res.steps


def test_hull_sqp_matches_ipopt():
    ca = pytest.importorskip("casadi")
    p = dubins_racing()
    x, u = racing_first_trajectory(p)
    mem = memory_from(p, [(x, u)])
    rng = np.random.default_rng(0)
    N = 4
    for t in (0, 10, 40):
        ss = compact(tv_safe_set(mem, t + N, 25, 1, p.goal))
        xt = x[t] + np.array([0.0, rng.uniform(-0.3, 0.3), 0.0])
        ours = solve_hull(p, N, xt, ss.points, ss.values, u[t:t + N])
        assert ours.status == NLPStatus.CONVERGED and ours.violation <= 1e-7
        assert ours.w.shape == (len(ss.values),) and ours.w.min() >= -1e-9
        np.testing.assert_allclose(ours.x[-1], ss.points.T @ ours.w, atol=1e-7)
        # the same NLP in CasADi/IPOPT
        K = len(ss.values)
        opti = ca.Opti()
        U = opti.variable(N, 2)
        lam = opti.variable(K)
        xk = ca.DM(xt)
        for k in range(N):
            s, e, v = xk[0], xk[1], xk[2]
            th = U[k, 0] - s / 10.0
            xk = ca.vertcat(s + 0.5 * v * ca.cos(th) / (1 - e / 10.0), e + 0.5 * v * ca.sin(th),
                            v + 0.5 * U[k, 1])
            if k > 0 or xt[2] > 0:       # from rest, x_1 is a constant
                opti.subject_to(opti.bounded(-2, xk[1], 2))
                opti.subject_to(xk[2] >= 0)
        opti.subject_to(xk == ca.mtimes(ca.DM(ss.points.T), lam))
        opti.subject_to(ca.sum1(lam) == 1)
        opti.subject_to(lam >= 0)
        opti.subject_to(opti.bounded(-2, U[:, 0], 2))
        opti.subject_to(opti.bounded(-1, U[:, 1], 1))
        opti.minimize(ca.dot(ca.DM(ss.values), lam))
        opti.set_initial(U, u[t:t + N])
        opti.set_initial(lam, np.full(K, 1.0 / K))
        opti.solver("ipopt", {"print_time": 0}, {"print_level": 0, "sb": "yes", "tol": 1e-10})
        ref = float(opti.solve().value(opti.f))
        assert abs(ours.objective - ref) <= 1e-5 * (1 + abs(ref)), (t, ours.objective, ref)


def test_an_iteration_needs_a_stored_trajectory():
    """run_tv_iteration on an empty memory is a clear error (not a closed loop of -1 steps),
    and T^{j,*} it uses is `best_time`'s (the shortest stored iteration)."""
    from jlmpc.memory import empty_memory
    from jlmpc.timevarying import best_time, run_tv_iteration

    p = double_integrator()
    pol = TVLMPC(p, N=4, P=50, num_iterations=4, relaxed=True)
    with pytest.raises(ValueError, match="run_tv_iteration: argument 'memory' holds no"):
        run_tv_iteration(pol, empty_memory(3, 40, p.n, p.m))
    x, u = double_integrator_first_trajectory(p)
    mem = memory_from(p, [(x, u)], capacity=3)
    r = run_tv_iteration(pol, mem)
    assert len(r.u) <= int(best_time(mem))          # no longer than the best stored iteration
