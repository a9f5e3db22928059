"""Polytope operations for the set-based chapters (Ch. 2, 6): vertex and facet forms,
Minkowski sum, Pontryagin difference, support function, 1-norm distance to a polytope,
robust reachable sets by vertex propagation, and the minimal robust positive invariant set.

These are off-line, host-side computations (numpy/scipy's qhull; LPs through the solver
bridge with Clarabel). Explicit vertex lists explode beyond a few dimensions: the support
function and the H-form are preferred where they suffice. SciPy is imported by the functions
that use it (its import is ~0.2 s of every process's start-up).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jlmpc.sets import Box, Polytope, polytope
from jlmpc.solvers import INF, Status, solve_qp


def as_h(P: Box | Polytope) -> tuple[np.ndarray, np.ndarray]:
    """(H, h) numpy arrays of the H-form."""
    P = P.as_polytope()
    return np.asarray(P.H, dtype=float), np.asarray(P.h, dtype=float)


def support(P: Box | Polytope, d) -> float:
    """h_P(d) = max_{x in P} d'x, an LP (Clarabel). inf if unbounded in direction d."""
    H, h = as_h(P)
    d = np.asarray(d, dtype=float)
    n = H.shape[1]
    res = solve_qp(np.zeros((n, n)), -d, H, np.full(h.shape, -INF), h, backend="clarabel")
    if res.status == Status.DUAL_INFEASIBLE:
        return np.inf
    if res.status != Status.SOLVED:
        raise ValueError(f"support: the LP returned {Status(res.status).name}; is the "
                         f"polytope empty?")
    return float(-res.obj)


def chebyshev_center(P: Box | Polytope) -> tuple[np.ndarray, float]:
    """Centre and radius of the largest ball inside P (an LP)."""
    H, h = as_h(P)
    n = H.shape[1]
    norms = np.linalg.norm(H, axis=1)
    A = np.column_stack([H, norms])
    q = np.zeros(n + 1)
    q[-1] = -1.0
    lo = np.concatenate([np.full(h.shape, -INF), [0.0]])
    hi = np.concatenate([h, [INF]])
    A = np.vstack([A, np.eye(n + 1)[-1]])
    res = solve_qp(np.zeros((n + 1, n + 1)), q, A, lo, hi, backend="clarabel")
    if res.status != Status.SOLVED:
        raise ValueError(f"chebyshev_center: LP status {Status(res.status).name} (empty or "
                         f"unbounded polytope)")
    return res.x[:n], float(res.x[n])


def vertices(P: Box | Polytope) -> np.ndarray:
    """V-form [v, n] of a bounded, full-dimensional polytope (qhull halfspace intersection)."""
    from scipy.spatial import ConvexHull, HalfspaceIntersection
    H, h = as_h(P)
    n = H.shape[1]
    if n == 1:
        lo = -support(P, [-1.0])
        hi = support(P, [1.0])
        return np.array([[lo], [hi]])
    c, r = chebyshev_center(P)
    if r <= 1e-12:
        raise ValueError("vertices: the polytope has an empty interior")
    hs = HalfspaceIntersection(np.column_stack([H, -h]), c)
    pts = hs.intersections
    return pts[ConvexHull(pts).vertices]


def from_vertices(V) -> Polytope:
    """H-form of conv(V) (qhull), V [v, n] full-dimensional."""
    from scipy.spatial import ConvexHull
    V = np.asarray(V, dtype=float)
    if V.shape[1] == 1:
        return polytope(np.array([[1.0], [-1.0]]), np.array([V.max(), -V.min()]))
    hull = ConvexHull(V)
    eq = hull.equations                      # [a, b] with a'x + b <= 0 inside
    H, h = eq[:, :-1], -eq[:, -1]
    # merge duplicated facets (a triangulated hull repeats coplanar ones)
    key = np.round(np.column_stack([H, h]) / np.linalg.norm(H, axis=1, keepdims=True), 10)
    _, keep = np.unique(key, axis=0, return_index=True)
    return polytope(H[np.sort(keep)], h[np.sort(keep)])


def minkowski_sum(P: Box | Polytope, Q: Box | Polytope) -> Polytope:
    """P + Q = {p + q}: the hull of all pairwise vertex sums."""
    VP, VQ = vertices(P), vertices(Q)
    return from_vertices((VP[:, None, :] + VQ[None, :, :]).reshape(-1, VP.shape[1]))


def pontryagin_difference(P: Box | Polytope, Q: Box | Polytope) -> Polytope:
    """P - Q = {x : x + q in P for all q in Q} = {x : H x <= h - h_Q(H_i)} (exact in H-form)."""
    H, h = as_h(P)
    shrink = np.array([support(Q, Hi) for Hi in H])
    return polytope(H, h - shrink)


def linear_map(M, P: Box | Polytope) -> Polytope:
    """M P = {M x : x in P} for an invertible M (H-form: H M^-1 y <= h)."""
    H, h = as_h(P)
    return polytope(H @ np.linalg.inv(np.asarray(M, dtype=float)), h)


def distance_1norm(x, P: Box | Polytope) -> float:
    """|x|_P = min_{d in P} |x - d|_1 (Section 6.1), an LP in (d, s): s >= +-(x - d)."""
    H, h = as_h(P)
    x = np.asarray(x, dtype=float)
    n = x.size
    # variables [d (n), s (n)]: min 1's; H d <= h; s - (x - d) >= 0; s + (x - d) >= 0
    q = np.concatenate([np.zeros(n), np.ones(n)])
    I = np.eye(n)
    A = np.vstack([np.column_stack([H, np.zeros((H.shape[0], n))]),
                   np.column_stack([I, I]), np.column_stack([-I, I])])
    lo = np.concatenate([np.full(h.shape, -INF), x, -x])
    hi = np.concatenate([h, np.full(2 * n, INF)])
    res = solve_qp(np.zeros((2 * n, 2 * n)), q, A, lo, hi, backend="clarabel")
    if res.status != Status.SOLVED:
        raise ValueError(f"distance_1norm: LP status {Status(res.status).name}")
    return float(res.obj)


def lqr_gain(A, B, Q, R) -> np.ndarray:
    """K with u = K x the infinite-horizon LQR law (closed loop A + B K), from the DARE."""
    import scipy.linalg
    A, B, Q, R = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, Q, R))
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def robust_reachable_vertices(A_cl, x0, W: Box | Polytope, steps: int) -> list[np.ndarray]:
    """(6.5) for a linear feedback (x+ = A_cl x + w): R_t as the hull of propagated vertices,
    R_{t+1} = A_cl R_t + W. Returns the hull vertices of R_0 .. R_steps (exact)."""
    from scipy.spatial import ConvexHull
    A_cl = np.asarray(A_cl, dtype=float)
    VW = vertices(W)
    R = [np.asarray(x0, dtype=float)[None]]
    for _ in range(steps):
        pts = (R[-1] @ A_cl.T)[:, None, :] + VW[None]
        pts = pts.reshape(-1, A_cl.shape[0])
        if pts.shape[0] > A_cl.shape[0] + 1:
            try:
                pts = pts[ConvexHull(pts).vertices]
            except Exception:  # noqa: BLE001 (degenerate: keep all points)
                pass
        R.append(pts)
    return R


class MRPI(NamedTuple):
    """Outer epsilon-approximation of the minimal robust positive invariant set F_inf:
    `set` = (1 - alpha)^-1 F_s, with F_inf within `epsilon` (in the infinity norm) of it."""

    set: Polytope
    s: int
    alpha: float
    epsilon: float


def mrpi_outer(A_cl, W: Box | Polytope, epsilon: float = 1e-4, s_max: int = 200) -> MRPI:
    """Rakovic et al. (2005), Algorithm 1: the smallest s with A^s W in alpha W and
    alpha/(1 - alpha) M(s) <= epsilon, M(s) = max_j sum_{i<s} h_W(+-(A^i)'e_j); then
    F(alpha, s) = (1 - alpha)^-1 (W + A W + ... + A^{s-1} W) contains F_inf and is within
    epsilon of it. W must contain the origin in its interior."""
    from scipy.spatial import ConvexHull
    A_cl = np.asarray(A_cl, dtype=float)
    n = A_cl.shape[0]
    G, g = as_h(W)
    if np.any(g <= 0):
        raise ValueError("mrpi_outer: argument 'W' must contain the origin in its interior")
    VW = vertices(W)

    def h_W(d):  # support function of W by its vertices (exact, cheap)
        return float(np.max(VW @ d))

    powers = [np.eye(n)]
    for s in range(1, s_max + 1):
        powers.append(powers[-1] @ A_cl)
        As = powers[s]
        alpha = max(h_W(As.T @ Gi) / gi for Gi, gi in zip(G, g))
        M = max(sum(max(h_W(P.T @ e), h_W(-P.T @ e)) for P in powers[:s])
                for e in np.eye(n))
        if alpha < 1 and alpha / (1 - alpha) * M <= epsilon:
            break
    else:
        raise ValueError(f"mrpi_outer: no s <= {s_max} reaches epsilon = {epsilon}; is "
                         f"argument 'A_cl' Schur stable?")
    V = np.zeros((1, n))
    for P in powers[:s]:
        V = (V[:, None, :] + (VW @ P.T)[None]).reshape(-1, n)
        if V.shape[0] > n + 1:
            V = V[ConvexHull(V).vertices]
    F = from_vertices(V / (1 - alpha))
    return MRPI(F, s, float(alpha), float(epsilon))
