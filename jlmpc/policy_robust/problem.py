"""The Chapter 7 problem: x+ = A x + B u + w (7.1), w in W (Assumption 9), x in X, u in U (7.2),
the goal O robust positive invariant for u = K x (Assumption 10) and h = w_x |x|_O + w_u |u|_KO
(Assumption 11, Section 7.5). Every argument is checked on the host before any solve:

    InvalidDisturbanceSet   W is not a bounded polytope with the origin in it (Assumption 9)
    NotRobustInvariant      O is not robust positive invariant for x+ = (A + B K) x + w, or O
                            is not in X, or K O is not in U (Assumption 10)

`section_7_5()` is the example of Section 7.5 with O and K of Chapter 6 (docs/ROBUST.md): K the
LQR gain for Q = I, R = 1 and O the outer epsilon-approximation (eps = 1e-3) of the mRPI set.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jlmpc.polytopes import as_h, from_vertices, lqr_gain, mrpi_outer, vertices
from jlmpc.robust.pwa import distance_1norm_pieces
from jlmpc.sets import Box, Polytope, box
from jlmpc.terminals import MaxAffine


class InvalidDisturbanceSet(ValueError):
    """W violates Assumption 9."""


class NotRobustInvariant(ValueError):
    """O violates Assumption 10 (or does not fit the constraints)."""


class PolicyProblem(NamedTuple):
    """Static data (host numpy): A [n, n], B [n, m], W_vertices [l, n], X and U in H-form
    (Hx x <= hx, Hu u <= hu), N the horizon, K [m, n] (u = K x in O), O_vertices [v, n], O in
    H-form, the cost pieces |x|_O, |u|_KO and weights."""

    A: np.ndarray
    B: np.ndarray
    W_vertices: np.ndarray
    Hx: np.ndarray
    hx: np.ndarray
    Hu: np.ndarray
    hu: np.ndarray
    N: int
    K: np.ndarray
    O_vertices: np.ndarray
    HO: np.ndarray
    hO: np.ndarray
    cost_x: MaxAffine
    cost_u: MaxAffine
    w_x: float
    w_u: float

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def l(self) -> int:  # noqa: E743 (the thesis' name)
        return self.W_vertices.shape[0]

    def stage_cost(self, x, u):
        """h(x, u) = w_x |x|_O + w_u |u|_KO, JAX (any leading axes)."""
        return self.w_x * self.cost_x(x) + self.w_u * self.cost_u(u)

    def in_goal(self, x, tol: float = 1e-9):
        return np.all(np.asarray(x) @ self.HO.T <= self.hO + tol, axis=-1)


def check_disturbance_set(W_vertices) -> np.ndarray:
    """Assumption 9: W = conv(W_vertices) a bounded polytope containing the origin."""
    Wv = np.atleast_2d(np.asarray(W_vertices, float))
    if Wv.ndim != 2 or not np.all(np.isfinite(Wv)):
        raise InvalidDisturbanceSet(f"argument 'W': expected finite vertices [l, n], got shape "
                                    f"{np.shape(W_vertices)}")
    H = from_vertices(Wv) if Wv.shape[0] > Wv.shape[1] else None
    if H is None or np.any(np.asarray(H.h) < -1e-12):
        raise InvalidDisturbanceSet("argument 'W': expected a full-dimensional polytope that "
                                    "contains the origin (Assumption 9), got one that does not")
    return Wv


def check_goal(A, B, K, O_vertices, Wv, Hx, hx, Hu, hu, tol: float = 1e-9):
    """Assumption 10 by vertex enumeration: (A + B K) v + w in O for every vertex v of O and w
    of W (exact: O and W are polytopes, the map is linear); O in X; K O in U."""
    O = from_vertices(O_vertices)
    HO, hO = np.asarray(O.H, float), np.asarray(O.h, float)
    succ = (O_vertices @ (A + B @ K).T)[:, None, :] + Wv[None]
    worst = np.max(succ.reshape(-1, A.shape[0]) @ HO.T - hO)
    if worst > tol:
        raise NotRobustInvariant(f"argument 'O': not robust positive invariant for u = K x "
                                 f"(Assumption 10): a successor leaves O by {worst:.3g}")
    if np.max(O_vertices @ Hx.T - hx) > tol:
        raise NotRobustInvariant("argument 'O': not inside the state constraints X")
    if np.max(O_vertices @ K.T @ Hu.T - hu) > tol:
        raise NotRobustInvariant("argument 'K': K O is not inside the input constraints U")
    return HO, hO


def policy_problem(A, B, W_vertices, X: Box | Polytope, U: Box | Polytope, N: int, K,
                   O_vertices, w_x: float = 10.0, w_u: float = 1.0) -> PolicyProblem:
    """Checks Assumptions 9-10 and builds h = w_x |x|_O + w_u |u|_KO (Assumption 11)."""
    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n:
        raise ValueError(f"policy_problem: arguments 'A' [n, n], 'B' [n, m] expected, got "
                         f"{A.shape}, {B.shape}")
    if not isinstance(N, int) or N < 1:
        raise ValueError(f"policy_problem: argument 'N' must be a positive int, got {N!r}")
    Wv = check_disturbance_set(W_vertices)
    if Wv.shape[1] != n:
        raise InvalidDisturbanceSet(f"argument 'W': vertices of dimension {n} expected, got "
                                    f"{Wv.shape[1]}")
    K = np.atleast_2d(np.asarray(K, float))
    Ov = np.asarray(O_vertices, float)
    Hx, hx = as_h(X)
    Hu, hu = as_h(U)
    HO, hO = check_goal(A, B, K, Ov, Wv, Hx, hx, Hu, hu)
    cost_x = distance_1norm_pieces(from_vertices(Ov))
    cost_u = distance_1norm_pieces(from_vertices(Ov @ K.T))
    return PolicyProblem(A, B, Wv, Hx, hx, Hu, hu, N, K, Ov, HO, hO,
                         MaxAffine(jnp.asarray(cost_x.G), jnp.asarray(cost_x.g)),
                         MaxAffine(jnp.asarray(cost_u.G), jnp.asarray(cost_u.g)),
                         float(w_x), float(w_u))


def section_7_5(N: int = 3, w_x: float = 10.0, w_u: float = 1.0,
                mrpi_epsilon: float = 1e-3) -> PolicyProblem:
    """Section 7.5: the double integrator, |w|_inf <= 0.1, |x|_inf <= 10, |u| <= 1,
    h = 10 |x|_O + |u|_KO, N = 3; O and K as in Chapter 6 (LQR Q = I, R = 1; mRPI, eps 1e-3)."""
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.0], [1.0]])
    W = box(-0.1, 0.1, dim=2)
    K = lqr_gain(A, B, np.eye(2), np.eye(1))
    O = mrpi_outer(A + B @ K, W, epsilon=mrpi_epsilon).set
    return policy_problem(A, B, vertices(W), box(-10.0, 10.0, dim=2), box(-1.0, 1.0, dim=1),
                          N, K, vertices(O), w_x, w_u)
