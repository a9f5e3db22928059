"""Q^{j-1} in the LMPC's LP (7.23) with nearly duplicated columns (issue 15): the steep planes
they make (slopes ~1e6: Clarabel and the interior point failed on CS^11 of Section 7.5.2), the
exact split `q_split` that avoids them, and the LPs against scipy's HiGHS on the barycentric
form (an independent formulation and solver). Fast except the batched interior point (its
compilation takes ~10 s: slow)."""

import jax
import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from jlmpc.policy_robust.lmpc import (
    algorithm1_one_by_one,
    algorithm1_problems,
    safe_set_forms,
    solve_algorithm1,
)
from jlmpc.policy_robust.problem import section_7_5
from jlmpc.policy_robust.qfunction import clarabel_barycentric, clarabel_safe_policy
from jlmpc.policy_robust.vertex_set import VertexSafeSet, q_pieces, q_split
from jlmpc.solvers import Status

jax.config.update("jax_enable_x64", True)
STATES = np.array([[1.0, 0.5], [-2.0, 1.0], [3.0, -1.5], [0.3, -0.2], [3.9, -1.95]])


def _steep_set(p, rel=1e-8, dj=0.05, seed=0):
    """O's vertices (J = 0), random columns in [-4, 4]^2 and four boundary ones, J about
    10 |x|_1; then the vertex [4, -2] again, 1e-8 of its norm inside, with J lower by 0.05 (as
    on CS^11, where two predictions reach [9, -2.2] within 1.2e-9 with J 6e-3 apart)."""
    rng = np.random.default_rng(seed)
    X = np.vstack([p.O_vertices, rng.uniform(-4, 4, (30, 2)),
                   [[4.0, -2.0], [-4.0, 2.0], [4.0, 1.0], [-4.0, -1.0]]])
    J = 10 * np.abs(X).sum(1) + rng.uniform(0, 3, len(X))
    J[:len(p.O_vertices)] = 0.0
    v = len(X) - 4
    X = np.vstack([X, X[v] * (1 - rel)])
    J = np.append(J, J[v] - dj)
    return VertexSafeSet(X, np.clip(X @ p.K.T, -1, 1), J)


@pytest.fixture(scope="module")
def case():
    p = section_7_5()
    return p, _steep_set(p)


def _highs(q, A, lo, hi):
    """min q'z s.t. lo <= A z <= hi by HiGHS (variables free)."""
    eq = (lo == hi)
    ub, lb = (hi < 1e19) & ~eq, (lo > -1e19) & ~eq
    r = linprog(q, A_ub=np.vstack([A[ub], -A[lb]]), b_ub=np.concatenate([hi[ub], -lo[lb]]),
                A_eq=A[eq] if eq.any() else None, b_eq=hi[eq] if eq.any() else None,
                bounds=(None, None), method="highs",
                options={"primal_feasibility_tolerance": 1e-9,
                         "dual_feasibility_tolerance": 1e-9})
    return r.fun if r.status == 0 else np.inf


def _split_value(s, x):
    """Q(x) from the split's identity (`QSplit`) by HiGHS: variables (Y, theta, mu, t)."""
    n, r = s.G.shape[1], len(s.J2)
    q = np.concatenate([np.zeros(n + 1), s.J2, [1.0]])
    rows = [np.column_stack([s.G, -s.g, np.zeros((len(s.g), r)), -np.ones(len(s.g))]),
            np.column_stack([s.hull.H, -s.hull.h, np.zeros((len(s.hull.h), r + 1))])]
    A_ub = np.vstack(rows)
    A_eq = np.vstack([np.column_stack([np.eye(n), np.zeros((n, 1)), s.X2.T, np.zeros((n, 1))]),
                      np.concatenate([np.zeros(n), [1.0], np.ones(r), [0.0]])])
    b_eq = np.concatenate([x, [1.0]])
    bounds = [(None, None)] * n + [(0, None)] * (r + 1) + [(None, None)]
    res = linprog(q, A_ub=A_ub, b_ub=np.zeros(len(A_ub)), A_eq=A_eq, b_eq=b_eq,
                  bounds=bounds, method="highs",
                  options={"primal_feasibility_tolerance": 1e-9,
                           "dual_feasibility_tolerance": 1e-9})
    assert res.status == 0
    return res.fun


def test_nearly_duplicated_columns_make_steep_planes_the_split_does_not(case):
    _, cs = case
    assert np.linalg.norm(q_pieces(cs).G, axis=1).max() > 1e6        # the failure's rows
    s = q_split(cs)
    assert 1 <= len(s.J2) <= 2
    assert np.linalg.norm(s.G, axis=1).max() < 1e4
    assert len(s.S1) + len(s.J2) == cs.size


def test_split_value_equals_the_barycentric_lp(case):
    """Exact: at random states and at states near the boundary edges at the duplicated
    vertex [4, -2] (over the sliver facets of slope ~1e6: within 1e-8 of those edges Q itself
    moves by ~1e-2 per 1e-8 across them, more than any solver's tolerance resolves)."""
    _, cs = case
    s = q_split(cs)
    rng = np.random.default_rng(1)
    X = np.asarray(cs.X)
    hull = ConvexHull(X)
    iv = int(np.argmin(np.linalg.norm(X - [4.0, -2.0], axis=1)))       # the outer copy
    nb = {int(j) for e in hull.simplices if iv in e for j in e} - {iv}
    c = X.mean(0)
    edge = [X[iv] + t * (X[j] - X[iv]) for j in sorted(nb) for t in (1e-3, 0.1, 0.5)]
    near = [e + 1e-3 * (c - e) for e in edge]                         # 1e-3 of the way in
    pts = np.vstack([rng.dirichlet(np.full(cs.size, 0.3), 20) @ X, near])
    got = np.array([_split_value(s, x) for x in pts])
    ref = np.array([clarabel_barycentric(cs.X, cs.J, x) for x in pts])
    np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-8)


def test_lmpc_lp_split_equals_highs_on_the_barycentric_form(case):
    """The N + 1 LPs of (7.23) with the split (Clarabel) equal HiGHS on the LPs with one
    multiplier per column (no planes at all); the planes form has rows |a| > 1e6."""
    p, cs = case
    forms = safe_set_forms(cs)
    planes = algorithm1_problems(p, forms, "planes")
    assert max(np.abs(pr.A).max() for pr in planes.problems) > 1e6
    split = algorithm1_problems(p, forms)
    assert max(np.abs(pr.A).max() for pr in split.problems) < 1e4
    bary = algorithm1_problems(p, forms, "barycentric")
    for x in STATES:
        got = algorithm1_one_by_one(split, x)
        for (o, st, _), pr in zip(got, bary.problems):
            ref = _highs(pr.q, pr.A, *pr.bounds(x))
            assert st == Status.SOLVED
            np.testing.assert_allclose(o, ref, rtol=1e-8, atol=1e-8)


def test_clarabel_safe_policy_is_an_optimal_input(case):
    """The fallback of the predicted trees: Q^j(x) and u = U lambda* of an optimal lambda."""
    _, cs = case
    X, U, J = (np.asarray(a) for a in cs)
    for x in STATES:
        u, q = clarabel_safe_policy(cs, x)
        np.testing.assert_allclose(q, clarabel_barycentric(X, J, x, True), rtol=1e-9)
        # an optimal lambda attains u: the LP with U'lambda = u keeps the optimum
        K = len(J)
        r = linprog(J, A_eq=np.vstack([X.T, np.ones(K), U.T]),
                    b_eq=np.concatenate([x, [1.0], u]), bounds=(0, None), method="highs")
        assert r.status == 0
        np.testing.assert_allclose(r.fun, q, rtol=1e-7, atol=1e-7)


@pytest.mark.slow
def test_algorithm1_batched_split_equals_highs(case):
    """The batched interior point (the closed loops' path) on the split LPs, no fallback."""
    p, cs = case
    forms = safe_set_forms(cs)
    alg = algorithm1_problems(p, forms)
    bary = algorithm1_problems(p, forms, "barycentric")
    sol, shape = solve_algorithm1(alg, STATES, fallback=False)
    obj, st = sol.obj.reshape(shape), sol.status.reshape(shape)
    assert np.all(st == Status.SOLVED)
    for b, x in enumerate(STATES):
        ref = [_highs(pr.q, pr.A, *pr.bounds(x)) for pr in bary.problems]
        np.testing.assert_allclose(obj[b], ref, rtol=1e-6, atol=1e-6)
