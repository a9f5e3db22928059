"""The robust convex safe set in vertex form, (7.13)-(7.14) and (7.19): the columns X^j (states),
U^j (their inputs) and J^j (their costs-to-go, (7.15)-(7.16)), stored as rows.

    CS^j = {x : exists lambda >= 0, X^j lambda = x, 1'lambda = 1}           (7.14)
    CS^0 = O, U^0 = K v_o, J^0 = 0                                            (7.13), (7.19)

(u = K x is this repository's sign convention, `jlmpc.polytopes.lqr_gain`; the thesis writes
u = -K x.) Host-side facet forms for the LMPC (7.23): the hull of X^j, the graph
conv{(X_i, U_i)} = {(x, U lambda) : lambda in Lambda(x)} (the set of safe pairs of (7.20)), and
Q^j of (7.17) as the max of the planes of the lower facets of the lifted points (X_i, J_i).
`prune` keeps the vertices of the lower hull of (X_i, J_i): it changes neither CS^j nor Q^j
(tests/policy_robust/test_vertex_set.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from jlmpc.shapes import Arr, Float
from jlmpc.terminals import MaxAffine, lower_envelope


class VertexSafeSet(NamedTuple):
    """X [K, n] the columns of X^j (as rows), U [K, m] of U^j, J [K] of J^j."""

    X: Float[Arr, "K n"]
    U: Float[Arr, "K m"]
    J: Float[Arr, " K"]

    @property
    def size(self) -> int:
        return int(np.shape(self.X)[0])


class HForm(NamedTuple):
    """{z : H z <= h, E z = e} (E may have no rows: a full-dimensional set)."""

    H: np.ndarray
    h: np.ndarray
    E: np.ndarray
    e: np.ndarray

    def contains(self, z, tol: float = 1e-9):
        z = np.asarray(z, float)
        ok = np.all(z @ self.H.T <= self.h + tol, axis=-1)
        if len(self.e):
            ok &= np.all(np.abs(z @ self.E.T - self.e) <= tol * (1 + np.abs(self.e)), axis=-1)
        return ok


def goal_set(O_vertices, K) -> VertexSafeSet:
    """CS^0 = O with U^0 = K v_o and J^0 = 0 ((7.13), (7.19))."""
    V = np.asarray(O_vertices, float)
    K = np.atleast_2d(np.asarray(K, float))
    return VertexSafeSet(V, V @ K.T, np.zeros(len(V)))


def append(cs: VertexSafeSet, X, U, J) -> VertexSafeSet:
    """[X^{j-1}, new columns] (7.13), (7.19) and their costs-to-go."""
    return VertexSafeSet(np.vstack([cs.X, X]), np.vstack([cs.U, U]),
                         np.concatenate([cs.J, J]))


def hull_hform(points, tol: float = 1e-9) -> HForm:
    """Facets of conv(points) [K, d], also when the points span a lower-dimensional affine
    set (then equalities E z = e and the facets of the projected hull)."""
    P = np.asarray(points, float)
    c = P.mean(axis=0)
    _, sv, Vt = np.linalg.svd(P - c, full_matrices=True)
    scale = max(sv[0], 1.0) if len(sv) else 1.0
    r = int(np.sum(sv > tol * scale))
    B, N = Vt[:r], Vt[r:]                       # basis of the affine span, its complement
    E, e = N, N @ c
    Y = (P - c) @ B.T
    if r == 0:
        return HForm(np.zeros((0, P.shape[1])), np.zeros(0), E, e)
    if r == 1:
        Hy, hy = np.array([[1.0], [-1.0]]), np.array([Y.max(), -Y.min()])
    else:
        try:
            hull = ConvexHull(Y)
        except QhullError as err:
            raise ValueError(f"hull_hform: qhull failed ({err})") from err
        Hy, hy = hull.equations[:, :-1], -hull.equations[:, -1]
    H = Hy @ B
    h = hy + H @ c
    nrm = np.linalg.norm(H, axis=1, keepdims=True)
    H, h = H / nrm, h / nrm[:, 0]
    key = np.round(np.column_stack([H, h]), 10)
    _, keep = np.unique(key, axis=0, return_index=True)
    keep = np.sort(keep)
    return HForm(H[keep], h[keep], E, e)


def q_pieces(cs: VertexSafeSet, tol: float = 1e-6) -> MaxAffine:
    """Q^j (7.17) on CS^j as max_i (G_i x - g_i): the lower convex envelope of (X_i, J_i).
    Lower facets within `tol` of vertical (in qhull's unit-scaled coordinates) are dropped:
    they stand over collinear boundary points, whose envelope the adjacent facets already
    give, and their slopes (1e10 here) break the LP; equal to (7.17) to 1e-7 (tested)."""
    return lower_envelope(np.asarray(cs.X), np.asarray(cs.J), tol)


def padded(cs: VertexSafeSet, minimum: int = 64) -> VertexSafeSet:
    """The columns padded to a power of two by repeating the last one (same x, u, J: no LP
    value changes), so that jitted LPs compile once per size class."""
    from jlmpc.terminals import pow2_at_least

    K = cs.size
    size = pow2_at_least(K, minimum)
    idx = np.concatenate([np.arange(K), np.full(size - K, K - 1)])
    return VertexSafeSet(np.asarray(cs.X)[idx], np.asarray(cs.U)[idx], np.asarray(cs.J)[idx])


def prune(cs: VertexSafeSet, tol: float = 1e-9) -> VertexSafeSet:
    """The columns that are vertices of the lower hull of the lifted points (X_i, J_i) (and of
    the hull of X where J is affine): CS^j and Q^j unchanged; duplicates dropped."""
    X, U, J = (np.asarray(a, float) for a in cs)
    key = np.round(np.column_stack([X, J]), 12)
    _, first = np.unique(key, axis=0, return_index=True)
    X, U, J = X[np.sort(first)], U[np.sort(first)], J[np.sort(first)]
    n = X.shape[1]
    A1 = np.column_stack([X, np.ones(len(X))])
    coef, *_ = np.linalg.lstsq(A1, J, rcond=None)
    if np.max(np.abs(A1 @ coef - J)) <= 1e-9 * max(np.ptp(J), 1.0):
        keep = ConvexHull(X).vertices               # affine J: the hull of X suffices
    else:
        lifted = np.column_stack([X, J])
        scale = np.maximum(np.ptp(lifted, axis=0), 1e-12)
        hull = ConvexHull(lifted / scale)
        lower = hull.equations[:, n] < -tol
        keep = np.unique(hull.simplices[lower])
        keep = np.union1d(keep, ConvexHull(X).vertices)
    keep = np.sort(keep)
    return VertexSafeSet(X[keep], U[keep], J[keep])
