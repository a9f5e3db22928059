"""Polytope operations against closed forms and brute force."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from jlmpc.polytopes import (
    distance_1norm,
    from_vertices,
    lqr_gain,
    minkowski_sum,
    mrpi_outer,
    pontryagin_difference,
    robust_reachable_vertices,
    support,
    vertices,
)
from jlmpc.sets import box, polytope

A = np.array([[1.0, 1.0], [0.0, 1.0]])
B = np.array([[0.0], [1.0]])
W = box(-0.1, 0.1, dim=2)


def inside(V, P, tol=1e-9):
    H, h = np.asarray(P.as_polytope().H), np.asarray(P.as_polytope().h)
    return np.all(V @ H.T <= h + tol)


def test_vertices_and_support_of_a_box():
    b = box([-1.0, -2.0], [3.0, 0.5])
    V = vertices(b)
    assert sorted(map(tuple, np.round(V, 12))) == [(-1.0, -2.0), (-1.0, 0.5), (3.0, -2.0),
                                                   (3.0, 0.5)]
    rng = np.random.default_rng(0)
    for d in rng.normal(size=(10, 2)):
        assert support(b, d) == pytest.approx(np.max(V @ d), abs=1e-8)
    assert support(polytope(np.array([[1.0, 0.0]]), np.array([1.0])), [0.0, 1.0]) == np.inf


def test_h_v_round_trip_on_a_random_polygon():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(30, 2))
    P = from_vertices(pts)
    V = vertices(P)
    assert inside(pts, P)
    hull_pts = pts[ConvexHull(pts).vertices]
    np.testing.assert_allclose(sorted(map(tuple, np.round(V, 9))),
                               sorted(map(tuple, np.round(hull_pts, 9))))


def test_minkowski_sum_of_boxes_is_a_box():
    S = minkowski_sum(box([-1.0, 0.0], [1.0, 2.0]), box([-0.5, -1.0], [0.5, 1.0]))
    V = vertices(S)
    np.testing.assert_allclose(V.min(0), [-1.5, -1.0], atol=1e-9)
    np.testing.assert_allclose(V.max(0), [1.5, 3.0], atol=1e-9)
    assert len(V) == 4


def test_pontryagin_then_minkowski_gives_back_a_subset():
    rng = np.random.default_rng(2)
    P = from_vertices(rng.normal(size=(25, 2)) * 3)
    Q = from_vertices(rng.normal(size=(6, 2)) * 0.2)
    D = pontryagin_difference(P, Q)
    back = minkowski_sum(D, Q)
    assert inside(vertices(back), P, tol=1e-7)
    # and every x in D plus every vertex of Q is in P (the definition)
    for v in vertices(D):
        assert inside(v + vertices(Q), P, tol=1e-7)


def test_distance_1norm_to_a_box_has_a_closed_form():
    b = box([-1.0, -1.0], [1.0, 2.0])
    rng = np.random.default_rng(3)
    for x in rng.uniform(-4, 4, size=(10, 2)):
        lo, hi = np.asarray(b.lower), np.asarray(b.upper)
        want = np.sum(np.maximum(0, lo - x) + np.maximum(0, x - hi))
        assert distance_1norm(x, b) == pytest.approx(want, abs=1e-8)


def test_mrpi_is_invariant_and_contains_the_reachable_sets():
    K = lqr_gain(A, B, np.eye(2), np.eye(1))
    Acl = A + B @ K
    assert np.max(np.abs(np.linalg.eigvals(Acl))) < 1
    m = mrpi_outer(Acl, W, epsilon=1e-4)
    F = m.set
    VF, VW = vertices(F), vertices(W)
    # robust positive invariance: A_cl v + w in F for every vertex pair (convexity)
    assert inside(((VF @ Acl.T)[:, None, :] + VW[None]).reshape(-1, 2), F, tol=1e-9)
    # contains every exact reachable set from the origin (F_inf is their limit)
    for R in robust_reachable_vertices(Acl, np.zeros(2), W, 25):
        assert inside(R, F, tol=1e-9)
    # and it is tight: the reachable set after many steps comes within epsilon of it
    R = robust_reachable_vertices(Acl, np.zeros(2), W, 40)[-1]
    for d in np.eye(2):
        assert support(F, d) - np.max(R @ d) <= m.epsilon + 1e-6


def test_reachable_sets_contain_sampled_closed_loops():
    K = lqr_gain(A, B, np.eye(2), np.eye(1))
    Acl = A + B @ K
    x0 = np.array([-2.0, 1.0])
    R = robust_reachable_vertices(Acl, x0, W, 6)
    rng = np.random.default_rng(4)
    x = np.tile(x0, (500, 1))
    for t in range(6):
        x = x @ Acl.T + rng.uniform(-0.1, 0.1, size=x.shape)
        assert inside(x, from_vertices(R[t + 1]), tol=1e-9)


def test_bad_inputs():
    with pytest.raises(ValueError, match="origin in its interior"):
        mrpi_outer(A + B @ lqr_gain(A, B, np.eye(2), np.eye(1)), box(0.0, 1.0, dim=2))
    with pytest.raises(ValueError, match="Schur stable"):
        mrpi_outer(2 * np.eye(2), W, s_max=5)
