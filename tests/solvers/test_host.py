"""Host solvers (OSQP, Clarabel, Fallback): OSQP against Clarabel (tight) with KKT residuals,
statuses, persistent sessions (set up once, values updated, the fixed-pattern path), warm
starts and the fallback."""

import numpy as np
import pytest
import scipy.sparse as sp

from jlmpc.solvers import (
    OSQP,
    Clarabel,
    Fallback,
    OSQPSettings,
    Status,
    init,
    solve,
    solve_qp,
    update,
    usable,
)
from tests.solvers.problems import kkt_residuals, random_qp


@pytest.mark.parametrize("seed", range(12))
def test_osqp_matches_clarabel_on_random_qps(seed):
    rng = np.random.default_rng(seed)
    P, q, A, l, u = random_qp(rng)
    ref = solve_qp(P, q, A, l, u, backend="clarabel")
    res = solve_qp(P, q, A, l, u, backend="osqp")
    assert ref.status == Status.SOLVED and res.status == Status.SOLVED
    assert abs(res.obj - ref.obj) <= 1e-6 * max(1.0, abs(ref.obj))
    for r in (ref, res):
        stat, prim, comp = kkt_residuals(P, q, A, l, u, r.x, r.y)
        assert stat < 1e-6 and prim < 1e-6 and comp < 1e-6
        assert r.stats.prim_res < 1e-6 and r.stats.iterations == r.iterations > 0
    np.testing.assert_allclose(res.x, ref.x, atol=1e-6)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-5)


@pytest.mark.parametrize("backend", ["osqp", "clarabel"])
def test_infeasible_is_a_status_not_an_exception(backend):
    P, q, A, l, u = random_qp(np.random.default_rng(3), feasible=False)
    res = solve_qp(P, q, A, l, u, backend=backend)
    assert res.status == Status.PRIMAL_INFEASIBLE and not usable(res.status)
    assert np.isnan(res.x).all() and np.isnan(res.obj)
    assert "infeasible" in res.message


@pytest.mark.parametrize("backend", ["osqp", "clarabel"])
def test_unbounded_lp_is_dual_infeasible(backend):
    P = np.zeros((2, 2))
    res = solve_qp(P, np.array([-1.0, 0.0]), np.eye(2), np.array([0.0, 0.0]),
                   np.array([np.inf, 1.0]), backend=backend)
    assert res.status == Status.DUAL_INFEASIBLE


def test_persistent_osqp_session_updates_without_setup():
    rng = np.random.default_rng(0)
    P, q, A, l, u = random_qp(rng)
    state = init("osqp", P, A)
    for k in range(5):
        res = solve(state, q + 0.1 * k, l, u)
        ref = solve_qp(P, q + 0.1 * k, A, l, u, backend="clarabel")
        assert abs(res.obj - ref.obj) <= 1e-6 * max(1.0, abs(ref.obj))
    assert state.session.setups == 1
    same = update(state, A=A.copy())        # same pattern, new values object: no set-up
    solve(same, q, l, u)
    assert state.session.setups == 1
    A2 = A.copy()
    A2[0, 0] = 0.0                          # the pattern changes: set up again
    solve(update(state, A=A2), q, l, u)
    assert state.session.setups == 2


@pytest.mark.parametrize("solver", [OSQP(OSQPSettings(eps_abs=1e-8, eps_rel=1e-8)), Clarabel()],
                         ids=["osqp", "clarabel"])
def test_fixed_pattern_values_path_equals_a_fresh_solve(solver):
    """The fixed-pattern path (CSC pattern set up once, only the values A_data sent) gives the
    solution of a fresh solve of the QP with those values, and sets up once (OSQP)."""
    rng = np.random.default_rng(5)
    P, q, A, l, u = random_qp(rng)
    pattern = sp.csc_matrix(np.where(A != 0, 1.0, 0.0))
    state = init(solver, sp.csc_matrix(P), pattern)
    for k in range(4):
        Ak = A * (1.0 + 0.05 * k)
        state = update(state, A_data=sp.csc_matrix(Ak).data)
        res = solve(state, q, l, u)
        ref = solve_qp(P, q, Ak, l, u, backend="clarabel")
        assert res.status == ref.status == Status.SOLVED
        np.testing.assert_allclose(res.x, ref.x, atol=1e-6)
    again = solve(state, q, l, u)           # no new values: the latest ones are kept
    np.testing.assert_allclose(again.x, res.x, atol=1e-6)
    if isinstance(solver, OSQP):
        assert state.session.setups == 1
    with pytest.raises(ValueError, match="'A_data'"):
        update(state, A_data=np.zeros(3))


def test_warm_start_reduces_osqp_iterations():
    rng = np.random.default_rng(1)
    P, q, A, l, u = random_qp(rng, nz=30, nc=40)
    state = init(OSQP(OSQPSettings(eps_abs=1e-6, eps_rel=1e-6, refine_eps=None)), P, A)
    cold = solve(state, q, l, u, x0=np.zeros(q.size), y0=np.zeros(l.size))
    warm = solve(state, q + 1e-4, l, u, x0=cold.x, y0=cold.y)
    assert warm.iterations < cold.iterations


def test_fallback_solves_what_the_first_solver_does_not():
    """OSQP capped at 1 iteration is not usable; the fallback (Clarabel) solves the same QP,
    counts it, and sums the iterations."""
    rng = np.random.default_rng(2)
    P, q, A, l, u = random_qp(rng)
    weak = OSQP(OSQPSettings(max_iter=1, polishing=False, refine_eps=None))
    state = init(Fallback(weak, Clarabel()), P, A)
    res = solve(state, q, l, u)
    ref = solve_qp(P, q, A, l, u, backend="clarabel")
    assert res.status == Status.SOLVED and state.session.fallbacks == 1
    np.testing.assert_allclose(res.x, ref.x, atol=1e-8)
    assert res.iterations == 1 + ref.iterations
    with pytest.raises(ValueError, match="host solver"):
        Fallback(weak, object())


def test_fallback_retries_only_the_statuses_it_is_told():
    """retry=(NUMERICAL_ERROR,): OSQP capped at 1 iteration ends MAX_ITER, which is returned as
    is (no second solve); with retry=(MAX_ITER,) Clarabel solves it."""
    rng = np.random.default_rng(2)
    P, q, A, l, u = random_qp(rng)
    weak = OSQP(OSQPSettings(max_iter=1, polishing=False, refine_eps=None))
    kept = init(Fallback(weak, Clarabel(), retry=(Status.NUMERICAL_ERROR,)), P, A)
    assert solve(kept, q, l, u).status == Status.MAX_ITER and kept.session.fallbacks == 0
    tried = init(Fallback(weak, Clarabel(), retry=(Status.MAX_ITER,)), P, A)
    assert solve(tried, q, l, u).status == Status.SOLVED and tried.session.fallbacks == 1
