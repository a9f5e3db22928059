"""Error dynamics and constraint tightening of Section 8.1 (host-side, NumPy/qhull).

The uncertain system x+ = A x + B u + w (8.1), w in W, is written as a certainty equivalent
(nominal) system and an error e = x - xbar (8.3)-(8.5) under the feedback u = -K e + ubar:

    xbar+ = A xbar + B ubar,        e+ = (A - B K) e + w.

E is a robust positive invariant set of the error dynamics (Assumption 15; here the outer
epsilon-approximation of the minimal one, `polytopes.mrpi_outer`, Chapter 2's tool), and the
nominal system is constrained to Xbar = X - E and Ubar = U - (-K E) (8.6).

Sign convention: the thesis writes the feedback as u = -K e (closed loop A - B K);
`polytopes.lqr_gain` returns the gain of u = K x. `TubeSets.K` is the thesis' K.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jlmpc.polytopes import as_h, lqr_gain, mrpi_outer, pontryagin_difference, vertices
from jlmpc.sets import Box, Polytope, polytope

__all__ = ["TubeSets", "check_disturbance_set", "rpi_margin", "tube_sets"]


class TubeSets(NamedTuple):
    """Everything (8.6) needs, as NumPy arrays and H-form polytopes.

    K [m, n]: the thesis' error gain (u = -K e); A_cl [n, n] = A - B K; E: the robust
    positive invariant set (Assumption 15) with its vertices E_vertices [v, n]; X_bar = X - E,
    U_bar = U - (-K E) (8.6); W: the disturbance set; mrpi_s, mrpi_alpha, mrpi_epsilon: the
    parameters of the outer mRPI approximation (Rakovic et al. 2005)."""

    K: np.ndarray
    A_cl: np.ndarray
    E: Polytope
    E_vertices: np.ndarray
    X_bar: Polytope
    U_bar: Polytope
    W: Polytope
    mrpi_s: int
    mrpi_alpha: float
    mrpi_epsilon: float


def check_disturbance_set(W, n: int, where: str = "tube_sets") -> Polytope:
    """W must be a bounded polytope (Box or Polytope) of dimension n with the origin in its
    interior (Section 8.1.1: "a known compact polytope that contains the origin"; the mRPI
    construction needs it in the interior). Raises ValueError naming 'W' otherwise; no LP
    for a Box, one vertex enumeration (qhull) for a Polytope."""
    if not isinstance(W, (Box, Polytope)):
        raise ValueError(f"{where}: argument 'W' must be a Box or Polytope (a compact polytope "
                         f"containing the origin, Section 8.1.1), got {type(W).__name__}")
    if W.dim != n:
        raise ValueError(f"{where}: argument 'W' must have dimension {n}, got {W.dim}")
    if isinstance(W, Box):
        lo, hi = np.asarray(W.lower, dtype=float), np.asarray(W.upper, dtype=float)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError(f"{where}: argument 'W' must be bounded (a compact polytope), got "
                             f"a box with lower={lo}, upper={hi}")
        if not (np.all(lo < 0) and np.all(hi > 0)):
            raise ValueError(f"{where}: argument 'W' must contain the origin in its interior, "
                             f"got a box with lower={lo}, upper={hi}")
        return W.as_polytope()
    H, h = as_h(W)
    if not (np.all(np.isfinite(H)) and np.all(np.isfinite(h))):
        raise ValueError(f"{where}: argument 'W' must have finite H and h")
    if np.any(h <= 0):
        i = int(np.argmin(h))
        raise ValueError(f"{where}: argument 'W' must contain the origin in its interior: "
                         f"row {i} reads H_i 0 = 0 <= h_i = {h[i]:.3g}, which needs h_i > 0")
    # bounded: the polytope's recession cone {d : H d <= 0} must be {0}; vertices() fails
    # (or yields an unbounded hull) otherwise, so test the cone directly: for every axis
    # direction +-e_k, H d <= 0 must force d = 0. A bounded polytope has a positive spanning
    # set of rows; check that 0 is in the interior of conv(rows) by qhull on the rows.
    try:
        hull_ok = _rows_positively_span(H)
    except Exception:  # noqa: BLE001 (degenerate rows: treated as unbounded)
        hull_ok = False
    if not hull_ok:
        raise ValueError(f"{where}: argument 'W' must be bounded (a compact polytope); its rows "
                         f"H do not positively span R^{n}")
    return polytope(H, h)


def _rows_positively_span(H) -> bool:
    """{x : H x <= h} with h > 0 is bounded iff 0 is an interior point of conv(rows of H)."""
    from scipy.spatial import ConvexHull

    n = H.shape[1]
    if H.shape[0] < n + 1:
        return False
    if n == 1:
        return bool(H.max() > 0 and H.min() < 0)
    eq = ConvexHull(H).equations            # a'x + b <= 0 inside
    return bool(np.all(eq[:, -1] < -1e-12))


def rpi_margin(A_cl, E: Box | Polytope, W: Box | Polytope) -> float:
    """max_i [h_{A_cl E + W}(H_i) - h_i] over the facets H_i x <= h_i of E (vertex test: the
    support of A_cl E + W is the max over the vertex sums). <= 0 iff E is robust positive
    invariant for e+ = A_cl e + w, w in W (Assumption 15)."""
    H, h = as_h(E)
    VE, VW = vertices(E), vertices(W)
    A_cl = np.asarray(A_cl, dtype=float)
    sup = (VE @ A_cl.T @ H.T).max(axis=0) + (VW @ H.T).max(axis=0)
    return float(np.max(sup - h))


def tube_sets(system, state_set: Box | Polytope, input_set: Box | Polytope, W,
              Q_K=None, R_K=None, epsilon: float = 1e-4, K=None) -> TubeSets:
    """(8.3)-(8.6): the error gain K (the LQR gain of (Q_K, R_K) unless `K` is given, thesis
    sign u = -K e), E = the outer epsilon-mRPI set of A - B K under W, and the tightened
    X_bar = X - E, U_bar = U - (-K E). Raises ValueError (before any LP) for a W that is not
    a compact polytope containing the origin, and after the construction if Assumption 15
    fails (U does not contain -K E: U_bar empty) or X_bar does not contain the origin."""
    A, B = np.asarray(system.A, dtype=float), np.asarray(system.B, dtype=float)
    n, m = B.shape
    Wp = check_disturbance_set(W, n)
    if K is None:
        Q_K = np.eye(n) if Q_K is None else np.asarray(Q_K, dtype=float)
        R_K = np.eye(m) if R_K is None else np.asarray(R_K, dtype=float)
        K = -lqr_gain(A, B, Q_K, R_K)
    K = np.atleast_2d(np.asarray(K, dtype=float))
    if K.shape != (m, n):
        raise ValueError(f"tube_sets: argument 'K' must have shape ({m}, {n}), got {K.shape}")
    A_cl = A - B @ K
    if np.max(np.abs(np.linalg.eigvals(A_cl))) >= 1:
        raise ValueError(f"tube_sets: A - B K must be Schur stable, spectral radius "
                         f"{np.max(np.abs(np.linalg.eigvals(A_cl))):.4g}")
    mr = mrpi_outer(A_cl, Wp, epsilon=epsilon)
    E = mr.set
    VE = vertices(E)
    X_bar = pontryagin_difference(state_set, E)
    # U - (-K E) = {u : H_U u <= h_U - max_{e in E} H_U (-K e)}: the support of -K E is a max
    # over E's vertices (exact; -K E is not full-dimensional when m < n)
    HU, hU = as_h(input_set)
    U_bar = polytope(HU, hU - (VE @ (-K).T @ HU.T).max(axis=0))
    for name, P in (("state_set", X_bar), ("input_set", U_bar)):
        Hb, hb = as_h(P)
        if np.any(hb <= 0):
            raise ValueError(f"tube_sets: the tightened {name} (8.6) does not contain the origin "
                             f"in its interior (margins {hb.min():.3g}); Assumption 15 needs "
                             f"{'U contain -K E' if name == 'input_set' else 'X contain E'}: "
                             f"shrink W or change K")
    return TubeSets(K, A_cl, E, VE, X_bar, U_bar, Wp, mr.s, mr.alpha, mr.epsilon)
