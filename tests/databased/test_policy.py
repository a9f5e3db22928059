"""The data-based policy (10.8)-(10.12): Propositions 1 and 3 on random states of CS^M,
(10.8) against a direct Clarabel solve of the primal LP, batched (JAX interior point) = host
(DAQP) = a loop, the relaxation, statuses outside CS^M, and the local selection (10.11)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.databased import (
    HostDataPolicy,
    PolicyData,
    data_policy,
    data_policy_batch,
    local_data,
    local_data_host,
    policy_data,
)
from jlmpc.examples import DATABASED_START, clqr_trajectory, databased_problem
from jlmpc.memory import add_iteration, empty_memory
from jlmpc.qfunctions import barycentric_lp
from jlmpc.solvers import DAQPSettings, Status, solve_qp, usable

#: the host policy's accuracy: DAQP's absolute primal tolerance (the dual's rows hold to it)
TOL = DAQPSettings().primal_tol
BATCH = 32          # one batch shape for every JAX call: the interior point compiles once


@pytest.fixture(scope="module")
def problem():
    return databased_problem()


@pytest.fixture(scope="module")
def data(problem):
    x, u, _ = clqr_trajectory(problem, DATABASED_START)
    return policy_data(add_iteration(empty_memory(1, len(x), 2, 1), problem.cost, x, u))


@pytest.fixture(scope="module")
def batch(data):
    """data_policy_batch on the JAX interior point, jitted once for the module's BATCH shape
    (an eager call compiles its vmapped while-loop anew every time)."""
    return jax.jit(lambda Z: data_policy_batch(data, Z))


def _in_hull(rng, data, count):
    pts = np.asarray(data.x)[np.asarray(data.mask)]
    return np.stack([rng.dirichlet(np.ones(3)) @ pts[rng.choice(len(pts), 3, replace=False)]
                     for _ in range(count)])


def _primal(data, x):
    """(10.8) as the barycentric LP, solved by Clarabel: (value, u)."""
    P, q, A, l, u = (np.asarray(v) for v in barycentric_lp(jnp.asarray(data.x),
                                                           jnp.asarray(data.cost),
                                                           jnp.asarray(data.mask),
                                                           jnp.asarray(x)))
    r = solve_qp(P, q, A, l, u, backend="clarabel")
    return r, (np.asarray(r.x) @ np.asarray(data.u) if usable(r.status) else None)


def test_value_and_input_equal_the_primal_lp_solved_by_clarabel(data):
    rng = np.random.default_rng(0)
    host = HostDataPolicy(data)
    for x in _in_hull(rng, data, 20):
        ref, u_ref = _primal(data, x)
        s = host(x)
        assert ref.status == Status.SOLVED and s.status == Status.SOLVED
        assert abs(s.value - ref.obj) <= TOL * max(1.0, abs(ref.obj))
        assert s.residual <= TOL
        # one trajectory in 2-D: the optimal lambda is unique here, so is the input
        np.testing.assert_allclose(s.u, u_ref, atol=10 * TOL)


def test_proposition_1_next_state_in_cs_and_input_in_u(problem, data, batch):
    A, B = np.asarray(problem.system.A), np.asarray(problem.system.B)
    X = _in_hull(np.random.default_rng(1), data, BATCH)
    s = batch(X)
    assert np.all(np.asarray(usable(s.status)))
    u = np.asarray(s.u)
    assert np.all(np.asarray(problem.input_set.contains(u, tol=1e-7)))
    s_next = batch(X @ A.T + u @ B.T)
    assert np.all(np.asarray(usable(s_next.status)))            # x+ in CS^M
    # and the Lyapunov decrease (10.16): Q(x+) <= Q(x) - h(x, u)
    h = np.sum(X ** 2, 1) + np.sum(u ** 2, 1)
    assert np.all(np.asarray(s_next.value) <= np.asarray(s.value) - h + 1e-6)


def test_proposition_3_realised_cost_at_most_q(problem, data):
    A, B = np.asarray(problem.system.A), np.asarray(problem.system.B)
    host = HostDataPolicy(data)
    for x0 in _in_hull(np.random.default_rng(2), data, 8):
        x, J, Q0 = x0.copy(), 0.0, None
        for _ in range(300):
            s = host(x)
            assert usable(s.status)
            Q0 = s.value if Q0 is None else Q0
            J += x @ x + s.u @ s.u
            x = A @ x + B @ s.u
            if x @ x <= 1e-10:              # the thesis' epsilon (10.19)
                break
        assert x @ x <= 1e-10 and J <= Q0 + TOL * max(1.0, Q0)


def test_batched_equals_host_equals_a_loop_and_jit_vmap(data, batch):
    X = _in_hull(np.random.default_rng(3), data, BATCH)
    b = data_policy_batch(data, X)             # the eager call, once
    np.testing.assert_allclose(np.asarray(batch(X).value), np.asarray(b.value), rtol=1e-12)
    host = data_policy_batch(data, X, backend="daqp")
    loop = [data_policy(data, jnp.asarray(x)) for x in X[:6]]     # eager: one compile each
    vm = jax.jit(jax.vmap(lambda x: data_policy(data, x)))(jnp.asarray(X))
    np.testing.assert_allclose(np.asarray(b.value), np.asarray(vm.value), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(b.u), np.asarray(vm.u), atol=1e-9)
    np.testing.assert_allclose(np.asarray(b.value), np.asarray(host.value), rtol=0, atol=TOL)
    np.testing.assert_allclose(np.asarray(b.u), np.asarray(host.u), atol=10 * TOL)
    np.testing.assert_allclose(np.asarray(b.value)[:6], [float(s.value) for s in loop],
                               rtol=1e-9)


@pytest.mark.parametrize("backend", ["daqp", "jax-ipm", "clarabel"])
def test_outside_cs_is_infeasible_never_a_number(data, backend):
    x = np.array([-5.0, 5.0])                                   # far outside CS^M
    s = data_policy_batch(data, np.tile(x, (BATCH if backend == "jax-ipm" else 1, 1)),
                          backend=backend)
    assert int(s.status[0]) in (int(Status.PRIMAL_INFEASIBLE), int(Status.MAX_ITER))
    assert not np.asarray(usable(s.status)).any()
    assert np.isnan(np.asarray(s.u)).all() and np.isinf(np.asarray(s.value)).all()
    step = HostDataPolicy(data).step(None, x, 0)
    assert step[0] is None and step[2]["status"] == Status.PRIMAL_INFEASIBLE


def test_a_solved_answer_that_fails_its_certificate_is_solved_again(data):
    """DAQP's SOLVED is kept only if its multipliers meet sum lam_k (x_k, 1) = (x, 1): a
    wrong one (here forced: lam shrunk by 3%, as a warm-started solve of an unbounded dual
    was seen to return) is retried from a cold model, so the step equals the plain one."""
    rng = np.random.default_rng(7)
    ref, host = HostDataPolicy(data), HostDataPolicy(data)

    class Wrong:                                # the persistent daqp.Model, its answer altered
        def __init__(self, model):
            self.model = model

        def __getattr__(self, name):
            return getattr(self.model, name)

        def solve(self):
            z, fval, flag, info = self.model.solve()
            return z, fval, flag, {**info, "lam": 0.97 * np.asarray(info["lam"])}

    host._model._model = Wrong(host._model._model)
    x = _in_hull(rng, data, 1)[0]
    s, r = host(x), ref(x)
    assert host.cold_restarts == 1 and ref.cold_restarts == 0
    assert s.status == r.status == Status.SOLVED
    np.testing.assert_allclose(s.u, r.u, atol=1e-9)
    assert s.residual <= TOL
    outside = host(np.array([-5.0, 5.0]))                     # the fresh model: no longer wrong
    assert outside.status == Status.PRIMAL_INFEASIBLE and np.isnan(outside.u).all()


def test_relaxation_is_exact_inside_and_feasible_outside(data):
    rng = np.random.default_rng(4)
    exact, relaxed = HostDataPolicy(data), HostDataPolicy(data, penalty=1e3)
    for x in _in_hull(rng, data, 10):
        a, b = exact(x), relaxed(x)
        assert abs(a.value - b.value) <= TOL * max(1.0, a.value) and b.residual <= TOL
    s = relaxed(np.array([-1.0, 3.3]))                          # just outside
    assert s.status == Status.SOLVED and 0 < s.residual < 0.5
    pts = np.asarray(data.x)
    assert np.all(np.asarray(s.lam) >= -TOL) and abs(np.sum(s.lam) - 1) < TOL
    assert np.abs(s.lam @ pts - np.array([-1.0, 3.3])).max() == pytest.approx(s.residual)


def test_local_selection_jax_equals_host_and_is_nearest():
    rng = np.random.default_rng(5)
    I, T, n, m, K = 3, 30, 4, 2, 5
    states, inputs = rng.normal(size=(I, T, n)), rng.normal(size=(I, T, m))
    cost, length = rng.uniform(0, 10, (I, T)), np.array([30, 20, 4])
    w = np.array([1.0, 0.0, 2.0, 0.0])
    x = rng.normal(size=n)
    a = local_data(jnp.asarray(x), states, inputs, cost, length, K, w)
    b = local_data_host(x, states, inputs, cost, length, K, w)
    for u, v in zip(a, b):
        np.testing.assert_allclose(np.asarray(u), np.asarray(v))
    d = ((states - x) ** 2 @ (w + 1e-9))
    for i in range(I):
        valid = min(length[i], K)
        best = np.sort(d[i, : length[i]])[:valid]
        got = np.sort(((b.x[i * K: i * K + valid] - x) ** 2) @ (w + 1e-9))
        np.testing.assert_allclose(got, best)
    assert b.mask.sum() == K + K + 4                          # the short trajectory is padded
    with pytest.raises(ValueError, match="'K'"):
        local_data(jnp.asarray(x), states, inputs, cost, length, 31, w)


def test_bad_arguments_are_named_errors(data):
    with pytest.raises(ValueError, match="'x'"):
        data_policy(data, jnp.zeros(3))
    with pytest.raises(ValueError, match="'x'"):
        data_policy_batch(data, np.zeros(2))
    with pytest.raises(TypeError, match="'data'"):
        data_policy((1, 2), jnp.zeros(2))
    with pytest.raises(ValueError, match="'backend'"):
        HostDataPolicy(data, backend="jax-ipm")
    host = HostDataPolicy(data)
    with pytest.raises(ValueError, match="'data'"):
        host.set_data(PolicyData(np.zeros((3, 2)), np.zeros((3, 1)), np.zeros(3),
                                 np.ones(3, bool)))


def test_non_finite_samples_make_the_step_invalid_input(data):
    """set_data checks the samples it is given (unless the caller vouches for them with
    finite=True): a NaN sample gives INVALID_INPUT, never a solved step; finite samples set
    again give the original policy's step."""
    host = HostDataPolicy(data)
    clean = PolicyData(*(np.asarray(v) for v in data))
    x = np.asarray(clean.x)[np.flatnonzero(clean.mask)[:2]].mean(0)   # inside the hull
    ref = host(x)
    assert usable(ref.status)
    bad = clean._replace(u=np.where(np.arange(clean.size)[:, None] == 1, np.nan, clean.u))
    host.set_data(bad)
    s = host(x)
    assert int(s.status) == Status.INVALID_INPUT and np.isnan(s.u).all()
    host.set_data(clean, finite=True)
    s = host(x)
    assert int(s.status) == int(ref.status) and float(s.value) == pytest.approx(ref.value)


def test_precomputed_envelope_equals_the_lp(problem, data):
    """The facets of the lifted data give (10.8)'s value and an optimal input: against Clarabel
    on the primal LP; Proposition 1 through the envelope; outside CS^M is infeasible."""
    from jlmpc.databased import envelope, envelope_policy

    env = envelope(data)
    X = _in_hull(np.random.default_rng(6), data, 200)
    s = envelope_policy(env, X)
    assert np.all(np.asarray(s.status) == Status.SOLVED)
    for x, v, u in zip(X[:40], np.asarray(s.value), np.asarray(s.u)):
        ref, u_ref = _primal(data, x)
        assert abs(v - ref.obj) <= 1e-8 * max(1.0, abs(ref.obj))
        np.testing.assert_allclose(u, u_ref, atol=1e-5)
    lam = np.asarray(s.lam)
    assert np.all(lam >= -1e-9) and np.allclose(lam.sum(1), 1.0)
    A, B = np.asarray(problem.system.A), np.asarray(problem.system.B)
    nxt = envelope_policy(env, X @ A.T + np.asarray(s.u) @ B.T)
    assert np.all(np.asarray(nxt.status) == Status.SOLVED)          # x+ in CS^M
    out = envelope_policy(env, np.array([[-5.0, 5.0]]))
    assert int(out.status[0]) == Status.PRIMAL_INFEASIBLE and np.isnan(out.u).all()
