"""Robust LMPC (6.12)-(6.16): max-affine pieces against LPs, the scenario tree against explicit
simulation of every disturbance-vertex sequence, the exploration rule, and closed loops."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import Delaunay

from jlmpc.examples import robust_double_integrator as double_integrator_problem
from jlmpc.ftocp import set_initial_state, with_initial_state
from jlmpc.polytopes import distance_1norm, from_vertices
from jlmpc.qfunctions import barycentric_lp
from jlmpc.robust.host_loops import host_closed_loops
from jlmpc.robust.iteration import (
    next_terminal,
    realised_costs,
    run_robust_iteration,
)
from jlmpc.robust.pwa import distance_1norm_pieces
from jlmpc.sets import box
from jlmpc.solvers import Status, solve_qp
from jlmpc.terminals import lower_envelope, polyhedral_terminal
from rollouts.disturbances import box_uniform

A = np.array([[1.0, 1.0], [0.0, 1.0]])
B = np.array([[0.0], [1.0]])


@pytest.fixture(scope="module")
def prob():
    return double_integrator_problem(N=2, mrpi_epsilon=1e-2)


@pytest.mark.parametrize("P", [
    from_vertices(np.array([[0.0, 0.0], [2.0, 0.5], [1.0, 2.0], [-0.5, 1.0]])),
    box(-1.0, 2.0, dim=3),
    box(-0.3, 0.7, dim=1),
])
def test_distance_pieces_equal_the_lp(P):
    d = distance_1norm_pieces(P)
    rng = np.random.default_rng(0)
    for x in rng.uniform(-4, 4, (60, P.dim)):
        assert float(d(jnp.asarray(x))) == pytest.approx(distance_1norm(x, P), abs=1e-8)
    inside = np.asarray(P.as_polytope().h)  # noqa: F841  (the distance is 0 inside)
    assert float(d(jnp.zeros(P.dim) + 0.1)) == pytest.approx(0.0, abs=1e-12)


def test_lower_envelope_equals_the_barycentric_lp():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, (40, 2))
    vals = np.sum(pts**2, axis=1) + rng.uniform(0, 0.3, 40)
    env = lower_envelope(pts, vals)
    tri = Delaunay(pts)
    x = rng.uniform(-1, 1, (200, 2))
    x = x[tri.find_simplex(x) >= 0][:40]
    mask = jnp.ones(len(pts), bool)
    for xi in x:
        res = solve_qp(*barycentric_lp(jnp.asarray(pts), jnp.asarray(vals), mask,
                                       jnp.asarray(xi)), backend="clarabel")
        assert float(env(jnp.asarray(xi))) == pytest.approx(float(res.obj), abs=1e-7)


def test_lower_envelope_of_affine_data_is_one_plane():
    pts = np.random.default_rng(2).uniform(-1, 1, (10, 2))
    env = lower_envelope(pts, pts @ np.array([2.0, -1.0]) + 3.0)
    assert env.G.shape == (1, 2)
    assert float(env(jnp.array([0.5, 0.5]))) == pytest.approx(3.5)


def test_polyhedral_terminal_membership_matches_the_hull():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(50, 2))
    term = polyhedral_terminal(points=pts, values=np.abs(pts).sum(1))
    tri = Delaunay(pts)
    x = rng.normal(size=(300, 2)) * 1.5
    far = np.abs(tri.plane_distance(x)).min(axis=1) > 1e-6  # away from the boundary
    got = np.asarray(term.contains(jnp.asarray(x)))
    assert np.array_equal(got[far], (tri.find_simplex(x) >= 0)[far])


def test_bad_arguments_are_clear_errors(prob):
    with pytest.raises(ValueError, match="'points'"):
        polyhedral_terminal(points=np.zeros((5, 1)), values=np.zeros(5))
    with pytest.raises(ValueError, match="'direction'"):
        prob.ctrl.explore(prob.ctrl.lp(polyhedral_terminal(prob.O)), [0.0, 0.0])
    with pytest.raises(ValueError, match="'W_vertices'"):
        type(prob.ctrl)(A, B, np.zeros((4, 3)), prob.ctrl.X, prob.ctrl.U, 2,
                        prob.ctrl.cost_x, prob.ctrl.cost_u)


def _scenarios(ctrl, z, x0):
    """Every vertex sequence simulated explicitly with the tree's node inputs: (states along
    each path [L, N+1, n], inputs [L, N, m], path cost [L])."""
    Uz = np.asarray(ctrl.node_inputs(z))
    Wv, V, N = ctrl.W_vertices, ctrl.V, ctrl.N
    xs, us, idx = [], [], []
    for seq in itertools.product(range(V), repeat=N):
        x, node, path_x, path_u = np.asarray(x0, float), 0, [np.asarray(x0, float)], []
        for k, v in enumerate(seq):
            u = Uz[ctrl._offset(k) + node]
            x = A @ x + B @ u + Wv[v]
            node = node * V + v
            path_x.append(x)
            path_u.append(u)
        xs.append(path_x)
        us.append(path_u)
        idx.append(node)
    return np.array(xs), np.array(us), np.array(idx)


def test_tree_lp_is_robust_and_its_value_is_the_worst_case(prob):
    ctrl = prob.ctrl
    term = polyhedral_terminal(prob.O)
    lp = ctrl.lp(term)
    x0 = jnp.array([-1.2, 0.3])
    res = solve_qp(*with_initial_state(lp, x0), backend="clarabel")
    assert res.status == Status.SOLVED
    xs, us, _ = _scenarios(ctrl, np.asarray(res.x), x0)
    assert np.all(np.abs(xs) <= 10 + 1e-7) and np.all(np.abs(us) <= 1 + 1e-7)
    assert np.all(np.asarray(term.contains(jnp.asarray(xs[:, -1]), 1e-7)))
    h = jax.vmap(jax.vmap(prob.stage_cost))(jnp.asarray(xs[:, :-1]), jnp.asarray(us))
    path = np.asarray(h.sum(1) + term.value(jnp.asarray(xs[:, -1])))
    assert float(res.obj) == pytest.approx(path.max(), rel=1e-7)


def test_interpolated_tree_policy_is_robust_for_non_vertex_disturbances(prob):
    """Vertex enumeration is exact: the causal policy interpolating the vertex inputs keeps
    every disturbance sequence in W feasible with no larger cost."""
    ctrl = prob.ctrl
    term = polyhedral_terminal(prob.O)
    x0 = jnp.array([-1.2, 0.3])
    res = solve_qp(*with_initial_state(ctrl.lp(term), x0), backend="clarabel")
    Uz = np.asarray(ctrl.node_inputs(res.x))
    Wv = ctrl.W_vertices
    rng = np.random.default_rng(4)
    for _ in range(200):
        w = rng.uniform(-0.1, 0.1, (ctrl.N, 2))
        # barycentric weights of w_k over the box vertices (products of 1-D weights)
        lam = [np.prod(np.where(Wv > 0, (wk + 0.1) / 0.2, (0.1 - wk) / 0.2), axis=1)
               for wk in w]
        x, cost, weights = np.asarray(x0, float), 0.0, {(): 1.0}
        for k in range(ctrl.N):
            u = sum(wt * Uz[ctrl._offset(k) + _node(p, ctrl.V)] for p, wt in weights.items())
            assert abs(u[0]) <= 1 + 1e-7
            cost += float(prob.stage_cost(jnp.asarray(x), jnp.asarray(u)))
            x = A @ x + B @ u + w[k]
            assert np.all(np.abs(x) <= 10 + 1e-7)
            weights = {p + (v,): wt * lam[k][v] for p, wt in weights.items()
                       for v in range(ctrl.V)}
        assert bool(term.contains(jnp.asarray(x), 1e-7))
        assert cost + float(term.value(jnp.asarray(x))) <= float(res.obj) + 1e-7


def _node(path, V):
    node = 0
    for v in path:
        node = node * V + v
    return node


def test_exploration_finds_the_boundary_of_the_domain(prob):
    lp = prob.ctrl.lp(polyhedral_terminal(prob.O))
    x0, status = prob.ctrl.explore(lp, [-1.0, 0.0])
    assert status == Status.SOLVED and abs(x0[1]) < 1e-9 and x0[0] < -0.5
    inside = solve_qp(*with_initial_state(lp, jnp.asarray(x0 * (1 - 1e-4))),
                      backend="clarabel")
    outside = solve_qp(*with_initial_state(lp, jnp.asarray(x0 * (1 + 1e-3))),
                       backend="clarabel")
    assert inside.status == Status.SOLVED
    assert outside.status == Status.PRIMAL_INFEASIBLE


def test_closed_loops_reach_O_safely_and_executors_agree(prob):
    """Theorem 14 with CS~^0 = O (exact RPI): every loop stays feasible, in X and U, and
    reaches O; the jitted vmapped scan (LPs through a host callback) equals the host loop."""
    term = polyhedral_terminal(prob.O)
    lp = prob.ctrl.lp(term)
    x0, _ = prob.ctrl.explore(lp, [-1.0, 0.0], margin=1e-6)
    ws = box_uniform(jax.random.PRNGKey(0), [-0.1, -0.1], [0.1, 0.1], (6, 15))
    host = run_robust_iteration(prob, term, x0, ws, executor="host", workers=1,
                                host_solver="clarabel")
    assert not host.failed.any() and np.all(host.arrival > 0)
    fin = np.isfinite(host.x).all(-1)
    assert np.all(np.abs(host.x[fin]) <= 10 + 1e-7)
    jx = run_robust_iteration(prob, term, x0, ws, executor="jax-scan", backend="clarabel")
    assert np.array_equal(jx.arrival, host.arrival)
    # (6.12) fixes only the worst-case path: the LP is degenerate and the applied input is
    # not unique, so two Clarabel runs (fresh set-up vs data updates) agree to ~1e-7, not 1e-10
    for r in range(6):
        a = host.arrival[r]
        np.testing.assert_allclose(jx.x[r, :a + 1], host.x[r, :a + 1], atol=1e-6)
    np.testing.assert_allclose(realised_costs(prob, jx), realised_costs(prob, host),
                               rtol=1e-6)
    # the next iteration's sets contain every stored state and O
    nxt = next_terminal([host.lifted])
    assert bool(jnp.all(nxt.contains(jnp.asarray(host.lifted[0]), 1e-9)))


def test_batched_engine_equals_the_host_executor(prob):
    """Issue 14: executor "jax" (one batched interior-point solve per step over the unfinished
    loops) gives the host executor's statuses and arrival steps, and the same LP values
    wherever the two are at the same state. The applied input of the degenerate LP (only
    the worst path is pinned down) is not unique: the interior point returns a central
    optimal input, Clarabel another, so the states may part (by ~1e-4 here) after a step."""
    term = polyhedral_terminal(prob.O)
    x0, _ = prob.ctrl.explore(prob.ctrl.lp(term), [-1.0, 0.0], margin=1e-6)
    ws = box_uniform(jax.random.PRNGKey(4), [-0.1, -0.1], [0.1, 0.1], (8, 15))
    host = host_closed_loops(prob.ctrl, prob.ctrl.lp(term), prob.O, x0, ws, workers=1,
                             solver="clarabel")
    jx = run_robust_iteration(prob, term, x0, ws, executor="jax", host_solver="clarabel")
    harr = np.where(host.done.any(1), np.argmax(host.done, 1), -1)
    np.testing.assert_array_equal(jx.arrival, harr)
    np.testing.assert_array_equal(jx.status, host.status)
    assert not jx.failed.any() and jx.engine.fallbacks == 0
    assert jx.engine.lps == int(np.sum(host.status != int(Status.NOT_RUN)))
    assert jx.engine.batched_solves == int(harr.max())          # compaction at arrival
    same = np.all(np.abs(jx.x[:, :-1] - host.x[:, :-1]) <= 1e-9, axis=-1) & np.isfinite(
        host.obj)
    assert same[:, 0].all() and same.sum() > 8
    # the LP values at equal states (the worst-case cost (6.12) is unique), from the
    # engine's own record
    from jlmpc.robust.batched_loops import batched_closed_loops
    out, _ = batched_closed_loops(prob.ctrl, prob.ctrl.lp(term), prob.O, x0, ws,
                                  fallback="clarabel")
    np.testing.assert_array_equal(out.status, host.status)
    np.testing.assert_allclose(out.obj[same], host.obj[same], rtol=1e-6, atol=1e-8)
    # where the applied input is unique (at x0: min and max of u_0 over the optimal set
    # agree), the two engines apply the same one
    P, q, A, l, u = (np.asarray(a) for a in prob.ctrl.lp(term))
    L, U = (np.append(v, b) for v, b in zip(set_initial_state(l, u, x0),
                                           (-1e30, host.obj[0, 0] * (1 + 1e-9))))
    A2, e = np.vstack([A, np.eye(q.size)[-1:]]), np.eye(q.size)[prob.ctrl.n]
    lo, hi = (solve_qp(P, s_ * e, A2, L, U, backend="clarabel") for s_ in (1.0, -1.0))
    assert -float(hi.obj) - float(lo.obj) <= 1e-7               # max - min of u_0
    np.testing.assert_allclose(out.u[:, 0], host.u[:, 0], atol=1e-6)


class _FailingAbove:
    """A host solver: Clarabel, but NUMERICAL_ERROR wherever the state's velocity (the LP's
    row 1, x_0[1] = l[1]) exceeds `v`: a failure both engines meet at the same states."""

    host = True

    def __init__(self, v):
        self.v = v

    def session(self):
        from jlmpc.solvers import Clarabel

        inner, v = Clarabel().session(), self.v

        class _Session:
            setups = property(lambda _: inner.setups)

            def set_values(self, A, A_data):
                inner.set_values(A, A_data)

            def solve(self, P, q, A, l, u, x0=None, y0=None, warm_start=True):
                if l[1] > v:
                    from jlmpc.solvers import Solution, Stats

                    return Solution(np.full(q.shape, np.nan), np.full(l.shape, np.nan),
                                    np.nan, int(Status.NUMERICAL_ERROR),
                                    Stats(0, np.nan, np.nan, np.nan))
                return inner.solve(P, q, A, l, u, x0, y0, warm_start)

        return _Session()


def test_batched_engine_applies_the_backup_tree_as_the_host_does(prob):
    """No silent cap: with an iteration cap the interior point cannot meet, every LP ends
    MAX_ITER on the device, is counted and solved on the host; and where the host fails too,
    the batched engine applies the shifted scenario tree of the last solved LP (or stops the
    loop at t = 0), exactly as `host_closed_loops`."""
    from jlmpc.robust.batched_loops import batched_closed_loops
    from jlmpc.solvers import IPMSettings

    lp = prob.ctrl.lp(polyhedral_terminal(prob.O))
    ws = box_uniform(jax.random.PRNGKey(6), [-0.1, -0.1], [0.1, 0.1], (6, 12))
    x0 = np.array([-0.9, 0.2])
    fail = _FailingAbove(0.35)
    host = host_closed_loops(prob.ctrl, lp, prob.O, x0, ws, workers=1, solver=fail)
    out, stats = batched_closed_loops(prob.ctrl, lp, prob.O, x0, ws, fallback=fail,
                                      settings=IPMSettings(max_iter=2))
    assert host.backup.any()                       # the case is exercised
    assert stats.fallbacks == stats.lps == int(out.fallback.sum()) > 0
    assert set(stats.device_failures) <= {"MAX_ITER", "SOLVED_INACCURATE"}
    np.testing.assert_array_equal(out.backup, host.backup)
    np.testing.assert_array_equal(out.status, host.status)
    np.testing.assert_array_equal(out.done, host.done)
    # one Clarabel session for every loop here, one per loop there: on the degenerate LP two
    # sessions' inputs agree to ~1e-7 (see test_closed_loops_reach_O_safely_...)
    np.testing.assert_allclose(np.nan_to_num(out.x), np.nan_to_num(host.x), atol=1e-6)
    np.testing.assert_allclose(np.nan_to_num(out.u), np.nan_to_num(host.u), atol=1e-6)


def test_default_host_solver_daqp_gives_clarabels_worst_case_cost(prob):
    """The host executor's default (DAQP, Clarabel where DAQP fails): the applied input of the
    degenerate LP may differ from Clarabel's, the LP's value (the worst-case cost (6.12),
    unique) may not; every loop stays in X and U and reaches O (Theorem 14)."""
    from jlmpc.robust import default_solver
    from jlmpc.solvers import init, solve

    term = polyhedral_terminal(prob.O)
    lp = prob.ctrl.lp(term)
    x0, _ = prob.ctrl.explore(lp, [-1.0, 0.0], margin=1e-6)
    ws = box_uniform(jax.random.PRNGKey(2), [-0.1, -0.1], [0.1, 0.1], (6, 15))
    host = run_robust_iteration(prob, term, x0, ws, executor="host", workers=1)
    assert not host.failed.any() and np.all(host.arrival > 0) and not host.backup.any()
    fin = np.isfinite(host.x).all(-1)
    assert np.all(np.abs(host.x[fin]) <= 10 + 1e-6)
    assert np.all(np.abs(host.u[np.isfinite(host.u)]) <= 1 + 1e-6)
    P, q, A, l, u = (np.asarray(a) for a in lp)
    daqp, clarabel = init(default_solver(), P, A), init("clarabel", P, A)
    for x in host.x[:, :3].reshape(-1, 2):
        a, b = solve(daqp, q, *set_initial_state(l, u, x)), solve(clarabel, q,
                                                                   *set_initial_state(l, u, x))
        assert a.status == b.status == Status.SOLVED
        assert abs(float(a.obj) - float(b.obj)) <= 1e-6 * max(1.0, abs(float(b.obj)))


def test_host_loops_split_over_processes_equal_one_process(prob):
    lp = prob.ctrl.lp(polyhedral_terminal(prob.O))
    ws = box_uniform(jax.random.PRNGKey(1), [-0.1, -0.1], [0.1, 0.1], (32, 12))
    x0 = np.array([-0.9, 0.2])
    one = host_closed_loops(prob.ctrl, lp, prob.O, x0, ws, workers=1)
    two = host_closed_loops(prob.ctrl, lp, prob.O, x0, ws, workers=2)
    np.testing.assert_array_equal(one.status, two.status)
    np.testing.assert_array_equal(np.nan_to_num(one.x), np.nan_to_num(two.x))


def test_backup_tree_interpolates_the_vertex_inputs(prob):
    """The shifted tree after a vertex disturbance applies exactly that child's input."""
    from jlmpc.robust.host_loops import _Backup, disturbance_weights

    ctrl = prob.ctrl
    res = solve_qp(*with_initial_state(ctrl.lp(polyhedral_terminal(prob.O)),
                                       jnp.array([-1.2, 0.3])), backend="clarabel")
    Uz = np.asarray(ctrl.node_inputs(res.x))
    for v, w in enumerate(ctrl.W_vertices):
        lam = disturbance_weights(ctrl.W_vertices, w)
        np.testing.assert_allclose(lam, np.eye(ctrl.V)[v], atol=1e-12)
        tree = _Backup(Uz, ctrl.N, ctrl.V, ctrl.W_vertices)
        u, shifted = tree.next_input(w)
        np.testing.assert_allclose(u, Uz[1 + v], atol=1e-12)
        assert shifted.next_input(w)[0] is None    # N = 2: one shift, then used up
        assert tree.depth == 0                     # frozen: the original tree is unchanged
    w = np.array([0.03, -0.05])
    lam = disturbance_weights(ctrl.W_vertices, w)
    np.testing.assert_allclose(lam @ ctrl.W_vertices, w, atol=1e-12)
