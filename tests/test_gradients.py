"""Differentiable closed loops (jlmpc.gradients) and the forward-mode adjoint ImplicitKKTJVP:
every derivative against central finite differences (float64) on random constrained cases;
forward = reverse mode; vmap of grad = a loop of grads; the valid mask on an infeasible
member; float32; the smoothed derivative; QP derivatives against qpax (dev dependency) and
against the reverse-only ImplicitKKT. The closed-loop tests compile a solver inside a scan
under grad (~10-70 s each on this 2-core CPU): marked slow, as the QP-level ones (one
compilation per random case); the bad-input checks run by default."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc import gradients as gr
from jlmpc.costs import quadratic_cost
from jlmpc.ftocp import build_ftocp
from jlmpc.policies import MPC
from jlmpc.sets import box
from jlmpc.solvers import (
    ADMM,
    IPM,
    Clarabel,
    ImplicitKKT,
    ImplicitKKTJVP,
    IPMSettings,
    JaxQPSettings,
    Status,
    init,
    solve,
)
from jlmpc.systems import linear_system
from jlmpc.terminals import TerminalHull
from tests.solvers.problems import random_qp

QP_SOLVERS = {
    "admm": ADMM(JaxQPSettings(eps_abs=1e-11, eps_rel=1e-11, rho_rule="adaptive")),
    "ipm": IPM(IPMSettings(eps=1e-12)),
}
BACKENDS = {
    "jax": ("jax", JaxQPSettings(eps_abs=1e-10, eps_rel=1e-10)),
    "jax-ipm": ("jax-ipm", IPMSettings(eps=1e-12)),
}


def _tree_dot(a, b):
    return sum(jnp.vdot(x, y) for x, y in zip(jax.tree_util.tree_leaves(a),
                                             jax.tree_util.tree_leaves(b)))


def _axpy(h, d, p):
    return jax.tree_util.tree_map(lambda x, y: x + h * y, p, d)


# ----------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("backend", ["osqp", "clarabel", Clarabel()])
def test_host_backends_are_refused_before_tracing(backend):
    dyn = linear_system(np.eye(2), np.ones((2, 1)))
    mpc = MPC(dyn, quadratic_cost(np.eye(2), np.eye(1)), box(-1.0, 1.0, dim=2),
              box(-1.0, 1.0, dim=1), 2)
    with pytest.raises(ValueError, match=r"'jax', 'jax-ipm'") as e:
        gr.mpc_loop(mpc, 3, backend=backend)
    assert "backend" in str(e.value)
    with pytest.raises(ValueError, match="steps"):
        gr.mpc_loop(mpc, 0)
    with pytest.raises(ValueError, match="smoothing"):
        gr.mpc_loop(mpc, 3, smoothing=-1.0)


# ----------------------------------------------------------------------------- one QP

def _qp_case(seed):
    rng = np.random.default_rng(seed)
    P, q, A, l, u = random_qp(rng, nz=6, nc=9)
    return tuple(jnp.asarray(a) for a in (P, q, A, l, u)), rng


def _directions(rng, P, q, A, l, u):
    dP = rng.standard_normal(P.shape)
    dP = dP + dP.T
    dl, du = rng.standard_normal(l.shape), rng.standard_normal(u.shape)
    eq = np.asarray(l == u)
    dl[eq] = du[eq]                      # keep the equalities equalities
    dl[~np.isfinite(np.asarray(l))] = 0.0
    du[~np.isfinite(np.asarray(u))] = 0.0
    return tuple(jnp.asarray(a) for a in (dP, rng.standard_normal(q.shape),
                                          rng.standard_normal(A.shape), dl, du))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(QP_SOLVERS))
def test_qp_jvp_equals_vjp_and_finite_differences(name):
    """x(P, q, A, l, u) of random QPs with active rows: jvp (ImplicitKKTJVP) = central
    differences (1e-5 relative) = the transposed map (its grad) = ImplicitKKT's VJP."""
    solver = QP_SOLVERS[name]
    for seed in range(2):
        data, rng = _qp_case(seed)
        c = jnp.asarray(rng.standard_normal(data[1].shape))

        def f(P, q, A, l, u, adjoint, c=c):
            sg = jax.lax.stop_gradient
            st = init(solver, sg(P), sg(A), sg(l), sg(u), sg(q))
            st = dataclasses.replace(st, data=dataclasses.replace(st.data, P=P, A=A))
            r = solve(st, q, l, u, adjoint=adjoint)
            return c @ r.x + r.obj, r.status, r.y

        fj = jax.jit(lambda *a: f(*a, ImplicitKKTJVP())[0])
        out, status, y = f(*data, ImplicitKKTJVP())
        assert int(status) == Status.SOLVED
        assert np.any(np.abs(np.asarray(y)[2:]) > 1e-6)     # some inequality is active
        d = _directions(rng, *data)
        _, tangent = jax.jvp(fj, data, d)
        h = 1e-6
        num = (fj(*(a + h * b for a, b in zip(data, d)))
               - fj(*(a - h * b for a, b in zip(data, d)))) / (2 * h)
        np.testing.assert_allclose(tangent, num, rtol=1e-5, atol=1e-7, err_msg=f"{name} {seed}")
        g_jvp = jax.grad(fj, argnums=(0, 1, 2, 3, 4))(*data)
        g_vjp = jax.grad(lambda *a: f(*a, ImplicitKKT())[0], argnums=(0, 1, 2, 3, 4))(*data)
        sym = (g_jvp[0] + g_jvp[0].T) / 2, *g_jvp[1:]   # a symmetric P: its symmetric part
        for a, b in zip(sym, g_vjp):
            np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(_tree_dot(g_jvp, d), tangent, rtol=1e-9)


@pytest.mark.slow
def test_qp_gradients_match_qpax():
    """Against qpax (an interior point differentiating its relaxed KKT system, here at a
    tiny target_kappa): d(c'x)/d(q, P, inequality bounds) on random inequality QPs."""
    qpax = pytest.importorskip("qpax")
    for seed in range(2):
        rng = np.random.default_rng(10 + seed)
        nz, p = 5, 8
        M = rng.standard_normal((nz, nz))
        P = jnp.asarray(M @ M.T + 0.1 * np.eye(nz))
        q = jnp.asarray(rng.standard_normal(nz))
        G = jnp.asarray(rng.standard_normal((p, nz)))
        h = jnp.asarray(rng.uniform(0.1, 1.0, p))
        c = jnp.asarray(rng.standard_normal(nz))
        Ae, be = jnp.zeros((0, nz)), jnp.zeros((0,))

        def ours(P, q, G, h, c=c, p=p):
            st = init(QP_SOLVERS["ipm"], jax.lax.stop_gradient(P), jax.lax.stop_gradient(G))
            st = dataclasses.replace(st, data=dataclasses.replace(st.data, P=P, A=G))
            r = solve(st, q, jnp.full((p,), -1e20), h, adjoint=ImplicitKKTJVP())
            return c @ r.x

        def theirs(P, q, G, h, c=c, Ae=Ae, be=be):
            return c @ qpax.solve_qp_primal(P, q, Ae, be, G, h, solver_tol=1e-12,
                                            target_kappa=1e-10)

        ga = jax.grad(ours, argnums=(0, 1, 3))(P, q, G, h)
        with jax.numpy_dtype_promotion("standard"), jax.numpy_rank_promotion("allow"):
            # qpax relies on implicit promotion (the suite makes it strict)
            gb = jax.grad(theirs, argnums=(0, 1, 3))(P, q, G, h)
        for a, b, nm in zip(ga, gb, ("P", "q", "h")):
            scale = np.abs(np.asarray(b)).max()
            np.testing.assert_allclose(np.asarray(a) + np.asarray(a).T if nm == "P" else a,
                                       np.asarray(b) + np.asarray(b).T if nm == "P" else b,
                                       rtol=0, atol=1e-5 * max(scale, 1.0),
                                       err_msg=f"seed {seed} {nm}")


# ----------------------------------------------------------------------------- closed loops

def _case(seed, N=4):
    """A double integrator with a tight velocity bound and input bound, from initial states
    where both are active along the loop."""
    rng = np.random.default_rng(seed)
    vmax, umax = rng.uniform(1.0, 1.4), rng.uniform(0.6, 1.0)
    sysm = linear_system(np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]]))
    cost = quadratic_cost(np.diag(rng.uniform(0.5, 2.0, 2)), rng.uniform(0.5, 2.0, (1, 1)))
    mpc = MPC(sysm, cost, box(np.array([-20.0, -vmax]), np.array([20.0, vmax])),
              box(-umax, umax, dim=1), N)
    X0 = np.stack([np.array([rng.uniform(-12, -8), rng.uniform(-0.5, 0.5)]),
                   np.array([rng.uniform(6, 9), rng.uniform(-0.5, 0.5)])])
    return mpc, jnp.asarray(X0), vmax, umax


def _param_direction(rng, p):
    d = jax.tree_util.tree_map(lambda a: jnp.asarray(rng.standard_normal(np.shape(a))), p)
    return d._replace(Q=d.Q + d.Q.T, R=d.R + d.R.T)


@pytest.mark.slow
@pytest.mark.parametrize("backend", list(BACKENDS))
def test_closed_loop_gradient_matches_finite_differences(backend):
    """d(closed-loop cost)/d(Q, R, terminal scale, A, B), /d(x0) and /d(disturbances), with
    active state and input constraints; reverse = forward mode."""
    name, settings = BACKENDS[backend]
    mpc, X0, vmax, umax = _case(1)
    T = 12
    loop, p = gr.mpc_loop(mpc, T, backend=name, settings=settings, engine="vmap")
    loss = gr.quadratic_loop_cost(np.eye(2), np.eye(1))
    f = gr.masked_objective(loop, loss, reduce="sum")
    W = 0.05 * jnp.asarray(np.random.default_rng(3).standard_normal((2, T, 2)))
    fv = jax.jit(lambda p, X, W: f(p, X, W)[0])
    assert bool(loop(p, X0, W).valid.all())
    out = loop(p, X0)                      # undisturbed: x_1 is the FTOCP's constrained x_1
    us, xs = np.asarray(out.rollout.u), np.asarray(out.rollout.x)
    assert np.any(np.abs(np.abs(us) - umax) < 1e-7)           # input constraint active
    assert np.any(np.abs(np.abs(xs[:, 1:, 1]) - vmax) < 1e-6)  # state constraint active
    g = jax.jit(jax.grad(fv, argnums=(0, 1, 2)))(p, X0, W)
    rng = np.random.default_rng(4)
    d = (_param_direction(rng, p), jnp.asarray(rng.standard_normal(X0.shape)),
         jnp.asarray(rng.standard_normal(W.shape)))
    _, tan = jax.jit(lambda a, b: jax.jvp(fv, a, b))((p, X0, W), d)
    h = 1e-6
    for k in range(3):
        dk = [jax.tree_util.tree_map(jnp.zeros_like, a) for a in d]
        dk[k] = d[k]
        plus = fv(*(_axpy(h, b, a) for a, b in zip((p, X0, W), dk)))
        minus = fv(*(_axpy(-h, b, a) for a, b in zip((p, X0, W), dk)))
        num = (plus - minus) / (2 * h)
        np.testing.assert_allclose(_tree_dot(g[k], d[k]), num, rtol=1e-5,
                                   err_msg=f"{backend}: argument {k}")
    np.testing.assert_allclose(tan, sum(_tree_dot(g[k], d[k]) for k in range(3)), rtol=1e-9)
    # the gradient helper: same numbers, forward mode too
    gr_rev = gr.closed_loop_value_and_grad(loop, loss, p, X0, W, reduce="sum")
    gr_fwd = gr.closed_loop_value_and_grad(loop, loss, p, X0, W, reduce="sum", mode="forward")
    for a, b, c in zip(*(jax.tree_util.tree_leaves(x) for x in (gr_rev.grad, gr_fwd.grad,
                                                               g[0]))):
        np.testing.assert_allclose(a, c, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(b, c, rtol=1e-8, atol=1e-10)
    assert int(gr_rev.invalid_count) == 0


@pytest.mark.slow
def test_batch_engine_vmap_of_grad_and_float32():
    """engine "batch" (one scan around solve_batch) = engine "vmap"; vmap of grad over
    parameter sets = a loop of grads; float32 runs and agrees with float64 to 1e-3."""
    mpc, X0, _, _ = _case(2)
    loss = gr.quadratic_loop_cost(np.eye(2), np.eye(1))
    name, settings = BACKENDS["jax"]
    lb, p = gr.mpc_loop(mpc, 10, backend=name, settings=settings, engine="batch")
    lv, _ = gr.mpc_loop(mpc, 10, backend=name, settings=settings, engine="vmap")
    fb = jax.jit(jax.grad(lambda p: gr.masked_objective(lb, loss)(p, X0)[0]))
    fv = jax.jit(jax.grad(lambda p: gr.masked_objective(lv, loss)(p, X0)[0]))
    for a, b in zip(jax.tree_util.tree_leaves(fb(p)), jax.tree_util.tree_leaves(fv(p))):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9)
    scales = jnp.array([0.5, 1.0, 3.0])
    ps = jax.vmap(lambda s: p._replace(terminal_scale=s))(scales)
    batched = jax.jit(jax.vmap(fv))(ps)
    for i, s in enumerate(scales):
        one = fv(p._replace(terminal_scale=s))
        for a, b in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(one)):
            np.testing.assert_allclose(a[i], b, rtol=1e-8, atol=1e-10)
    l32, p32 = gr.mpc_loop(mpc, 10, backend="jax", dtype=jnp.float32)
    g32 = jax.jit(jax.grad(lambda p: gr.masked_objective(l32, loss)(p, X0.astype(
        jnp.float32))[0]))(p32)
    for a, b in zip(jax.tree_util.tree_leaves(g32), jax.tree_util.tree_leaves(fb(p))):
        assert a.dtype == jnp.float32 and np.all(np.isfinite(a))
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-3 * np.abs(b).max())


@pytest.mark.slow
def test_infeasible_member_is_marked_and_zeroed():
    """A batch with an infeasible member: valid False, counted, and the objective and
    gradient equal those of the batch without it (zeroed, not NaN, not dropped unseen)."""
    mpc, X0, _, _ = _case(3)
    bad = jnp.array([[19.0, 5.0]])          # x_1 = 24 > 20: the FTOCP is infeasible
    loss = gr.quadratic_loop_cost(np.eye(2), np.eye(1))
    loop, p = gr.mpc_loop(mpc, 8, backend="jax-ipm", engine="vmap")
    with_bad = gr.closed_loop_value_and_grad(loop, loss, p, jnp.concatenate([X0, bad]))
    without = gr.closed_loop_value_and_grad(loop, loss, p, X0)
    assert with_bad.valid.tolist() == [True, True, False]
    assert int(with_bad.invalid_count) == 1 and int(without.invalid_count) == 0
    assert np.isnan(with_bad.per_loop[2])
    np.testing.assert_allclose(with_bad.value, without.value, rtol=1e-12)
    for a, b in zip(jax.tree_util.tree_leaves(with_bad.grad),
                    jax.tree_util.tree_leaves(without.grad)):
        assert np.all(np.isfinite(a))
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_smoothed_gradient_tends_to_the_exact_one():
    """The barrier-relaxed derivative is finite for every temperature, differs from the
    exact one at a large one and tends to it as tau -> 0."""
    mpc, X0, _, _ = _case(4)
    loss = gr.quadratic_loop_cost(np.eye(2), np.eye(1))
    errs = []
    exact = None
    for tau in (0.0, 1e-1, 1e-4, 1e-8):
        loop, p = gr.mpc_loop(mpc, 8, backend="jax-ipm", settings=IPMSettings(eps=1e-12),
                              smoothing=tau, engine="vmap")
        g = jnp.concatenate([jnp.ravel(a) for a in jax.tree_util.tree_leaves(
            gr.closed_loop_value_and_grad(loop, loss, p, X0).grad)])
        assert np.all(np.isfinite(g))
        if exact is None:
            exact = g
        else:
            errs.append(float(jnp.linalg.norm(g - exact) / jnp.linalg.norm(exact)))
    assert errs[0] > 1e-3 and errs[-1] < 1e-5 and errs[0] > errs[1] > errs[2]


@pytest.mark.slow
def test_lmpc_q_function_data_gradient():
    """d(closed-loop cost)/d(the stored cost-to-go values of the convex LMPC's Q-function
    (4.14), TerminalHull values) against central differences (interior point)."""
    rng = np.random.default_rng(5)
    sysm = linear_system(np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]]))
    cost = quadratic_cost(np.eye(2), np.eye(1))
    K = 6
    pts = np.concatenate([rng.uniform(-4, 4, (K - 1, 2)), np.zeros((1, 2))])
    vals0 = jnp.asarray((3.0 + rng.uniform(size=K)) * np.sum(pts**2, axis=1))
    X, U = box(-15.0, 15.0, dim=2), box(-1.0, 1.0, dim=1)

    def qp(vals):
        return build_ftocp(sysm, cost, X, U, 3, jnp.zeros(2),
                           TerminalHull(jnp.asarray(pts), vals, jnp.ones(K, bool)))

    loop = gr.differentiable_loop(qp, lambda p, x, u: sysm.step(x, u), vals0, 6,
                                  backend="jax-ipm", settings=IPMSettings(eps=1e-12),
                                  engine="vmap")
    X0 = jnp.array([[-5.0, 2.0], [4.0, -1.0]])
    loss = gr.quadratic_loop_cost(np.eye(2), np.eye(1))
    fv = jax.jit(lambda v: gr.masked_objective(loop, loss, "sum")(v, X0)[0])
    assert bool(loop(vals0, X0).valid.all())
    g = jax.grad(fv)(vals0)
    d = jnp.asarray(rng.standard_normal(K))
    h = 1e-6
    num = (fv(vals0 + h * d) - fv(vals0 - h * d)) / (2 * h)
    assert abs(float(num)) > 1e-6                 # the values matter for these loops
    np.testing.assert_allclose(g @ d, num, rtol=1e-5)


def test_qp_forward_mode_quick():
    """The default run's check of ImplicitKKTJVP: one random QP with active rows (interior
    point), jvp = central differences (1e-5); reverse mode: the slow tests above."""
    data, rng = _qp_case(0)
    c = jnp.asarray(rng.standard_normal(data[1].shape))
    solver = QP_SOLVERS["ipm"]

    @jax.jit
    def f(P, q, A, l, u):
        sg = jax.lax.stop_gradient
        st = init(solver, sg(P), sg(A))
        st = dataclasses.replace(st, data=dataclasses.replace(st.data, P=P, A=A))
        r = solve(st, q, l, u, adjoint=ImplicitKKTJVP())
        return c @ r.x + r.obj

    d = _directions(rng, *data)
    _, tangent = jax.jvp(f, data, d)
    h = 1e-6
    num = (f(*(a + h * b for a, b in zip(data, d)))
           - f(*(a - h * b for a, b in zip(data, d)))) / (2 * h)
    np.testing.assert_allclose(tangent, num, rtol=1e-5)
