"""No silent wrong answers (issue 18, item 3): invalid inputs raise a ValueError naming the
argument when concrete, and give `Status.INVALID_INPUT` with NaN x, y, obj under tracing (jit,
vmap, a batch with one bad member) on every backend; OSQP under jit; the checks' cost."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from jlmpc.solvers import (
    IPM,
    OSQP,
    EqualityEliminated,
    Status,
    init,
    qp_structure,
    solve,
    solve_batch,
    solve_qp,
    update,
    usable,
)
from jlmpc.solvers import _validate as val

P0 = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 1.0]])
Q0 = np.array([1.0, -1.0, 0.5])
A0 = np.array([[1.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
L0 = np.array([0.5, -1.0, -1.0, -1.0])   # row 0 an equality (the eliminated solvers)
U0 = np.array([0.5, 1.0, 1.0, 1.0])
STRUCTURE = qp_structure(P0, A0, L0, U0)

#: name -> (backend, structure): every backend, and the reduced interior point.
SOLVERS = {"osqp": ("osqp", None), "clarabel": ("clarabel", None), "jax": ("jax", None),
           "jax-ipm": ("jax-ipm", None),
           "eliminated-ipm": (EqualityEliminated(IPM()), STRUCTURE)}


def _set(arr, idx, v):
    arr = arr.copy()
    arr[idx] = v
    return arr


#: name -> (changes to the valid QP, the eager message).
CASES = {
    "l>u": (dict(l=_set(L0, 1, 2.0)),
            r"solve_qp: arguments 'l' and 'u' have l\[1\] = 2\.0 > u\[1\] = 1\.0: each lower "
            r"bound must not exceed its upper bound"),
    "nan P": (dict(P=_set(P0, (0, 0), np.nan)), r"argument 'P' has P\[0, 0\] = nan: expected"),
    "inf P": (dict(P=_set(_set(P0, (1, 2), np.inf), (2, 1), np.inf)),
              r"argument 'P' has P\[1, 2\] = inf: expected finite"),
    "nan q": (dict(q=_set(Q0, 1, np.nan)), r"argument 'q' has q\[1\] = nan"),
    "inf q": (dict(q=_set(Q0, 2, -np.inf)), r"argument 'q' has q\[2\] = -inf"),
    "nan A": (dict(A=_set(A0, (3, 2), np.nan)), r"argument 'A' has A\[3, 2\] = nan"),
    "inf A": (dict(A=_set(A0, (0, 1), np.inf)), r"argument 'A' has A\[0, 1\] = inf"),
    "nan l": (dict(l=_set(L0, 2, np.nan)), r"argument 'l' has l\[2\] = nan"),
    "nan u": (dict(u=_set(U0, 3, np.nan)), r"argument 'u' has u\[3\] = nan"),
    "l=+inf": (dict(l=_set(L0, 3, np.inf), u=_set(U0, 3, np.inf)),
               r"argument 'l' has l\[3\] = inf: a lower bound must be below \+INF"),
    "l=INF": (dict(l=_set(L0, 3, 1e20), u=_set(U0, 3, 1e20)), r"'l' has l\[3\] = 1e\+20"),
    "u=-inf": (dict(l=_set(L0, 2, -np.inf), u=_set(U0, 2, -np.inf)),
               r"argument 'u' has u\[2\] = -inf: an upper bound must be above -INF"),
    "asymmetric P": (dict(P=_set(P0, (0, 1), 1.0)),
                     r"argument 'P' must be symmetric: P\[0, 1\] = 1\.0 but P\[1, 0\] = 0\.5"),
    "P = -P0": (dict(P=-P0), r"'P' must be positive semidefinite.*got P\[0, 0\] = -2\.0"),
    "indefinite P": (dict(P=np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])),
                     r"'P' must be positive semidefinite.*smallest eigenvalue of -(1\.0|0\.99)"),
    # every 2x2 principal minor >= 0, indefinite all the same (the jax-ipm reported SOLVED)
    "indefinite P, 3x3": (dict(P=np.array([[1.0, 0.9, -0.9], [0.9, 1.0, 0.9],
                                           [-0.9, 0.9, 1.0]])),
                          r"'P' must be positive semidefinite.*smallest eigenvalue of -0\.8"),
}


def _qp(case):
    return dict(P=P0, q=Q0, A=A0, l=L0, u=U0) | CASES[case][0]


def _call(name, **kw):
    backend, structure = SOLVERS[name]
    return solve_qp(**kw, backend=backend, structure=structure)


@functools.cache
def _jitted(name):
    return jax.jit(lambda P, q, A, l, u: _call(name, P=P, q=q, A=A, l=l, u=u))


def _assert_invalid(sol, rows=None):
    rows = ... if rows is None else rows
    status = np.asarray(sol.status)[rows]
    assert np.all(status == Status.INVALID_INPUT), status
    assert not np.any(usable(status))
    for field in (sol.x, sol.y, sol.obj):
        assert np.all(np.isnan(np.asarray(field)[rows]))


@pytest.mark.parametrize("name", list(SOLVERS))
@pytest.mark.parametrize("case", list(CASES))
def test_invalid_input_raises_eagerly_naming_the_argument(case, name):
    with pytest.raises(ValueError, match=CASES[case][1]):
        _call(name, **_qp(case))


#: the jitted tests' solvers; the eliminated interior point (its reduction is the one the
#: "jax" backend's eliminated ADMM also uses) with -m slow (CI budget)
JIT_SOLVERS = [pytest.param(n, marks=pytest.mark.slow) if n == "eliminated-ipm" else n
               for n in SOLVERS]


@pytest.mark.parametrize("name", JIT_SOLVERS)
def test_invalid_input_under_jit_is_a_status_with_nan_outputs(name):
    f = _jitted(name)
    ok = f(P0, Q0, A0, L0, U0)
    assert int(ok.status) == Status.SOLVED
    for case in CASES:
        sol = f(**_qp(case))
        _assert_invalid(sol)
        assert Status(int(sol.status)).message == Status.INVALID_INPUT.message, case


@pytest.mark.parametrize("name", list(SOLVERS))
def test_non_square_p_is_a_named_error_eagerly_and_when_traced(name):
    P = np.eye(3)[:, :2]
    with pytest.raises(ValueError, match="'P' must have shape"):
        _call(name, P=P, q=Q0, A=A0, l=L0, u=U0)
    with pytest.raises(ValueError, match="'P' must have shape"):
        _jitted(name)(P, Q0, A0, L0, U0)


def test_invalid_input_message_is_described():
    assert Status.INVALID_INPUT == 7 and not usable(Status.INVALID_INPUT)
    assert "invalid input" in Status.INVALID_INPUT.message


# ----------------------------------------------------------------------------- batches

BAD = 2


def _batch():
    rng = np.random.default_rng(0)
    Q = Q0 + 0.2 * rng.normal(size=(5, 3))
    L, U = np.tile(L0, (5, 1)), np.tile(U0, (5, 1))
    Lbad = L.copy()
    Lbad[BAD, 1] = 2.0                         # l > u in member 2 only
    return Q, L, U, Lbad


def _assert_others_as(sol, ref, keep):
    """The members `keep` of sol equal ref (solved without the bad member): same statuses and
    iterations, x to the last bits of a batched product."""
    ref_status = np.asarray(ref.status)
    assert np.all(ref_status == Status.SOLVED)
    np.testing.assert_array_equal(np.asarray(sol.status)[keep], ref_status)
    np.testing.assert_array_equal(np.asarray(sol.iterations)[keep], np.asarray(ref.iterations))
    np.testing.assert_allclose(np.asarray(sol.x)[keep], np.asarray(ref.x), rtol=0, atol=1e-12)


KEEP = [b for b in range(5) if b != BAD]


@pytest.mark.parametrize("name", JIT_SOLVERS)
def test_vmap_with_one_bad_member(name):
    """Under jit(vmap): only the bad member is INVALID_INPUT; the others equal their own
    unbatched solves (JAX), or the vmapped batch without the bad member (host: one callback,
    one session, so warm starts run from member to member)."""
    Q, L, U, Lbad = _batch()
    f = _jitted(name)
    vf = jax.jit(jax.vmap(f, in_axes=(None, 0, None, 0, 0)))
    sol = vf(P0, Q, A0, Lbad, U)
    _assert_invalid(sol, BAD)
    if name in ("osqp", "clarabel"):
        ref = vf(P0, Q[KEEP], A0, L[KEEP], U[KEEP])
    else:
        ref = jax.tree_util.tree_map(lambda *a: np.stack(a),
                                     *[f(P0, Q[b], A0, L[b], U[b]) for b in KEEP])
    _assert_others_as(sol, ref, KEEP)


@pytest.mark.parametrize("backend", ["osqp", "clarabel"])
def test_host_solve_batch_with_one_bad_member(backend):
    """A host state's batch: the bad member is not sent to the session (fresh states: a
    session warm-starts from its last solve)."""
    Q, L, U, Lbad = _batch()
    sol = solve_batch(init(backend, P0, A0), Q, Lbad, U)
    _assert_invalid(sol, BAD)
    _assert_others_as(sol, solve_batch(init(backend, P0, A0), Q[KEEP], L[KEEP], U[KEEP]), KEEP)


@pytest.mark.parametrize("backend", ["osqp", "clarabel", "jax"])
def test_batched_solve_qp_names_the_problem_or_gives_statuses(backend):
    """Eagerly with check=True: the error names the problem. With check=False the batch is
    solved, for "jax" by the jitted shared-state batch of `EqualityEliminated(ADMM)` (the
    structure read from NumPy P, A; calibration on the first problems, then `solve_batch`),
    the bad member among the calibration problems. The reference is the
    same batch with the bad member replaced by a valid one (member 0: the problem the
    calibration puts in its place), so every other member must come out bit for bit."""
    Q, L, U, Lbad = _batch()
    msg = r"solve_qp: problem 2 of the batch: arguments 'l' and 'u' have l\[1\] = 2\.0 >"
    with pytest.raises(ValueError, match=msg):
        solve_qp(P0, Q, A0, Lbad, U, backend=backend)
    sol = solve_qp(P0, Q, A0, Lbad, U, backend=backend, check=False)
    _assert_invalid(sol, BAD)
    Qr, Lr, Ur = Q.copy(), L.copy(), U.copy()
    Qr[BAD], Lr[BAD], Ur[BAD] = Q[0], L[0], U[0]
    ref = solve_qp(P0, Qr, A0, Lr, Ur, backend=backend)
    _assert_others_as(sol, jax.tree_util.tree_map(lambda a: np.asarray(a)[KEEP], ref), KEEP)
    np.testing.assert_array_equal(np.asarray(sol.x)[KEEP], np.asarray(ref.x)[KEEP])


def test_a_state_with_an_invalid_p_flags_every_solve():
    Q, L, U, _ = _batch()
    f = jax.jit(lambda P: solve_batch(init("jax-ipm", P, jnp.asarray(A0)), Q, L, U))
    _assert_invalid(f(jnp.asarray(-P0)))
    assert np.all(np.asarray(f(jnp.asarray(P0)).status) == Status.SOLVED)


# ----------------------------------------------------------------------------- OSQP, host

def test_osqp_under_jit_matches_eager():
    eager = solve_qp(P0, Q0, A0, L0, U0, backend="osqp")
    traced = jax.jit(lambda q: solve_qp(P0, q, A0, L0, U0, backend="osqp"))(jnp.asarray(Q0))
    assert int(traced.status) == int(eager.status) == Status.SOLVED
    np.testing.assert_array_equal(np.asarray(traced.x), eager.x)
    np.testing.assert_array_equal(np.asarray(traced.y), eager.y)


def test_osqp_session_refusing_data_is_a_status_not_an_exception():
    """The former crash under jit: OSQP's own validation raised inside the callback."""
    session = OSQP().session()
    r = session.solve(P0, Q0, A0, _set(L0, 1, 2.0), U0)
    assert r.status == Status.NUMERICAL_ERROR and np.all(np.isnan(r.x))
    assert session.solve(P0, Q0, A0, L0, U0).status == Status.SOLVED   # set up anew


@pytest.mark.parametrize("backend", ["osqp", "clarabel", "jax"])
def test_init_and_update_name_invalid_matrices(backend):
    with pytest.raises(ValueError, match=r"init: argument 'P' must be positive semidefinite"):
        init(backend, -P0, A0)
    with pytest.raises(ValueError, match=r"init: argument 'A' has A\[3, 2\] = nan"):
        init(backend, P0, _set(A0, (3, 2), np.nan))
    if backend == "jax":   # calibration problems (unused by the host solvers)
        with pytest.raises(ValueError, match=r"init: problem 1 of the batch: argument 'q'"):
            init(backend, P0, A0, np.tile(L0, (2, 1)), np.tile(U0, (2, 1)),
                 np.stack([Q0, _set(Q0, 0, np.nan)]))
    else:
        state = init(backend, P0, A0)
        with pytest.raises(ValueError, match=r"update: argument 'P' must be symmetric"):
            update(state, P=_set(P0, (0, 1), 1.0))


@pytest.mark.parametrize("backend", ["osqp", "clarabel"])
def test_host_state_checks_p_once_and_vectors_per_call(backend, monkeypatch):
    ref = solve_qp(P0, Q0, A0, L0, U0, backend=backend)
    calls = []
    p_error = val.p_error
    monkeypatch.setattr(val, "p_error", lambda *a, **k: calls.append(1) or p_error(*a, **k))
    pattern = sp.csc_matrix(A0)
    state = init(backend, sp.csc_matrix(np.triu(P0)), pattern)  # OSQP's upper-triangle form
    assert len(calls) == 1
    for _ in range(3):
        state = update(state, A_data=pattern.data)
        r = solve(state, Q0, L0, U0)
        assert r.status == Status.SOLVED
        np.testing.assert_allclose(r.x, ref.x, atol=1e-6)
        _assert_invalid(solve(state, _set(Q0, 0, np.nan), L0, U0))
    assert len(calls) == 1
    bad = update(state, A_data=_set(pattern.data, 0, np.inf))
    _assert_invalid(solve(bad, Q0, L0, U0))
    good = update(bad, A_data=pattern.data)
    assert solve(good, Q0, L0, U0).status == Status.SOLVED and len(calls) == 1


# ----------------------------------------------------------------------------- P's tests

@pytest.mark.parametrize("P,ok", [
    (np.diag([1.0, -1e-12]), True),               # within 1e-9 max|P_ij|
    (np.diag([1.0, -1e-6]), False),
    (np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]), True),   # singular PSD
    (np.zeros((3, 3)), True),                     # an LP
    (np.diag([1e-12, -1e-12]), False),            # relative to max|P_ij|, not absolute
    (sp.block_diag([np.eye(2)] * 20 + [np.array([[1.0, 2.0], [2.0, 1.0]])]), False),
    (sp.block_diag([np.array([[2.0, 1.0], [1.0, 2.0]])] * 20), True),
    (sp.triu(sp.csc_matrix(P0)), True),           # sparse upper triangle (OSQP's form)
    (sp.csc_matrix(_set(P0, (1, 0), 0.25)), False),   # sparse with a lower part: asymmetric
    (np.array([[1.0, 0.9, -0.9], [0.9, 1.0, 0.9], [-0.9, 0.9, 1.0]]), False),
])
def test_numpy_p_check_and_its_tolerance(P, ok):
    assert (val.p_error(P) is None) == ok


def test_float32_p_gets_a_float32_tolerance():
    P = (P0 + np.array([[0.0, 1e-7, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])).astype(np.float32)
    assert val.p_error(P) is None
    assert val.p_error(P.astype(np.float64)) is not None
    assert val.tolerance(np.float64) == val.RTOL


def test_traced_p_check_matches_the_numpy_one():
    """The traced test (one Cholesky, skipped for a diagonal P) agrees with the NumPy one."""
    f = jax.jit(val.invalid_matrices)
    A = jnp.asarray(A0)
    for P in [P0, -P0, CASES["indefinite P"][0]["P"], CASES["indefinite P, 3x3"][0]["P"],
              np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]), np.zeros((3, 3)),
              np.diag([1.0, -1e-12, 2.0]), np.diag([1.0, -1e-6, 2.0]),
              CASES["asymmetric P"][0]["P"], CASES["inf P"][0]["P"]]:
        assert bool(f(jnp.asarray(P), A)) == (val.p_error(P) is not None), P
    assert bool(f(jnp.asarray(P0), jnp.asarray(CASES["nan A"][0]["A"])))
    P32 = jnp.asarray(np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]), jnp.float32)
    assert not bool(f(P32, jnp.asarray(A0, jnp.float32)))
