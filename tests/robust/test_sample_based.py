"""Section 6.5: sample-based reachable sets, hyperplane fits and Q~ against exact sets and an
independent solver."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from jlmpc.polytopes import from_vertices, lqr_gain, mrpi_outer, robust_reachable_vertices, vertices
from jlmpc.qfunctions import barycentric_lp
from jlmpc.robust.sample_based import (
    RolloutData,
    convex_safe_set_q,
    fit_hyperplanes,
    hyperplane_qp,
    realised_cost_to_go,
    sample_based_sets,
)
from jlmpc.sets import box
from jlmpc.solvers import Status, solve_qp
from jlmpc.terminals import terminal_hull  # noqa: F401  (same TerminalHull type)
from rollouts.disturbances import box_uniform
from rollouts.stochastic import batch_rollouts

A = np.array([[1.0, 1.0], [0.0, 1.0]])
B = np.array([[0.0], [1.0]])
K = lqr_gain(A, B, np.eye(2), np.eye(1))
ACL = A + B @ K
W = box(-0.1, 0.1, dim=2)
O = mrpi_outer(ACL, W).set
X0 = jnp.array([-3.0, 1.0])
T = 14


def cost(x, u):
    return x @ x + u @ u


def rollouts(R, key=0):
    ws = box_uniform(jax.random.PRNGKey(key), [-0.1, -0.1], [0.1, 0.1], (R, T))
    Oh, Ohh = jnp.asarray(O.H), jnp.asarray(O.h)
    r = batch_rollouts(lambda x, u: jnp.asarray(A) @ x + jnp.asarray(B) @ u,
                       lambda x: (jnp.asarray(K) @ x, 0.0), X0, ws,
                       goal=lambda x: jnp.all(Oh @ x <= Ohh))
    valid = jnp.concatenate([jnp.ones((R, 1), bool), ~r.done[:, :-1]], axis=1)
    return RolloutData(r.x, r.u, valid)


def test_realised_cost_to_go_matches_a_loop():
    d = rollouts(5)
    ctg = np.asarray(realised_cost_to_go(cost, d))
    for i in range(5):
        L = int(np.asarray(d.valid[i]).sum())
        x, u = np.asarray(d.x[i]), np.asarray(d.u[i])
        h = [x[t] @ x[t] + (u[t] @ u[t] if t < L - 1 else 0.0) for t in range(L)]
        np.testing.assert_allclose(ctg[i, :L], np.cumsum(h[::-1])[::-1], rtol=1e-12)
        assert np.isinf(ctg[i, L:]).all()


def test_hyperplanes_upper_bound_every_sample_and_are_least_squares():
    d = rollouts(200)
    ctg = realised_cost_to_go(cost, d)
    planes = fit_hyperplanes(d, ctg)
    x, J, v = np.asarray(d.x), np.asarray(ctg), np.asarray(d.valid)
    for t in range(T + 1):
        if not v[:, t].any():
            continue
        assert int(planes.status[t]) == Status.SOLVED
        fit = x[v[:, t], t] @ np.asarray(planes.a[t]) + float(planes.b[t])
        assert np.all(fit >= J[v[:, t], t] - 1e-7 * (1 + J[v[:, t], t]))
    # an independent solver (SLSQP) finds the same fit at a few time steps
    for t in [t for t in range(T + 1) if v[:, t].sum() > 10][::2][:3]:
        m = v[:, t]
        X1 = np.column_stack([x[m, t], np.ones(m.sum())])
        Jt = J[m, t]
        obj = lambda z, X1=X1, Jt=Jt: np.sum((X1 @ z - Jt) ** 2)  # noqa: E731
        cons = {"type": "ineq", "fun": lambda z, X1=X1, Jt=Jt: X1 @ z - Jt}
        z0 = np.array([0.0, 0.0, J[m, t].max() + 1.0])
        ref = scipy.optimize.minimize(obj, z0, constraints=[cons], method="SLSQP",
                                      options={"ftol": 1e-14, "maxiter": 500})
        ours = np.append(np.asarray(planes.a[t]), float(planes.b[t]))
        assert obj(ours) <= ref.fun * (1 + 1e-6) + 1e-9


def test_sampled_reachable_sets_are_inside_the_exact_ones():
    d = rollouts(300)
    exact = robust_reachable_vertices(ACL, np.asarray(X0), W, T)
    x, v = np.asarray(d.x), np.asarray(d.valid)
    for t in range(1, 8):
        P = from_vertices(exact[t])
        pts = x[v[:, t], t]
        assert np.all(pts @ np.asarray(P.H).T <= np.asarray(P.h) + 1e-9)


def test_more_rollouts_give_a_larger_safe_set_and_q_is_an_envelope():
    big = rollouts(400)
    small = RolloutData(big.x[:40], big.u[:40], big.valid[:40])   # the same stream
    VO = vertices(O)
    P_big, V_big, _ = sample_based_sets(cost, big, VO)
    P_small, V_small, _ = sample_based_sets(cost, small, VO)
    hull_big = convex_safe_set_q([(P_big, V_big)])
    # every point of the small set is in CS~ of the big one (the barycentric LP is feasible)
    for p in P_small[:: max(1, len(P_small) // 40)]:
        res = solve_qp(*barycentric_lp(hull_big.points, hull_big.values, hull_big.mask,
                                       jnp.asarray(p)), backend="clarabel")
        assert res.status == Status.SOLVED
        # Q~ is the lower envelope: at a stored point it is at most that point's value
        j = np.argmin(np.abs(P_big - p).sum(1))
        if np.abs(P_big[j] - p).max() < 1e-12:
            assert res.obj <= V_big[j] + 1e-8
    # Q~ vanishes on O and is nonnegative
    for p in VO:
        res = solve_qp(*barycentric_lp(hull_big.points, hull_big.values, hull_big.mask,
                                       jnp.asarray(p)), backend="clarabel")
        assert res.obj == pytest.approx(0.0, abs=1e-8)
    assert float(jnp.min(jnp.where(hull_big.mask, hull_big.values, 0.0))) >= 0.0


def test_hyperplane_qp_masks_invalid_states():
    x = jnp.array([[0.0, 0.0], [1.0, 0.0], [100.0, 100.0]])
    J = jnp.array([1.0, 2.0, 1e6])
    P, q, A_, l, u = hyperplane_qp(x, J, jnp.array([True, True, False]))
    res = solve_qp(P, q, A_, l, u, backend="clarabel")
    assert res.status == Status.SOLVED
    # the exact fit through the two valid points is a_1 = 1, b = 1 (objective 0, so the
    # solution is only as accurate as the square root of the objective's tolerance); the
    # masked state (J = 1e6) would move it by orders of magnitude
    np.testing.assert_allclose(res.x[[0, 2]], [1.0, 1.0], atol=1e-4)
