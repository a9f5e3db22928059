"""The SQP solver (jlmpc.nlp) against IPOPT (CasADi) on random Dubins FTOCPs with an
elliptic obstacle (4.26b)-(4.26c), batching, statuses, extra variables, input errors."""

import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.nlp import (
    OCP,
    Guess,
    NLPStatus,
    SQPSettings,
    make_bounds,
    shift_guess,
    solve_ocp,
    solve_ocp_batch,
)
from jlmpc.nlp.dubins import dubins_step, ellipse_violation, quadratic_dubins_ocp

casadi = pytest.importorskip("casadi")
from jlmpc.nlp.reference import IpoptDubins  # noqa: E402

N = 6
U_LB, U_UB = np.array([-np.pi / 2, -1.0]), np.array([np.pi / 2, 1.0])


def _instance(rng):
    """A random instance: start near the origin with some speed, goal 12-20 ahead, an
    obstacle between them, random diagonal weights."""
    x0 = np.array([0.0, rng.uniform(-1, 1), rng.uniform(1.0, 3.0)])
    goal = np.array([rng.uniform(12, 20), rng.uniform(-2, 2), 0.0])
    obs = np.array([rng.uniform(6, 9), rng.uniform(-1, 1), rng.uniform(1.5, 3), rng.uniform(1, 2)])
    p = {"goal": goal, "obstacle": obs, "Q": rng.uniform(0.5, 2, 3), "R": rng.uniform(0.5, 2, 2),
         "Qf": rng.uniform(5, 20, 3)}
    # an obstacle-free initial guess: go around above it (same guess for both solvers)
    gx = np.zeros((N + 1, 3))
    gx[:, 0] = np.linspace(0, goal[0], N + 1)
    gx[:, 1] = obs[1] + obs[3] + 1.0
    gx[0] = x0
    gu = np.zeros((N, 2))
    return x0, p, gx, gu


# seeds 3-5 (-m slow): three more random instances of the same checks (CI budget)
@pytest.mark.parametrize("seed", [0, 1, 2] + [pytest.param(s, marks=pytest.mark.slow)
                                             for s in (3, 4, 5)])
def test_sqp_matches_ipopt_on_random_dubins_instances(seed):
    check_matches_ipopt(seed)


def check_matches_ipopt(seed, settings=None):
    """Our SQP (`settings`, default SQPSettings()) and IPOPT from the same guess on the
    random instance `seed`."""
    rng = np.random.default_rng(seed)
    x0, p, gx, gu = _instance(rng)
    ocp = quadratic_dubins_ocp(N)
    b = make_bounds(ocp, u_lb=U_LB, u_ub=U_UB)
    kw = {} if settings is None else {"settings": settings}
    r = solve_ocp(ocp, x0, {k: jnp.asarray(v) for k, v in p.items()}, b,
                  Guess(gx, gu, np.zeros(0)), **kw)
    assert r.status == NLPStatus.CONVERGED, NLPStatus(int(r.status)).name
    xi, ui, fi, ok, _ = IpoptDubins(N).solve(x0, p, gx, gu)
    assert ok
    # same local optimum from the same guess: objective to 1e-7 relative, solution to 1e-5
    assert abs(r.objective - fi) <= 1e-7 * max(1.0, abs(fi))
    assert np.abs(r.x - xi).max() <= 1e-5
    assert np.abs(r.u - ui).max() <= 1e-5
    # and the SQP solution is feasible: dynamics, obstacle, input box
    for k in range(N):
        np.testing.assert_allclose(r.x[k + 1], dubins_step(r.x[k], r.u[k]), atol=1e-7)
    assert all(float(ellipse_violation(r.x[k], p["obstacle"])[0]) <= 1e-7 for k in range(1, N + 1))
    assert np.all(r.u >= U_LB - 1e-9) and np.all(r.u <= U_UB + 1e-9)


def test_ipopt_started_at_the_sqp_solution_stays_there():
    """A KKT check independent of the starting point: IPOPT from our optimum does not move."""
    rng = np.random.default_rng(11)
    x0, p, gx, gu = _instance(rng)
    ocp = quadratic_dubins_ocp(N)
    r = solve_ocp(ocp, x0, {k: jnp.asarray(v) for k, v in p.items()},
                  make_bounds(ocp, u_lb=U_LB, u_ub=U_UB))
    assert r.status == NLPStatus.CONVERGED
    xi, ui, fi, ok, _ = IpoptDubins(N).solve(x0, p, r.x, r.u)
    assert ok and abs(fi - r.objective) <= 1e-7 * abs(fi)
    assert np.abs(xi - r.x).max() <= 1e-5


def _terminal_point_ocp():
    obs = jnp.array([27.0, -1.0, 8.0, 6.0])
    return OCP(n=3, m=2, N=N, dynamics=dubins_step,
               state_ineq=lambda x, p: ellipse_violation(x, obs)), obs


def test_feasibility_verdicts_match_ipopt():
    """(4.21) with a terminal point x_N = point (constant objective): reachable and
    unreachable terminal points are classified as IPOPT classifies them."""
    ocp, obs = _terminal_point_ocp()
    x0 = np.array([10.0, 10.0, 2.0])
    gx = np.array([x0 + k * np.array([2.0, 0.0, 0.0]) for k in range(N + 1)])
    gu = np.zeros((N, 2))
    ip = IpoptDubins(N, mode="terminal_point")
    reachable = np.array([22.0, 10.0, 2.0])       # 12 in 6 steps at speed 2
    unreachable = np.array([60.0, 10.0, 0.0])     # 50 in 6 steps from speed 2: impossible
    for point, expected in ((reachable, True), (unreachable, False)):
        b = make_bounds(ocp, u_lb=U_LB, u_ub=U_UB,
                        x_lb=np.vstack([np.full((N, 3), -np.inf), point]),
                        x_ub=np.vstack([np.full((N, 3), np.inf), point]))
        r = solve_ocp(ocp, x0, None, b, Guess(gx, gu, np.zeros(0)))
        _, _, _, ok, _ = ip.solve(x0, {"goal": point, "obstacle": np.asarray(obs)}, gx, gu)
        assert ok == expected
        assert (r.status == NLPStatus.CONVERGED) == expected
        if expected:
            np.testing.assert_allclose(r.x[-1], point, atol=1e-9)
        else:
            assert r.status == NLPStatus.INFEASIBLE and r.violation > 1.0


def test_batch_equals_single_solves():
    rng = np.random.default_rng(3)
    ocp = quadratic_dubins_ocp(N)
    inst = [_instance(rng) for _ in range(3)]
    b = make_bounds(ocp, u_lb=U_LB, u_ub=U_UB)
    params = {k: jnp.asarray(np.stack([i[1][k] for i in inst])) for k in inst[0][1]}
    x0 = np.stack([i[0] for i in inst])
    rb = solve_ocp_batch(ocp, x0, params, b)
    assert rb.x.shape == (3, N + 1, 3) and rb.status.shape == (3,)
    for k, (x0k, pk, _, _) in enumerate(inst):
        rs = solve_ocp(ocp, x0k, {q: jnp.asarray(v) for q, v in pk.items()}, b)
        assert rs.status == rb.status[k] == NLPStatus.CONVERGED
        np.testing.assert_allclose(rs.x, rb.x[k], atol=1e-9)
        assert rs.iterations == rb.iterations[k]


def test_max_iter_status_and_warm_start_helps():
    rng = np.random.default_rng(5)
    x0, p, _, _ = _instance(rng)
    ocp = quadratic_dubins_ocp(N)
    pj = {k: jnp.asarray(v) for k, v in p.items()}
    b = make_bounds(ocp, u_lb=U_LB, u_ub=U_UB)
    r1 = solve_ocp(ocp, x0, pj, b, settings=SQPSettings(max_iter=1))
    assert r1.status == NLPStatus.MAX_ITER and r1.iterations == 1
    cold = solve_ocp(ocp, x0, pj, b)
    warm = solve_ocp(ocp, x0, pj, b, Guess(cold.x, cold.u, cold.w))
    assert warm.status == NLPStatus.CONVERGED and warm.iterations < cold.iterations
    # the shifted guess keeps the horizon's shape and starts where the old plan's x_1 was
    g = shift_guess(cold.x, cold.u)
    assert g.x.shape == cold.x.shape and np.allclose(g.x[0], cold.x[1])


def test_extra_variables_convex_hull_terminal_matches_ipopt():
    """Extra decision variables (the multipliers lambda of (4.14)/(5.15)): x_N in the hull of
    stored points, terminal cost lambda' J, on the Dubins car; checked against IPOPT."""
    pts = np.array([[14.0, 1.0, 0.5], [15.0, -1.0, 1.0], [16.0, 2.0, 0.0], [13.0, 0.0, 1.5]])
    J = np.array([3.0, 2.0, 1.0, 4.0])
    K = len(pts)

    def term_eq(xN, w, p):
        return jnp.concatenate([xN - p["pts"].T @ w, jnp.atleast_1d(jnp.sum(w) - 1.0)])

    ocp = OCP(n=3, m=2, N=N, dynamics=dubins_step,
              stage_cost=lambda x, u, p: jnp.sum(u * u) + 0.1 * x[2] ** 2,
              terminal_cost=lambda xN, w, p: p["J"] @ w, terminal_eq=term_eq, num_extra=K)
    x0 = np.array([0.0, 0.0, 2.0])
    b = make_bounds(ocp, u_lb=U_LB, u_ub=U_UB, w_lb=np.zeros(K))
    r = solve_ocp(ocp, x0, {"pts": jnp.asarray(pts), "J": jnp.asarray(J)}, b)
    assert r.status == NLPStatus.CONVERGED
    assert abs(r.w.sum() - 1) < 1e-8 and r.w.min() >= -1e-9
    np.testing.assert_allclose(r.x[-1], pts.T @ r.w, atol=1e-8)

    ca = casadi
    X, U, L = ca.SX.sym("X", 3, N + 1), ca.SX.sym("U", 2, N), ca.SX.sym("L", K)
    g = [X[:, 0] - x0]
    f = 0
    for k in range(N):
        g.append(X[:, k + 1] - ca.vertcat(X[0, k] + X[2, k] * ca.cos(U[0, k]),
                                          X[1, k] + X[2, k] * ca.sin(U[0, k]), X[2, k] + U[1, k]))
        f += ca.sumsqr(U[:, k]) + 0.1 * X[2, k] ** 2
    g += [X[:, N] - ca.DM(pts.T) @ L, ca.sum1(L) - 1]
    f += ca.dot(ca.DM(J), L)
    z = ca.vertcat(ca.reshape(X, -1, 1), ca.reshape(U, -1, 1), L)
    S = ca.nlpsol("s", "ipopt", {"x": z, "f": f, "g": ca.vertcat(*g)},
                  {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10})
    nx = 3 * (N + 1)
    lbx = np.full(z.shape[0], -np.inf)
    ubx = np.full(z.shape[0], np.inf)
    lbx[nx:nx + 2 * N:2], ubx[nx:nx + 2 * N:2] = U_LB[0], U_UB[0]
    lbx[nx + 1:nx + 2 * N:2], ubx[nx + 1:nx + 2 * N:2] = U_LB[1], U_UB[1]
    lbx[nx + 2 * N:] = 0.0
    z0 = np.concatenate([r.x.reshape(-1) * 0 + np.tile(x0, N + 1), np.zeros(2 * N),
                         np.full(K, 1 / K)])
    sol = S(x0=z0, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
    assert S.stats()["success"]
    assert abs(float(sol["f"]) - r.objective) <= 1e-6 * max(1.0, abs(float(sol["f"])))


def test_bad_inputs_name_the_argument():
    ocp = quadratic_dubins_ocp(N)
    b = make_bounds(ocp)
    with pytest.raises(ValueError, match=r"argument 'x0' must have shape \(3,\), got \(2,\)"):
        solve_ocp(ocp, np.zeros(2), None, b)
    with pytest.raises(ValueError, match=r"'u_lb' must broadcast to shape \(6, 2\).*got \(3,\)"):
        make_bounds(ocp, u_lb=np.zeros(3))
    with pytest.raises(ValueError, match=r"'x_lb' and 'x_ub' must satisfy lb <= ub"):
        make_bounds(ocp, x_lb=np.ones(3), x_ub=np.zeros(3))
    with pytest.raises(ValueError, match=r"argument 'N' must be a positive int, got 0"):
        OCP(n=3, m=2, N=0, dynamics=dubins_step)
    with pytest.raises(ValueError, match=r"argument 'backend' must be one of .* got 'ipopt'"):
        SQPSettings(backend="ipopt")
    with pytest.raises(ValueError, match=r"argument 'guess.u' must have shape \(6, 2\), got"):
        solve_ocp(ocp, np.zeros(3), None, b, Guess(np.zeros((7, 3)), np.zeros((5, 2)),
                                                    np.zeros(0)))
    with pytest.raises(ValueError, match=r"leading batch axis of size 2"):
        solve_ocp_batch(ocp, np.zeros((2, 3)), {"goal": jnp.zeros((3, 3))}, b)


def test_state_ineq_at_N_false_leaves_the_last_state_to_the_terminal_constraints():
    """`OCP(state_ineq_at_N=False)`: h constrains x_1..x_{N-1} only (the relaxed LMPC (5.15),
    whose x_N is constrained by its hull instead). A scalar integrator maximising x_N with
    h(x) = x - 1 <= 0 and |u| <= 5 reaches x_N = 1 with h at N, and 1 + 5 = 6 without."""
    def make(at_N):
        return OCP(n=1, m=1, N=2, dynamics=lambda x, u, p: x + u,
                   terminal_cost=lambda xN, w, p: -xN[0] + 0.05 * xN[0] ** 2,
                   state_ineq=lambda x, p: x - 1.0, state_ineq_at_N=at_N)
    for at_N, want in ((True, 1.0), (False, 6.0)):
        ocp = make(at_N)
        r = solve_ocp(ocp, np.zeros(1), None, make_bounds(ocp, u_lb=[-5.0], u_ub=[5.0]))
        assert r.status == NLPStatus.CONVERGED, NLPStatus(int(r.status)).name
        assert abs(r.x[-1, 0] - want) <= 1e-7, (at_N, r.x[:, 0])
        assert r.x[1, 0] <= 1.0 + 1e-8
        assert r.y_in.shape == ((2,) if at_N else (1,))
