"""Issue 14's bounded LP: the reduced lifted points (`reduce_lifted`) and the collapsed last
stage of the scenario tree (`RobustLMPC(collapse=True)`), each against an independent
computation."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from jlmpc.examples import robust_double_integrator
from jlmpc.ftocp import with_initial_state
from jlmpc.qfunctions import barycentric_lp
from jlmpc.robust import reduce_lifted, reduced_terminal
from jlmpc.solvers import Status, solve_qp
from jlmpc.terminals import lower_envelope, polyhedral_terminal


def _lifted(seed, K=400):
    rng = np.random.default_rng(seed)
    pts = rng.uniform([-6, -2], [1, 3], (K, 2))
    vals = 0.8 * np.abs(pts[:, 0]) + 0.3 * pts[:, 1] ** 2 + rng.uniform(0, 0.5, K)
    return pts, vals


def _inside(pts, rng, k):
    """k random convex combinations of the points (inside their hull)."""
    lam = rng.dirichlet(np.full(len(pts), 0.05), k)
    return lam @ pts


def _barycentric(points, values, x):
    """Q at x by the LP (4.14) over the points, Clarabel (independent of qhull)."""
    P, q, A, l, u = barycentric_lp(jnp.asarray(points), jnp.asarray(values),
                                   jnp.ones(len(points), bool), jnp.asarray(x))
    r = solve_qp(P, q, A, l, u, backend="clarabel")
    assert r.status == Status.SOLVED
    return float(r.obj)


@pytest.mark.parametrize("tol", [0.2, 0.02])
def test_reduced_envelope_is_an_upper_bound_within_the_certified_gap(tol):
    pts, vals = _lifted(0)
    red = reduce_lifted(pts, vals, tol)
    assert 0.0 <= red.gap <= tol and len(red.kept) < red.candidates <= len(pts)
    # the same CS~: every stored point inside the reduced hull, the same vertex set
    hull, hull_red = ConvexHull(pts), ConvexHull(red.points)
    assert hull_red.volume == pytest.approx(hull.volume, rel=1e-12)
    full, small = lower_envelope(pts, vals), lower_envelope(red.points, red.values)
    rng = np.random.default_rng(1)
    x = np.vstack([pts, _inside(pts, rng, 2000)])
    diff = small(jnp.asarray(x)) - full(jnp.asarray(x))
    assert float(diff.min()) >= -1e-9                     # Q_S >= Q~ on CS~
    assert float(diff.max()) <= red.gap + 1e-9            # the gap bounds it everywhere
    assert float(diff[: len(pts)].max()) == pytest.approx(red.gap, abs=1e-9)  # attained
    for xi in x[len(pts):len(pts) + 8]:                   # and Q_S is the LP over the kept
        assert float(small(jnp.asarray(xi))) == pytest.approx(
            _barycentric(red.points, red.values, xi), abs=1e-6)


def test_reduction_max_points_and_bad_input():
    pts, vals = _lifted(2)
    nv = len(ConvexHull(pts).vertices)
    red = reduce_lifted(pts, vals, 0.0, max_points=nv + 5)
    assert len(red.kept) == nv + 5 and red.gap > 0
    with pytest.raises(ValueError, match="max_points"):
        reduce_lifted(pts, vals, 0.1, max_points=nv - 1)
    with pytest.raises(ValueError, match="tol"):
        reduce_lifted(pts, vals, -1.0)
    with pytest.raises(ValueError, match="values"):
        reduce_lifted(pts, vals[:-1], 0.1)


def test_affine_data_reduce_to_the_hull_vertices():
    """Q~^0 = 0 on O (one plane): the hull's vertices, gap 0 (no qhull of flat lifted data)."""
    pts, _ = _lifted(5, 60)
    red = reduce_lifted(pts, 2.0 * pts[:, 0] - pts[:, 1] + 3.0, 1e-3)
    assert red.gap <= 1e-12 and len(red.kept) == len(ConvexHull(pts).vertices)


def test_more_data_keeps_the_reduced_lp_small():
    """The piece count depends on the tolerance, not on the amount of data."""
    sizes = []
    for K in (400, 1600, 6400):
        pts, vals = _lifted(3, K)
        vals = 0.8 * np.abs(pts[:, 0]) + 0.3 * pts[:, 1] ** 2       # exact samples of f
        term, red = reduced_terminal([(pts, vals)], rtol=1e-2)
        sizes.append((int(term.g_mask.sum()), len(lower_envelope(pts, vals).g)))
    assert sizes[-1][1] > 2 * sizes[0][1]                  # the full envelope grows
    assert sizes[-1][0] <= 1.5 * sizes[0][0] + 10          # the reduced one hardly


@pytest.fixture(scope="module")
def prob():
    return robust_double_integrator(N=3, mrpi_epsilon=1e-2)


def test_collapsed_last_stage_equals_the_leaf_form(prob):
    """(6.12) with the V leaves of each last input node sharing one terminal block (CS~ (-) W,
    Q~ at its worst over W) has the leaf form's optimum, domain and exploration state."""
    leaves = dataclasses.replace(prob.ctrl, collapse=False)
    assert prob.ctrl.collapse and prob.ctrl.num_terminal * prob.ctrl.V == leaves.num_terminal
    pts, vals = _lifted(4, 300)
    pts = np.vstack([pts * [0.5, 0.4], np.asarray(prob.O_vertices)])
    vals = np.concatenate([vals * 0.5, np.zeros(len(prob.O_vertices))])
    for term in (polyhedral_terminal(prob.O), polyhedral_terminal(points=pts, values=vals)):
        a, b = prob.ctrl.lp(term), leaves.lp(term)
        assert a.A.shape[0] < b.A.shape[0] / 1.8
        xa, sa = prob.ctrl.explore(a, [-1.0, 0.0])
        xb, sb = leaves.explore(b, [-1.0, 0.0])
        assert sa == sb == Status.SOLVED
        np.testing.assert_allclose(xa, xb, atol=1e-6)
        rng = np.random.default_rng(5)
        for x in np.vstack([rng.uniform([xa[0], -1.5], [1.0, 1.5], (12, 2)),
                            [[xa[0] - 0.05, 0.0]]]):
            ra = solve_qp(*with_initial_state(a, jnp.asarray(x)), backend="clarabel")
            rb = solve_qp(*with_initial_state(b, jnp.asarray(x)), backend="clarabel")
            assert (ra.status == Status.SOLVED) == (rb.status == Status.SOLVED)
            if rb.status == Status.SOLVED:
                assert float(ra.obj) == pytest.approx(float(rb.obj), abs=1e-6, rel=1e-6)
