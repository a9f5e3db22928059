"""The terminal blocks of the FTOCPs and the helpers that build them, for every chapter.

Types (the FTOCP builder dispatches on them, `jlmpc.ftocp`): `NoTerminal`, `TerminalSet`
(3.2d), `TerminalHull` (4.19e, the convex safe set (4.8) with the barycentric Q (4.14)),
`TerminalPoint` (4.16d), `TerminalEpigraph` (the hull in facet form) and
`PolyhedralTerminal` (CS~ (6.19) and Q~ (6.24) in facet form, for the robust LP (6.12)).

Builders: `terminal_hull` (stored states of a `Memory`, optionally pruned to the lower
convex envelope), `padded_hull`, `terminal_epigraph`, `polyhedral_terminal`; and the
max-affine functions they use (`MaxAffine`, `lower_envelope`). Shapes are padded to powers of
two so that jitted consumers compile a handful of times. Host-side where qhull is involved.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jlmpc.memory import Memory, require_nonempty
from jlmpc.polytopes import as_h
from jlmpc.safe_sets import lower_hull_indices
from jlmpc.sets import Box, Polytope
from jlmpc.shapes import Arr, Bool, Float

__all__ = ["MaxAffine", "NoTerminal", "PolyhedralTerminal", "Terminal", "TerminalEpigraph",
           "TerminalHull", "TerminalPoint", "TerminalSet", "affine_fit", "facet_form",
           "lower_envelope", "lower_facets", "padded_hull",
           "polyhedral_terminal", "pow2_at_least", "terminal_epigraph", "terminal_hull"]


class NoTerminal(NamedTuple):
    """(3.2) without terminal constraint or cost."""


class TerminalSet(NamedTuple):
    """x_N in `region` (3.2d) with optional terminal cost (x_N - x_ref)' P (x_N - x_ref)."""

    region: Box | Polytope
    P: object = None


class TerminalHull(NamedTuple):
    """(4.19e) x_N = sum lam_k x_k, sum lam_k = 1, lam >= 0, with terminal cost
    sum lam_k J_k (4.19a): the convex safe set (4.8) and convex Q-function (4.14).

    points [K, n], values [K], mask [K] (False entries are forced to lam = 0)."""

    points: Float[Arr, "K n"]
    values: Float[Arr, " K"]
    mask: Bool[Arr, " K"]


class TerminalPoint(NamedTuple):
    """x_N = point: one integer choice of the mixed-integer LMPC (4.16d); its terminal cost
    Q^{j-1}(point) is a constant added by the caller."""

    point: object


class TerminalEpigraph(NamedTuple):
    """The terminal block of (4.19) in facet form: x_N in {x : H x <= h} and terminal cost
    max_j (G_j x_N - g_j), carried by one epigraph variable t (G x_N - t <= g). With
    (H, h) the facets of conv{x_k} and (G, g) the lower envelope of the lifted points
    (x_k, J_k) (`terminal_epigraph`), this is exactly (4.19e) with the cost (4.14): the same
    optimal value and (x, u), without the K multipliers. H [F, n], h [F], G [p, n], g [p]."""

    H: Float[Arr, "F n"]
    h: Float[Arr, " F"]
    G: Float[Arr, "p n"]
    g: Float[Arr, " p"]


Terminal = NoTerminal | TerminalSet | TerminalHull | TerminalPoint | TerminalEpigraph


class MaxAffine(NamedTuple):
    """f(x) = max_i (G_i x - g_i); G [p, n], g [p]."""

    G: Float[Arr, "p n"]
    g: Float[Arr, " p"]

    def __call__(self, x):
        """f at x [..., n] -> [...]."""
        r = jnp.einsum("pn,...n->...p", self.G, x)
        return jnp.max(r - jnp.broadcast_to(self.g, r.shape), axis=-1)

    @classmethod
    def unique(cls, G, g, decimals: int = 10) -> MaxAffine:
        """The pieces (G, g) without duplicates (to `decimals`), in their first order."""
        key = np.round(np.column_stack([G, g]), decimals)
        _, keep = np.unique(key, axis=0, return_index=True)
        keep = np.sort(keep)
        return cls(G[keep], g[keep])


def lower_envelope(points, values, tol: float = 1e-9) -> MaxAffine:
    """The lower convex envelope of the lifted points (x_i, v_i) over conv{x_i} as the max of
    its lower facets' planes; points [K, n] (full-dimensional hull), values [K].

    Exact on conv{x_i} (outside it, the pieces extend affinely: pair it with the hull's
    H-form). Affine data (e.g. Q~^0 = 0 on O) give the single plane through them."""
    P = np.asarray(points, dtype=float)
    v = np.asarray(values, dtype=float)
    plane = affine_fit(P, v)
    if plane is not None:
        return plane
    G, g, _ = lower_facets(P, v, tol, where="lower_envelope")
    return MaxAffine.unique(G, g)


def affine_fit(points, values) -> MaxAffine | None:
    """The single plane through the lifted points (x_i, v_i) when they lie on one (to 1e-9 of
    the values' range), else None."""
    P = np.asarray(points, dtype=float)
    v = np.asarray(values, dtype=float)
    n = P.shape[1]
    A1 = np.column_stack([P, np.ones(len(P))])
    coef, *_ = np.linalg.lstsq(A1, v, rcond=None)
    if np.max(np.abs(A1 @ coef - v)) <= 1e-9 * max(np.ptp(v), 1.0):
        return MaxAffine(coef[None, :n], -coef[None, n])
    return None


def lower_facets(points, values, tol: float = 1e-9, where: str = "lower_facets"):
    """The lower facets of conv{(x_i, v_i)} (qhull's triangulation, the lifted points scaled
    to unit ranges): (G [F, n], g [F], simplices [F, n+1]) with v = G_f x - g_f on facet f,
    spanned by the points `simplices[f]`. Raises ValueError where qhull fails."""
    P = np.asarray(points, dtype=float)
    n = P.shape[1]
    lifted = np.column_stack([P, np.asarray(values, dtype=float)])
    scale = np.maximum(np.ptp(lifted, axis=0), 1e-12)
    from scipy.spatial import ConvexHull, QhullError  # on use: 0.13 s at start-up

    try:
        hull = ConvexHull(lifted / scale)
    except QhullError as e:
        raise ValueError(f"{where}: qhull failed on the lifted points ({e})") from e
    eq = hull.equations                            # a'(x/s) + c (v/s_v) + d <= 0 inside
    lower = eq[:, n] < -tol
    a = eq[lower, :n] / scale[:n]
    c = eq[lower, n] / scale[n]
    d = eq[lower, n + 1]
    # v >= -(a'x + d)/c on a lower facet: G = -a/c, g = d/c
    return -a / c[:, None], d / c, hull.simplices[lower]


class PolyhedralTerminal(NamedTuple):
    """A terminal set and cost in facet form: the set {x : H x <= h} and the cost
    max(G x - g) on it; rows with `h_mask` / `g_mask` False are padding (ignored).
    H [F, n], h [F], G [p, n], g [p]."""

    H: Float[Arr, "F n"]
    h: Float[Arr, " F"]
    G: Float[Arr, "p n"]
    g: Float[Arr, " p"]
    h_mask: Bool[Arr, " F"]
    g_mask: Bool[Arr, " p"]

    def contains(self, x, tol: float = 1e-9):
        """x [..., n] in the set (within tol)."""
        r = jnp.einsum("fn,...n->...f", self.H, x)
        r = r - jnp.broadcast_to(self.h, r.shape)
        return jnp.all(jnp.where(self.h_mask, r <= tol, True), axis=-1)

    def value(self, x):
        """The terminal cost at x [..., n] (meaningful inside the set)."""
        r = jnp.einsum("pn,...n->...p", self.G, x)
        r = r - jnp.broadcast_to(self.g, r.shape)
        return jnp.max(jnp.where(self.g_mask, r, -jnp.inf), axis=-1)


def pow2_at_least(k: int, minimum: int = 1) -> int:
    """The smallest power of two >= k (and >= minimum): the padded sizes of this module."""
    return max(minimum, 1 << max(0, int(np.ceil(np.log2(max(k, 1))))))


def _pad(M, v, size):
    """Rows M [k, n], v [k] zero-padded to `size` rows, with the mask of the real ones."""
    M, v = np.asarray(M), np.asarray(v)
    k = M.shape[0]
    Mp = np.zeros((size, M.shape[1]), M.dtype if M.dtype.kind == "f" else float)
    vp = np.zeros((size,), v.dtype if v.dtype.kind == "f" else float)
    Mp[:k], vp[:k] = M, v
    return Mp, vp, np.arange(size) < k


def polyhedral_terminal(set_: Box | Polytope | None = None, points=None, values=None,
                        pad: bool = False) -> PolyhedralTerminal:
    """CS~ and Q~ in facet form, either from a set with zero cost (CS~^0 = O, Q~^0 = 0) or from
    lifted points (CS~ = conv(points) (6.19), Q~ = their lower envelope (6.24)). Row counts
    are padded to powers of two (`pad`) so that a jitted consumer compiles a handful of times.
    """
    if set_ is not None:
        H, h = as_h(set_)
        n = H.shape[1]
        G, g = np.zeros((1, n)), np.zeros(1)
    else:
        if points is None or values is None:
            raise ValueError("polyhedral_terminal: give argument 'set_', or 'points' and "
                             "'values'")
        P = np.asarray(points, dtype=float)
        V = np.asarray(values, dtype=float)
        if P.ndim != 2 or P.shape[1] < 2 or V.shape != (P.shape[0],):
            raise ValueError(f"polyhedral_terminal: arguments 'points' [K, n] and 'values' [K] "
                             f"(n >= 2) expected, got {P.shape} and {V.shape}")
        H, h, G, g = facet_form(P, V)
    F = pow2_at_least(len(h)) if pad else len(h)
    p = pow2_at_least(len(g)) if pad else len(g)
    Hp, hp, hm = _pad(H, h, F)
    Gp, gp, gm = _pad(G, g, p)
    return PolyhedralTerminal(jnp.asarray(Hp), jnp.asarray(hp), jnp.asarray(Gp),
                              jnp.asarray(gp), jnp.asarray(hm), jnp.asarray(gm))


def facet_form(points, values) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """conv{x_i} as {x : H x <= h} and the convex Q-function (4.14) on it as
    max_f (G_f x - g_f), the lower envelope of the lifted points (x_i, v_i) (NumPy, unpadded;
    qhull). points [K, n] with n >= 2 spanning R^n, values [K]. Returns (H, h, G, g)."""
    P = np.asarray(points, dtype=float)
    V = np.asarray(values, dtype=float)
    from scipy.spatial import ConvexHull

    eq = ConvexHull(P).equations
    H, h = eq[:, :-1], -eq[:, -1]
    key = np.round(np.column_stack([H, h]), 10)
    _, keep = np.unique(key, axis=0, return_index=True)
    keep = np.sort(keep)
    env = lower_envelope(P, V)
    return H[keep], h[keep], np.asarray(env.G), np.asarray(env.g)


def terminal_hull(memory: Memory, goal=None, prune: bool = False) -> TerminalHull:
    """The stored states and their cost-to-go as the terminal block of (4.19).

    goal [n]: the equilibrium x_F, added as a safe point of cost 0 (x_F is a feasible
      equilibrium with h(x_F, 0) = 0, Section 4.1; a closed loop that stops at
      |x - x_F| <= tol stores only states near it).
    prune: keep only the vertices of the lower convex envelope of the lifted points (x, J)
      (`lower_hull_indices`): CS^j and Q_c^j are unchanged, the QP is much smaller. Host-side,
      so the result's size depends on the data (padded with masked entries to a power of two
      so jitted builders compile a few times only); without pruning the shape is the
      memory's capacity (+1 with the goal), padded entries masked.
    """
    require_nonempty(memory, "terminal_hull")
    pts, vals, mask = memory.flat()
    if goal is not None:
        goal = jnp.asarray(goal, pts.dtype)
        pts = jnp.concatenate([pts, goal[None]])
        vals = jnp.concatenate([vals, jnp.zeros((1,), vals.dtype)])
        mask = jnp.concatenate([mask, jnp.ones((1,), bool)])
    if not prune:
        return TerminalHull(pts, jnp.where(mask, vals, 0.0), mask)
    P, V, M = (np.asarray(a) for a in (pts, vals, mask))
    P, V = P[M], V[M]
    keep = lower_hull_indices(P, V)
    return padded_hull(P[keep], V[keep])


def terminal_epigraph(hull: TerminalHull) -> TerminalEpigraph:
    """The same terminal block in facet form (`TerminalEpigraph`): conv of the hull's points
    as H x <= h and its barycentric cost (4.14) as the max of the lower facets' planes of the
    lifted points (`polyhedral_terminal`; qhull, host-side). Exactly equivalent in (4.19); the QP
    has one epigraph variable instead of K multipliers, F + p rows instead of n + 1 + K.
    Needs a full-dimensional hull (n + 1 affinely independent points)."""
    P, V, M = (np.asarray(a, dtype=float) for a in hull)
    M = M.astype(bool)
    pt = polyhedral_terminal(points=P[M], values=V[M])
    keep_h, keep_g = np.asarray(pt.h_mask), np.asarray(pt.g_mask)
    return TerminalEpigraph(jnp.asarray(np.asarray(pt.H)[keep_h]),
                            jnp.asarray(np.asarray(pt.h)[keep_h]),
                            jnp.asarray(np.asarray(pt.G)[keep_g]),
                            jnp.asarray(np.asarray(pt.g)[keep_g]))


def padded_hull(points, values, minimum: int = 16) -> TerminalHull:
    """A TerminalHull of points [k, n] and values [k], padded with masked entries to a power
    of two (at least `minimum`) so that jitted builders compile a few times only."""
    P, V = np.asarray(points), np.asarray(values)
    pts, vals, mask = _pad(P, V, pow2_at_least(P.shape[0], minimum))
    return TerminalHull(jnp.asarray(pts), jnp.asarray(vals), jnp.asarray(mask))
