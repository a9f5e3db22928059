"""The robust convex safe set in vertex form, (7.13)-(7.14) and (7.19): the columns X^j (states),
U^j (their inputs) and J^j (their costs-to-go, (7.15)-(7.16)), stored as rows.

    CS^j = {x : exists lambda >= 0, X^j lambda = x, 1'lambda = 1}           (7.14)
    CS^0 = O, U^0 = K v_o, J^0 = 0                                            (7.13), (7.19)

(u = K x is this repository's sign convention, `jlmpc.polytopes.lqr_gain`; the thesis writes
u = -K x.) Host-side facet forms for the LMPC (7.23): the hull of X^j, the graph
conv{(X_i, U_i)} = {(x, U lambda) : lambda in Lambda(x)} (the set of safe pairs of (7.20)), and
Q^j of (7.17) as the max of the planes of the lower facets of the lifted points (X_i, J_i)
(`q_pieces`), and the exact split of (7.17) that the LMPC's LP uses (`q_split`: those planes
for most columns, multipliers for the few that make nearly vertical facets).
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


class QSplit(NamedTuple):
    """Q^j (7.17) split over two sets of columns, exactly: S1 in facet form (the planes of its
    lower envelope, G x - g, and its hull), S2 = (X2, J2) as columns with multipliers:

        Q^j(x) = min { theta Q1(y) + J2' mu : x = theta y + X2' mu, y in conv S1,
                       theta + 1'mu = 1, theta, mu >= 0 },      Q1 = max_f (G_f y - g_f)

    (split any lambda of (7.17) into its S1 and S2 parts; theta Q1(y) is the least S1 part
    for a given theta y). In the perspective variable theta y the constraints are linear
    (`lmpc.build_problem`). S2 holds the columns whose lifted points make S1's lower facets
    nearly vertical (`q_split`), so every plane kept has a bounded slope; S1 = all columns,
    S2 = none, is the plain max of planes; S1 = none is the barycentric LP itself."""

    G: np.ndarray
    g: np.ndarray
    hull: HForm
    X2: np.ndarray
    J2: np.ndarray
    S1: np.ndarray


def _apex(P):
    """The vertex of the simplex P [n+1, n] nearest the affine hull of the others (in P's
    coordinates): for a sliver over nearly collinear points the middle one, for a nearly
    duplicated pair one of the two."""
    best, dist = 0, np.inf
    for i in range(len(P)):
        Q = np.delete(P, i, axis=0)
        D = (Q[1:] - Q[0]).T                          # [n, n-1]
        r = P[i] - Q[0]
        if D.size:
            c, *_ = np.linalg.lstsq(D, r, rcond=None)
            r = r - D @ c
        d = float(np.linalg.norm(r))
        if d < dist:
            best, dist = i, d
    return best


def q_split(cs: VertexSafeSet, tau: float = 1e-3, max_moves: int | None = None) -> QSplit:
    """The split of Q^j (`QSplit`) in which S1's lower envelope has no nearly vertical facet.

    The lifted points (X_i, J_i) are scaled to unit ranges (qhull's coordinates, as in
    `jlmpc.terminals.lower_facets`); a lower facet whose unit normal has a last component in
    (-tau, 0) is nearly vertical (a slope above 1/tau in those units): nearly duplicated
    columns with different J (states reached by two predictions that agree to ~1e-10 with
    costs-to-go that do not) and nearly collinear boundary columns give them, with slopes up to
    1e7-1e13 in CS^11 of Section 7.5.2. While one exists, the vertex of the worst one nearest
    the affine hull of its other vertices moves from S1 to S2 (one per round; qhull again).
    Exact for any S1 / S2 (see `QSplit`): nothing is dropped or moved in value. Raises
    ValueError if S1 would lose full dimension before the nearly vertical facets are gone."""
    X, J = np.asarray(cs.X, float), np.asarray(cs.J, float)
    K, n = X.shape
    s1 = np.ones(K, bool)
    max_moves = K if max_moves is None else max_moves
    for _ in range(max_moves + 1):
        P, v = X[s1], J[s1]
        A1 = np.column_stack([P, np.ones(len(P))])
        coef, *_ = np.linalg.lstsq(A1, v, rcond=None)
        if np.max(np.abs(A1 @ coef - v)) <= 1e-9 * max(np.ptp(v), 1.0):
            G, g = coef[None, :n], -coef[None, n]    # affine on S1: one plane
            break
        lifted = np.column_stack([P, v])
        scale = np.maximum(np.ptp(lifted, axis=0), 1e-12)
        try:
            hull = ConvexHull(lifted / scale)
        except QhullError as err:
            raise ValueError(f"q_split: qhull failed on the lifted columns ({err})") from err
        c = hull.equations[:, n]
        steep = np.where((c < 0) & (c > -tau))[0]
        if not steep.size:
            lower = c <= -tau
            eq = hull.equations[lower]
            a, cc, d = eq[:, :n] / scale[:n], eq[:, n] / scale[n], eq[:, n + 1]
            G, g = -a / cc[:, None], d / cc
            break
        f = steep[np.argmax(c[steep])]               # the nearest to vertical
        simplex = hull.simplices[f]
        i = simplex[_apex(P[simplex] / scale[:n])]
        idx = np.nonzero(s1)[0]
        s1[idx[i]] = False
        if s1.sum() <= n or np.linalg.matrix_rank(X[s1] - X[s1].mean(0), 1e-9) < n:
            raise ValueError("q_split: S1 lost full dimension before its lower facets had "
                             "bounded slopes")
    else:
        raise ValueError(f"q_split: nearly vertical facets left after {max_moves} moves")
    from jlmpc.terminals import MaxAffine

    q = MaxAffine.unique(G, g)
    return QSplit(np.asarray(q.G), np.asarray(q.g), hull_hform(X[s1]), X[~s1], J[~s1],
                  np.nonzero(s1)[0])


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
