"""The front door (`solve_qp`, `init`/`solve`/`solve_batch`, `as_solver`): jit/vmap paths equal a
loop, no recompilation, the structure decided by type (never by tracing), bad input, the
result type (statuses with messages, stats) and the one usable rule."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.solvers import (
    ADMM,
    IPM,
    OSQP,
    Clarabel,
    ClarabelSettings,
    EqualityEliminated,
    JaxQPSettings,
    Solution,
    Status,
    as_solver,
    init,
    qp_structure,
    solve,
    solve_qp,
    usable,
)
from tests.helpers import compilations
from tests.solvers.problems import feasible_di, random_qp


@pytest.mark.parametrize("backend", ["osqp", "clarabel"])
def test_host_jit_and_vmap_equal_a_loop(backend):
    rng = np.random.default_rng(2)
    P, q, A, l, u = random_qp(rng)
    qs = q + 0.3 * rng.normal(size=(6, q.size))
    loop = [solve_qp(P, qi, A, l, u, backend=backend) for qi in qs]
    f = jax.jit(lambda qi: solve_qp(P, qi, A, l, u, backend=backend))
    batched = jax.vmap(f)(jnp.asarray(qs))
    eager_batch = solve_qp(P, qs, A, l, u, backend=backend)
    for i, r in enumerate(loop):
        np.testing.assert_allclose(batched.x[i], r.x, atol=1e-9)
        np.testing.assert_allclose(eager_batch.x[i], r.x, atol=1e-9)
        assert int(batched.status[i]) == r.status


def test_host_jitted_call_does_not_recompile():
    P, q, A, l, u = random_qp(np.random.default_rng(4))
    f = jax.jit(lambda qi: solve_qp(P, qi, A, l, u).obj)
    f(jnp.asarray(q))
    assert compilations(f, jnp.asarray(q + 1.0)) == 0


def test_jax_eager_call_does_not_recompile_on_new_numbers():
    (P, q, A, l, u), _ = feasible_di(1)
    solve_qp(P, q * 2.0, A, l, u, backend="jax")
    l2, u2 = l.copy(), u.copy()
    l2[:2] = u2[:2] = [0.3, -0.2]
    assert compilations(solve_qp, P, q * 3.0, A, l2, u2, backend="jax") == 0


def test_structure_is_decided_by_type_not_by_tracing():
    """NumPy P, A are host data: their structure is read (for backend "jax": the equality
    rows eliminated). JAX arrays get the dense structure, eagerly and under jit alike, so the
    same call gives the same iterations either way."""
    (P, q, A, l, u), _ = feasible_di(1, N=6)
    st = qp_structure(P, A, l, u)
    assert st.eq_full_rank and st.row_kind is not None
    assert isinstance(as_solver("jax", None, st), EqualityEliminated)
    host = solve_qp(P, q, A, l, u, backend="jax")
    eager = solve_qp(*(jnp.asarray(a) for a in (P, q, A, l, u)), backend="jax")
    traced = jax.jit(lambda *a: solve_qp(*a, backend="jax"))(
        *(jnp.asarray(a) for a in (P, q, A, l, u)))
    assert int(eager.iterations) == int(traced.iterations)
    np.testing.assert_array_equal(np.asarray(eager.x), np.asarray(traced.x))
    explicit = jax.jit(lambda *a: solve_qp(*a, backend="jax", structure=st))(
        *(jnp.asarray(a) for a in (P, q, A, l, u)))
    assert int(explicit.iterations) == int(host.iterations)
    np.testing.assert_allclose(np.asarray(explicit.x), np.asarray(host.x), rtol=1e-12,
                               atol=1e-12)


def test_solution_type_stats_and_messages():
    (P, q, A, l, u), ref = feasible_di(1, N=5)
    for backend in ("osqp", "clarabel", "jax", "jax-ipm"):
        r = solve_qp(P, q, A, l, u, backend=backend)
        assert isinstance(r, Solution) and int(r.status) == Status.SOLVED, backend
        assert r.message == Status.SOLVED.message
        assert int(r.stats.iterations) == int(r.iterations) >= 1
        assert float(r.stats.prim_res) <= 1e-5 and float(r.stats.dual_res) <= 1e-4, backend
        assert abs(float(r.obj) - ref.obj) <= 1e-5 * max(1.0, abs(ref.obj)), backend
    assert all(isinstance(s.message, str) and s.message for s in Status)


def test_usable_rule():
    good = [Status.SOLVED, Status.SOLVED_INACCURATE]
    assert all(usable(s) for s in good) and usable(0) and usable(np.int32(1))
    assert not any(usable(s) for s in Status if s not in good)
    n = len(Status)
    arr = jnp.arange(n, dtype=jnp.int32)
    np.testing.assert_array_equal(np.asarray(usable(arr)), [True, True] + [False] * (n - 2))
    np.testing.assert_array_equal(usable(np.arange(n)), [True, True] + [False] * (n - 2))


SOLVER_OBJECTS = {
    "osqp": OSQP(), "clarabel": Clarabel(), "admm": ADMM(JaxQPSettings(rho_rule="adaptive")),
    "ipm": IPM(), "eliminated-ipm": EqualityEliminated(IPM()),
    "eliminated-admm": EqualityEliminated(ADMM(JaxQPSettings(rho_rule="adaptive"))),
}


# the two eliminated wrappers and the interior point with -m slow (CI budget; the JAX
# solvers share the front door, checked by default with the ADMM; tests/solvers/test_eq_elim.py
# checks the reduction itself against Clarabel)
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow)
                                  if n.startswith("eliminated") or n == "ipm" else n
                                  for n in SOLVER_OBJECTS])
def test_init_solve_equals_solve_qp_for_every_solver(name):
    """init once + solve equals the one-call solve_qp (the same solver object)."""
    (P, q, A, l, u), _ = feasible_di(2, N=3)
    solver = SOLVER_OBJECTS[name]
    st = None if name in ("osqp", "clarabel") else qp_structure(P, A, l, u)
    a = solve(init(solver, P, A, l, u, q, structure=st), q, l, u)
    b = solve_qp(P, q, A, l, u, backend=solver, structure=st)
    assert int(a.status) == int(b.status) == Status.SOLVED, solver
    np.testing.assert_allclose(np.asarray(a.x), np.asarray(b.x), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("case,match", [
    (dict(q=np.zeros(3)), "'P' must have shape"),
    (dict(A=np.zeros((10, 3))), "'A' must have shape"),
    (dict(u=np.zeros(4)), "'u' must have shape"),
    (dict(P=-np.eye(8)), "positive semidefinite"),
    (dict(P=np.triu(np.ones((8, 8)))), "symmetric"),
    (dict(l=np.full(10, 2.0), u=np.full(10, 1.0)), "l <= u"),
])
@pytest.mark.parametrize("backend", ["osqp", "jax"])
def test_bad_input_names_the_argument(case, match, backend):
    P, q, A, l, u = random_qp(np.random.default_rng(0))
    args = dict(P=P, q=q, A=A, l=l, u=u) | case
    with pytest.raises(ValueError, match=match):
        solve_qp(**args, backend=backend)


def test_bad_backend_settings_and_state_arguments():
    P, q, A, l, u = random_qp(np.random.default_rng(0))
    with pytest.raises(ValueError, match="'backend'"):
        solve_qp(P, q, A, l, u, backend="gurobi")
    with pytest.raises(ValueError, match="'backend'"):
        solve_qp(P, q, A, l, u, backend=object())
    with pytest.raises(ValueError, match="'settings'"):
        solve_qp(P, q, A, l, u, backend="osqp", settings=ClarabelSettings())
    with pytest.raises(ValueError, match="'settings'"):
        solve_qp(P, q, A, l, u, backend=OSQP(), settings=ClarabelSettings())
    with pytest.raises(ValueError, match="'structure'"):
        solve_qp(P, q, A, l, u, backend="osqp", structure=qp_structure(P, A))
    with pytest.raises(ValueError, match="row kinds"):
        init(EqualityEliminated(IPM()), jnp.asarray(P), jnp.asarray(A), l, u)
    state = init("jax", P, A, l, u)
    with pytest.raises(ValueError, match="'q'"):
        solve(state, q[:-1], l, u)
    with pytest.raises(ValueError, match="'l' and 'u'"):
        init("jax", P, A, l)
