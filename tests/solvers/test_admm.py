"""The JAX ADMM (`backend="jax"`, `ADMM`) against Clarabel (tight) on random MPC-shaped QPs,
plus jit/vmap, warm start, recompilation, implicit gradients and input validation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.solvers import (
    INF,
    JaxQPSettings,
    QPStructure,
    Status,
    init,
    qp_structure,
    solve,
    solve_qp,
)
from tests.solvers.problems import (
    FAMILIES,
    SOLVED,
    clarabel,
    family_problems,
    feasible_di,
    mpc_qp,
    rel_err,
    state_bound_active,
    strictly_complementary,
)

_HULL_GAP = [pytest.mark.slow, pytest.mark.xfail(
    strict=True, reason="known gap: on terminal-hull QPs the ADMM stops at MAX_ITER (4000) "
    "on some problems; see docs/JAX_QP.md")]


# each family in one precision by default, the other with -m slow (CI budget)
@pytest.mark.parametrize("family, dtype", [
    pytest.param("di_N10", np.float64, id="di_N10-float64"),
    pytest.param("rand_n3m2_N5_dense", np.float32, id="rand_n3m2_N5_dense-float32"),
    pytest.param("di_N10", np.float32, id="di_N10-float32", marks=pytest.mark.slow),
    pytest.param("rand_n3m2_N5_dense", np.float64, id="rand_n3m2_N5_dense-float64",
                 marks=pytest.mark.slow),
    pytest.param("di_N4_hull20", np.float64, id="di_N4_hull20-float64", marks=_HULL_GAP),
    pytest.param("di_N4_hull20", np.float32, id="di_N4_hull20-float32", marks=_HULL_GAP)])
def test_matches_clarabel(family, dtype):
    """Objective within 1e-6 (f64) / 1e-3 (f32) relative of Clarabel; statuses agree."""
    tol = 1e-6 if dtype == np.float64 else 1e-3
    probs = family_problems(family, 8)
    n_active = n_infeasible = 0
    for P, q, A, l, u in probs:
        ref = clarabel(P, q, A, l, u)
        r = solve_qp(*(a.astype(dtype) for a in (P, q, A, l, u)), backend="jax")
        assert r.x.dtype == dtype
        if ref.status == Status.PRIMAL_INFEASIBLE:
            n_infeasible += 1
            assert int(r.status) == Status.PRIMAL_INFEASIBLE
            assert np.all(np.isnan(np.asarray(r.x)))
            continue
        assert ref.status == Status.SOLVED
        assert int(r.status) in SOLVED, (int(r.status), int(r.iterations))
        assert rel_err(r.obj, ref.obj) <= tol, (float(r.obj), ref.obj)
        N = FAMILIES[family]["N"]
        n = FAMILIES[family].get("n", 2)
        n_active += state_bound_active(P, A, l, u, ref.x, N, n)
    assert n_infeasible >= 1
    assert n_active >= 1  # state bounds are active in part of the set


def test_dual_infeasible_matches_clarabel():
    """An unbounded LP/QP: min -x1 with x1 free (P = 0 on it)."""
    P = np.diag([1.0, 0.0])
    q = np.array([1.0, -1.0])
    A = np.array([[1.0, 0.0], [1.0, 1.0]])
    l = np.array([-1.0, -INF])
    u = np.array([1.0, INF])
    ref = clarabel(P, q, A, l, u)
    r = solve_qp(P, q, A, l, u, backend="jax")
    assert ref.status == Status.DUAL_INFEASIBLE
    assert int(r.status) == Status.DUAL_INFEASIBLE


@pytest.mark.slow  # a strict xfail of a known gap, ~16 s (CI budget), as _HULL_GAP's
@pytest.mark.xfail(strict=True, reason="known gap: on terminal-hull QPs (LP-like, lambda not "
                   "unique) polishing is rejected and ADMM at eps 1e-6 gives ~1e-5 objective error")
def test_structure_exploited_on_hull_and_matches_dense():
    """The hull multipliers are eliminated (kept block small) and the structured and
    dense linear algebra give the same solution."""
    P, q, A, l, u = mpc_qp(np.random.default_rng(5), N=4, K=20)
    st = qp_structure(P, A)
    assert st.n2 >= 20 and st.mg <= 2 * 4 + 3 + 2
    rs = solve_qp(P, q, A, l, u, backend="jax", structure=st)
    rd = solve_qp(P, q, A, l, u, backend="jax",
                  structure=QPStructure.dense(P.shape[0], A.shape[0]))
    ref = clarabel(P, q, A, l, u)
    assert int(rs.status) == int(rd.status) == Status.SOLVED
    assert rel_err(rs.obj, ref.obj) < 1e-6 and rel_err(rd.obj, ref.obj) < 1e-6
    nxu = 2 * 5 + 4  # states and inputs are unique (P > 0 on them); lambda may not be
    np.testing.assert_allclose(rs.x[:nxu], ref.x[:nxu], atol=1e-4)
    np.testing.assert_allclose(rd.x[:nxu], ref.x[:nxu], atol=1e-4)


@pytest.mark.slow  # ~30 s on 2 cores; test_vmap_over_P_A_equals_loop stays in the default run
def test_vmap_shared_factor_equals_loop():
    """vmap over (q, l, u) with one shared factor equals a Python loop of solves."""
    (P, q, A, l, u), _ = feasible_di(1)
    s = JaxQPSettings()
    f = init("jax", P, A, l, u, settings=s)
    rng = np.random.default_rng(0)
    B = 6
    x0s = rng.uniform(-1.0, 1.0, (B, 2))
    L = np.tile(l, (B, 1))
    U = np.tile(u, (B, 1))
    L[:, :2] = U[:, :2] = x0s
    Q = q + 0.1 * rng.standard_normal((B, q.size))
    batched = jax.jit(jax.vmap(solve, in_axes=(None, 0, 0, 0)))(f, Q, L, U)
    for b in range(B):
        one = solve(f, Q[b], L[b], U[b])
        assert int(one.status) == int(batched.status[b])
        assert int(one.iterations) == int(batched.iterations[b])
        np.testing.assert_allclose(batched.x[b], one.x, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(batched.obj[b], one.obj, rtol=1e-9, atol=1e-10)


def test_vmap_over_P_A_equals_loop():
    """solve_qp with a batch axis on P, q, A, l, u (numbers differ) equals a loop."""
    probs = [feasible_di(s, N=5)[0] for s in (1, 2, 3)]
    P, q, A, l, u = (np.stack(a) for a in zip(*probs))
    P = P * np.array([1.0, 2.0, 0.5])[:, None, None]
    A = A.copy()
    A[:, 2:4, :] *= np.array([1.0, 1.1, 0.9])[:, None, None]  # dynamics rows differ
    res = solve_qp(P, q, A, l, u, backend="jax")
    assert res.x.shape == (3, q.shape[1]) and res.status.shape == (3,)
    for b in range(3):
        ref = clarabel(P[b], q[b], A[b], l[b], u[b])
        one = solve_qp(P[b], q[b], A[b], l[b], u[b], backend="jax")
        assert int(one.status) == int(res.status[b]) == int(ref.status)
        if ref.status == Status.SOLVED:
            np.testing.assert_allclose(res.x[b], one.x, rtol=1e-8, atol=1e-9)
            assert rel_err(res.obj[b], ref.obj) < 1e-6


def test_warm_start_reduces_iterations():
    """From the solution itself: one check interval. For a nearby problem (fixed rho, so
    the factor and rho are those the warm start was computed with): fewer iterations."""
    (P, q, A, l, u), _ = feasible_di(1)
    s = JaxQPSettings(rho_rule="fixed")
    cold = solve_qp(P, q, A, l, u, backend="jax", settings=s)
    same = solve_qp(P, q, A, l, u, backend="jax", settings=s, x0=cold.x, y0=cold.y)
    assert int(same.iterations) <= s.check_every < int(cold.iterations)
    l2, u2 = l.copy(), u.copy()
    l2[:2] += 0.01
    u2[:2] += 0.01
    cold2 = solve_qp(P, q, A, l2, u2, backend="jax", settings=s)
    warm2 = solve_qp(P, q, A, l2, u2, backend="jax", settings=s, x0=cold.x,
                     y0=cold.y)
    assert int(cold2.status) == int(warm2.status) == Status.SOLVED
    assert int(warm2.iterations) < int(cold2.iterations)
    assert rel_err(warm2.obj, cold2.obj) < 1e-8


def test_no_retrace_under_jit_on_new_numbers():
    (P, q, A, l, u), _ = feasible_di(1)
    traces = []

    @jax.jit
    def f(q, l, u):
        traces.append(1)  # Python side effect: runs only when traced
        return solve_qp(P, q, A, l, u, backend="jax").obj

    o1 = f(q, l, u)
    l2, u2 = l.copy(), u.copy()
    l2[:2] = u2[:2] = [0.3, -0.2]
    o2 = f(q * 1.5, l2, u2)
    assert len(traces) == 1
    assert np.isfinite(o1) and np.isfinite(o2) and float(o1) != float(o2)


@pytest.mark.slow
def test_gradients_match_finite_differences():
    """d obj and d (c'x) w.r.t. q, P, A, l, u vs central differences (float64)."""
    for seed in range(1, 40):
        (P, q, A, l, u), ref = feasible_di(seed, N=6, x_ref=np.array([4.0, 0.0]), xmax=3.0)
        if strictly_complementary(P, q, A, l, u, ref):
            break
    else:
        raise AssertionError("no strictly complementary problem found")
    s = JaxQPSettings(eps_abs=1e-10, eps_rel=1e-10)
    assert np.any(np.abs(ref.y[2 + 12:]) > 1e-5)  # some inequality is active
    cvec = np.random.default_rng(0).standard_normal(q.size)

    def outs(P, q, A, l, u):
        r = solve_qp(P, q, A, l, u, backend="jax", settings=s, check=False)
        return r.obj, cvec @ r.x

    def fd(fun, arg, direction, h=1e-5):
        a = fun(arg + h * direction)
        b = fun(arg - h * direction)
        return [(x - y) / (2 * h) for x, y in zip(a, b)]

    args = [jnp.asarray(a) for a in (P, q, A, l, u)]
    rng = np.random.default_rng(1)
    for k, name in enumerate("PqAlu"):
        d = np.zeros_like(np.asarray(args[k]))
        if name == "P":  # symmetric perturbation of the stage-cost blocks
            d[:2, :2] = [[1.0, 0.3], [0.3, 0.5]]
            d[14, 14] = 1.0
        elif name == "q":
            d = rng.standard_normal(d.shape)
        elif name == "A":  # a dynamics coefficient (B entry) and an input-row entry
            d[2 + 1, 14] = 1.0
            d[3, 0] = 0.5
        else:  # the initial state rows and some finite bounds
            d[:2] = [0.7, -0.4]
            fin = np.abs(np.asarray(args[k])) < INF
            d[2 + 12:] = np.where(fin[2 + 12:], rng.standard_normal(d.size - 14), 0.0)
        other = None
        if name in "lu":
            other = 4 if name == "l" else 3   # the other bound (args: P q A l u)
            d_eq = np.zeros_like(d)
            d_eq[:2] = d[:2]  # x0 rows: l = u move together

        def fun(v, k=k, other=other):
            a = list(args)
            a[k] = v
            if other is not None:  # keep equality rows equal
                a[other] = a[other] + jnp.where(np.arange(v.size) < 2, v - args[k], 0.0)
            return outs(*a)

        num = fd(fun, args[k], d)
        for j in range(2):
            def scalar(v, k=k, j=j):
                return fun(v)[j]
            g = jax.grad(scalar)(args[k])
            ana = float(jnp.sum(g * d))
            assert abs(ana - num[j]) <= 1e-5 * max(1.0, abs(num[j])), (name, j, ana, num[j])


@pytest.mark.slow  # ~20 s on 2 cores (CI budget): the ADMM's gradients are checked against
# central differences by default in test_adjoint.py
def test_saturated_input_has_zero_sensitivity():
    """An input at its bound does not move with a small change of the initial state, while
    the unsaturated predicted states do."""
    s = JaxQPSettings(eps_abs=1e-10, eps_rel=1e-10)
    for seed in range(1, 40):
        rng = np.random.default_rng(seed)
        P, q, A, l, u = mpc_qp(rng, N=8, x0=np.array([3.0, 1.0]), xmax=10.0, umax=0.5)
        ref = clarabel(P, q, A, l, u)
        iu0 = 2 * 9
        if ref.status == Status.SOLVED and abs(abs(ref.x[iu0]) - 0.5) < 1e-9 \
                and strictly_complementary(P, q, A, l, u, ref):
            break
    else:
        raise AssertionError("no problem with a strictly saturated first input")

    def first_input(x0):
        lj = jnp.asarray(l).at[:2].set(x0)
        uj = jnp.asarray(u).at[:2].set(x0)
        return solve_qp(P, q, A, lj, uj, backend="jax", settings=s, check=False).x

    x0 = jnp.array([3.0, 1.0])
    J = jax.jacobian(first_input)(x0)
    assert np.all(np.abs(J[iu0]) < 1e-8)
    assert np.abs(J[2 * 3]).max() > 1e-3  # x_3 does depend on x0
    h = 1e-4
    fd = (first_input(x0 + h * jnp.array([1.0, 0])) - first_input(x0 - h * jnp.array([1.0, 0])))
    np.testing.assert_allclose(J[:, 0], fd / (2 * h), atol=1e-5)


@pytest.mark.parametrize("bad, match", [
    (dict(q=np.zeros((2, 2, 2))), "'q'"),
    (dict(q=np.zeros(5)), "'P'"),  # nz is read from q
    (dict(P=np.zeros((3, 3))), "'P'"),
    (dict(A=np.zeros((4, 4))), "'A'"),
    (dict(l=np.zeros((3, 3, 3))), "'l'"),
    (dict(u=np.zeros((2, 3, 4))), "'u'"),
    (dict(settings="fast"), "'settings'"),
    (dict(P=np.array([[1.0, 1.0], [0.0, 1.0]])), "'P'"),
    (dict(l=np.array([1.0, 0.0, 0.0]), u=np.array([0.0, 1.0, 1.0])), "'l'"),
])
def test_bad_input_raises_value_error(bad, match):
    args = dict(P=np.eye(2), q=np.zeros(2), A=np.vstack([np.eye(2), np.ones((1, 2))]),
                l=-np.ones(3), u=np.ones(3))
    args.update(bad)
    with pytest.raises(ValueError, match=match):
        solve_qp(**args, backend="jax")


def test_settings_validation():
    with pytest.raises(ValueError, match="'rho_rule'"):
        JaxQPSettings(rho_rule="magic")
    with pytest.raises(ValueError, match="'max_iter'"):
        JaxQPSettings(max_iter=0)


@pytest.mark.slow  # a strict xfail of a known gap, ~11 s (CI budget), as _HULL_GAP's
@pytest.mark.xfail(strict=True, reason="known gap: hull QPs reach ~1e-5 (not 1e-6) objective "
                   "accuracy; see docs/JAX_QP.md")
def test_ftocp_hull_through_bridge():
    """The library's FTOCP builder with a terminal hull, through solve_qp(backend="jax")."""
    ftocp = pytest.importorskip("jlmpc.ftocp")
    from jlmpc.costs import quadratic_cost
    from jlmpc.sets import box

    rng = np.random.default_rng(0)
    K = 40
    pts = rng.uniform(-1.0, 1.0, (K, 2))
    pts[0] = 0.0
    term = ftocp.TerminalHull(points=pts, values=rng.uniform(0, 5, K) + (pts ** 2).sum(1),
                              mask=np.arange(K) < 30)
    dyn = (np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]]))
    qp, lay = ftocp.build_ftocp(dyn, quadratic_cost(np.eye(2), np.eye(1)),
                                box([-5.0, -5.0], [5.0, 5.0]), box([-1.0], [1.0]), 6,
                                np.array([2.0, -1.0]), term)
    qp = ftocp.to_numpy(qp)
    ref = clarabel(*qp)
    res = solve_qp(*qp, backend="jax")
    assert ref.status == Status.SOLVED and int(res.status) == Status.SOLVED
    assert rel_err(res.obj, ref.obj) < 1e-6
    assert qp_structure(qp.P, qp.A).n2 >= K
