"""Disturbance samplers for Chapter 6's Monte Carlo studies, all driven by a `jax.random` key
so that a seed reproduces a study. Each returns samples [*shape, n]."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np


def _check_box(lower, upper):
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    if lo.ndim != 1 or lo.shape != hi.shape:
        raise ValueError(f"argument 'lower' and 'upper' must be vectors of one shape, got "
                         f"{lo.shape} and {hi.shape}")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or np.any(lo > hi):
        raise ValueError("arguments 'lower' <= 'upper' must be finite")
    return jnp.asarray(lo), jnp.asarray(hi)


def box_uniform(key, lower, upper, shape=()):
    """Uniform on the box [lower, upper] (e.g. |w|_inf <= 0.1 in (6.26))."""
    lo, hi = _check_box(lower, upper)
    return jax.random.uniform(key, (*shape, lo.size), lo.dtype, lo, hi)


def box_vertices(lower, upper):
    """The 2^n vertices [2^n, n] of a box (the disturbance vertices of (6.12))."""
    lo, hi = _check_box(lower, upper)
    corners = np.array(list(itertools.product([0, 1], repeat=lo.size)), dtype=float)
    return lo[None, :] + jnp.asarray(corners, lo.dtype) * (hi - lo)[None, :]


def vertex_sampler(key, V, shape=()):
    """Uniformly chosen vertices of V [v, n] (worst-case-like disturbance sequences)."""
    V = jnp.asarray(V)
    if V.ndim != 2:
        raise ValueError(f"argument 'V' must have shape (v, n), got {V.shape}")
    idx = jax.random.randint(key, shape, 0, V.shape[0])
    return V[idx]


def polytope_uniform(key, V, shape=(), oversample: int = 4):
    """Uniform on conv(V) by rejection from the bounding box: `oversample` candidates per
    sample, the first accepted one kept; a sample with no accepted candidate falls back to
    a random convex combination of vertices (reported by the second output)."""
    from scipy.spatial import Delaunay

    V = np.asarray(V, dtype=float)
    if V.ndim != 2:
        raise ValueError(f"argument 'V' must have shape (v, n), got {V.shape}")
    tri = Delaunay(V)
    k1, k2 = jax.random.split(key)
    cand = np.asarray(box_uniform(k1, V.min(0), V.max(0), (*shape, oversample)))
    ok = tri.find_simplex(cand.reshape(-1, V.shape[1])).reshape(cand.shape[:-1]) >= 0
    first = np.argmax(ok, axis=-1)
    got = np.take_along_axis(cand, first[..., None, None], axis=-2)[..., 0, :]
    lam = np.asarray(jax.random.dirichlet(k2, jnp.ones(V.shape[0]), shape))
    fallback = ~ok.any(axis=-1)
    out = np.where(fallback[..., None], lam @ V, got)
    return jnp.asarray(out), jnp.asarray(fallback)


def truncated_gaussian(key, lower, upper, std, shape=()):
    """Independent Gaussians N(0, std^2) per coordinate, truncated to [lower, upper]."""
    lo, hi = _check_box(lower, upper)
    std = jnp.broadcast_to(jnp.asarray(std, lo.dtype), lo.shape)
    if np.any(np.asarray(std) <= 0):
        raise ValueError("argument 'std' must be positive")
    full = (*shape, lo.size)
    z = jax.random.truncated_normal(key, jnp.broadcast_to(lo / std, full),
                                    jnp.broadcast_to(hi / std, full), full, lo.dtype)
    return z * jnp.broadcast_to(std, full)
