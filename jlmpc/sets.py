"""Constraint sets: boxes and H-form polytopes `{x : H x <= h}` (pytrees)."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jlmpc._checks import check_finite, check_float, check_shape


class Polytope(NamedTuple):
    """`{x in R^n : H x <= h}`, H [p, n], h [p]."""

    H: object
    h: object

    @property
    def dim(self) -> int:
        return self.H.shape[-1]

    def contains(self, x, tol: float = 1e-9):
        """x [..., n] -> bool [...]."""
        r = jnp.asarray(x) @ self.H.T
        return jnp.all(r <= jnp.broadcast_to(self.h + tol, r.shape), axis=-1)

    def as_polytope(self) -> Polytope:
        return self

    def rows(self):
        """(G, lo, hi) such that the set is `lo <= G x <= hi` (OSQP row form)."""
        return self.H, jnp.full(self.h.shape, -jnp.inf), self.h


class Box(NamedTuple):
    """`{x : lower <= x <= upper}`, lower/upper [n]; entries may be +-inf."""

    lower: object
    upper: object

    @property
    def dim(self) -> int:
        return self.lower.shape[-1]

    def contains(self, x, tol: float = 1e-9):
        x, lo, hi = jnp.broadcast_arrays(jnp.asarray(x), self.lower - tol, self.upper + tol)
        return jnp.all((x >= lo) & (x <= hi), axis=-1)

    def as_polytope(self) -> Polytope:
        n = self.dim
        eye = jnp.eye(n, dtype=self.lower.dtype)
        H = jnp.concatenate([eye, -eye])
        h = jnp.concatenate([self.upper, -self.lower])
        keep = np.isfinite(np.asarray(h))
        return Polytope(H[keep], h[keep])

    def rows(self):
        return jnp.eye(self.dim, dtype=self.lower.dtype), self.lower, self.upper


def host_contains(set_: Box | Polytope, x, tol: float = 1e-9) -> np.ndarray:
    """`set_.contains(x, tol)` in NumPy on concrete data (no JAX dispatch or compilation, for
    the host-side checks of stored trajectories): x [..., n] -> bool [...]."""
    x = np.asarray(x, dtype=np.float64)
    if isinstance(set_, Box):
        lo, hi = np.asarray(set_.lower, np.float64), np.asarray(set_.upper, np.float64)
        return np.all((x >= lo - tol) & (x <= hi + tol), axis=-1)
    H, h = np.asarray(set_.H, np.float64), np.asarray(set_.h, np.float64)
    return np.all(x @ H.T <= h + tol, axis=-1)


def host_rows(set_: Box | Polytope) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`set_.rows()` as NumPy arrays (no JAX dispatch): (G, lo, hi), lo <= G x <= hi."""
    if isinstance(set_, Box):
        lo = np.asarray(set_.lower)
        return np.eye(lo.shape[-1], dtype=lo.dtype), lo, np.asarray(set_.upper)
    H, h = np.asarray(set_.H), np.asarray(set_.h)
    return H, np.full(h.shape, -np.inf), h


def box(lower, upper, dim: int | None = None) -> Box:
    """Validated box; scalars are broadcast to `dim`. Example: `box(-15, 15, dim=2)`."""
    lo, hi = jnp.asarray(lower, dtype=float), jnp.asarray(upper, dtype=float)
    if dim is not None:
        lo, hi = jnp.broadcast_to(lo, (dim,)), jnp.broadcast_to(hi, (dim,))
    if lo.ndim != 1:
        raise ValueError(f"box: argument 'lower' must be a vector (or a scalar with dim=...), "
                         f"got shape {lo.shape}")
    check_shape("upper", hi, lo.shape, "box")
    if np.any(np.isnan(np.asarray(lo))) or np.any(np.isnan(np.asarray(hi))):
        raise ValueError("box: arguments 'lower' and 'upper' must not contain NaN")
    if np.any(np.asarray(lo) > np.asarray(hi)):
        raise ValueError(f"box: argument 'lower' must be <= 'upper' entrywise, got lower={lo} "
                         f"and upper={hi}")
    return Box(lo, hi)


def polytope(H, h) -> Polytope:
    """Validated H-form polytope."""
    H, h = jnp.asarray(H), jnp.asarray(h)
    if H.ndim != 2:
        raise ValueError(f"polytope: argument 'H' must be a matrix (p, n), got shape {H.shape}")
    check_shape("h", h, (H.shape[0],), "polytope")
    for name, v in (("H", H), ("h", h)):
        check_float(name, v, "polytope")
        check_finite(name, v, "polytope")
    return Polytope(H, h)


ConstraintSet = Box | Polytope
