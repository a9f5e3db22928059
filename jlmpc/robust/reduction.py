"""A bounded terminal for the robust LMPC: the stored lifted points of CS~ (6.19) and Q~ (6.24)
reduced to a subset whose lower envelope is within a certified gap of the full one.

Q~ over all stored points has a piece per lower facet of their lifted hull, and that count
grows with the data (73 -> 243 pieces over five iterations of Section 6.6.3), so the LP
(6.12), which repeats the pieces in every terminal block, grows without bound. Greedy
insertion (as in terrain simplification, Garland and Heckbert 1995) keeps:

1. every lifted point above a vertex of conv{x_i}: the reduced CS~ is CS~ itself, so the
   terminal constraint of (6.12) and the domain (6.15) do not change;
2. then, one at a time, the lower-hull vertex farthest above its reduced envelope, until the
   largest such gap is at most `tol` (or `max_points` are kept).

A subset's envelope is never below the full one, so 0 <= Q_S - Q~ on CS~. Q~ is affine on
each lower facet of the full hull and Q_S is convex, so Q_S - Q~ is convex there and largest
at a facet's vertex, a stored point: the gap measured on the points, `gap`, bounds it on the
whole of CS~. Hence J^LMPC with Q_S lies in [J^LMPC, J^LMPC + gap] at every state (each leaf
cost moves by at most gap), Theorem 14's argument is untouched (same CS~; Q_S >= Q~ is an
upper bound, as Q^j of (6.10) is of the realised cost), and Theorem 15's monotone
decrease holds up to gap (Q_S^j <= Q~^j + gap <= Q~^(j-1) + gap <= Q_S^(j-1) + gap).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jlmpc.terminals import affine_fit, lower_envelope, lower_facets


class ReducedLifted(NamedTuple):
    """points [S, n], values [S]: the kept lifted points; gap: max over CS~ of Q_S - Q~ (>= 0,
    attained at a stored point); candidates: the lower-hull vertices of the full data (the
    only points that shape Q~); kept [S]: their indices into the input arrays."""

    points: np.ndarray
    values: np.ndarray
    gap: float
    candidates: int
    kept: np.ndarray


def _envelope_gap(P, V, idx, cand):
    env = lower_envelope(P[idx], V[idx])
    Q = np.max(P[cand] @ np.asarray(env.G).T - np.asarray(env.g), axis=1)
    return Q - V[cand]


def reduce_lifted(points, values, tol: float, max_points: int | None = None
                  ) -> ReducedLifted:
    """The lifted points (x_i [K, n], v_i [K]) reduced by greedy insertion (module doc) until
    Q_S - Q~ <= tol on CS~, or `max_points` are kept (then `gap` says how far it got).
    tol >= 0 in the units of v; max_points >= the vertices of conv{x_i}."""
    P = np.asarray(points, dtype=float)
    V = np.asarray(values, dtype=float)
    if P.ndim != 2 or V.shape != (P.shape[0],):
        raise ValueError(f"reduce_lifted: arguments 'points' [K, n] and 'values' [K] expected, "
                         f"got {P.shape} and {V.shape}")
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"reduce_lifted: argument 'tol' must be finite and >= 0, got {tol!r}")
    if affine_fit(P, V) is not None:                 # affine data (e.g. Q~^0 = 0 on O)
        cand = np.arange(len(P))
    else:
        _, _, simplices = lower_facets(P, V, where="reduce_lifted")
        cand = np.unique(simplices)                  # the lower-hull vertices
    from scipy.spatial import ConvexHull

    hull_x = cand[ConvexHull(P[cand]).vertices]      # those above a vertex of conv{x_i}
    if max_points is not None and max_points < len(hull_x):
        raise ValueError(f"reduce_lifted: argument 'max_points' must be at least the "
                         f"{len(hull_x)} vertices of conv(points), got {max_points}")
    keep = list(hull_x)
    limit = len(cand) if max_points is None else min(max_points, len(cand))
    while True:
        gap = _envelope_gap(P, V, np.asarray(keep), cand)
        worst = int(np.argmax(gap))
        if gap[worst] <= tol or len(keep) >= limit:
            break
        keep.append(int(cand[worst]))
    kept = np.asarray(keep)
    return ReducedLifted(P[kept], V[kept], float(max(gap[worst], 0.0)), int(len(cand)), kept)
