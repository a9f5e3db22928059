"""Race tracks in the curvilinear (Frenet) frame of Chapter 9 (Figure 9.1).

A track is a closed chain of straights and circular arcs with a constant half-width. Positions
are either global (X, Y, psi) or curvilinear (s, e_y, e_psi): `s` is the arc length along the
centreline, `e_y` the signed lateral distance (positive to the left of the direction of
travel) and `e_psi` the heading error. Signed curvature `kappa(s)` is positive for left
(counter-clockwise) turns, so that `1 - kappa e_y` in (9.12) shrinks on the inside of a bend.

Everything here except the constructors is a pure JAX function of a `Track` pytree and arrays
(jit / vmap friendly). Constructors validate their inputs in Python.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


class Track(NamedTuple):
    """A closed track of `n` segments (arrays of shape (n,) unless noted).

    seg_s0: arc length at each segment's start; seg_len: segment lengths; seg_kappa: signed
    curvatures (0 for a straight); seg_x0, seg_y0, seg_psi0: the centreline pose at each
    segment's start; length: () total length L; half_width: () half-width of the track.
    """

    seg_s0: jnp.ndarray
    seg_len: jnp.ndarray
    seg_kappa: jnp.ndarray
    seg_x0: jnp.ndarray
    seg_y0: jnp.ndarray
    seg_psi0: jnp.ndarray
    length: jnp.ndarray
    half_width: jnp.ndarray


def wrap_angle(a):
    """Wraps angles to [-pi, pi)."""
    return (a + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


def _advance(x, y, psi, length, kappa):
    """End pose of a straight (kappa = 0) or arc of `length` from pose (x, y, psi)."""
    dpsi = kappa * length
    small = jnp.abs(kappa) < 1e-12
    k = jnp.where(small, 1.0, kappa)
    xe = jnp.where(small, x + length * jnp.cos(psi), x + (jnp.sin(psi + dpsi) - jnp.sin(psi)) / k)
    ye = jnp.where(small, y + length * jnp.sin(psi), y - (jnp.cos(psi + dpsi) - jnp.cos(psi)) / k)
    return xe, ye, psi + dpsi


def from_segments(lengths, curvatures, half_width: float, *, closure_tol: float = 1e-3) -> Track:
    """Builds a closed track starting at the origin heading along +X.

    lengths: (n,) positive segment lengths [m]; curvatures: (n,) signed curvatures [1/m]
    (0 = straight, +1/r = left arc of radius r, -1/r = right arc); half_width: > 0 [m].
    Raises ValueError unless the chain closes (end pose equals start pose within
    `closure_tol` metres / radians, modulo 2 pi in heading).
    """
    lengths = np.asarray(lengths, dtype=float)
    curvatures = np.asarray(curvatures, dtype=float)
    if lengths.ndim != 1 or lengths.size == 0:
        raise ValueError(f"lengths: expected a non-empty 1-D sequence, got shape {lengths.shape}")
    if curvatures.shape != lengths.shape:
        raise ValueError(f"curvatures: expected shape {lengths.shape} (one per segment), "
                         f"got {curvatures.shape}")
    if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
        raise ValueError(f"lengths: expected finite positive values, got {lengths.tolist()}")
    if not np.all(np.isfinite(curvatures)):
        raise ValueError(f"curvatures: expected finite values, got {curvatures.tolist()}")
    if not (isinstance(half_width, (int, float)) and math.isfinite(half_width) and half_width > 0):
        raise ValueError(f"half_width: expected a finite number > 0, got {half_width!r}")
    bad = np.abs(curvatures) * half_width >= 1.0
    if np.any(bad):
        raise ValueError(f"curvatures: expected |kappa| * half_width < 1 (the inner edge must not "
                         f"pass the arc centre), got kappa {curvatures[bad].tolist()} with "
                         f"half_width {half_width}")
    n = lengths.size
    x0, y0, psi0 = np.zeros(n), np.zeros(n), np.zeros(n)
    x, y, psi = 0.0, 0.0, 0.0
    for i in range(n):
        x0[i], y0[i], psi0[i] = x, y, psi
        x, y, psi = (float(v) for v in _advance(x, y, psi, lengths[i], curvatures[i]))
    heading_gap = abs((psi + math.pi) % (2 * math.pi) - math.pi)
    gap = math.hypot(x, y)
    if gap > closure_tol or heading_gap > closure_tol:
        raise ValueError(f"lengths/curvatures: expected a closed chain (end pose = start pose "
                         f"within {closure_tol}), got an end at X={x:.4f}, Y={y:.4f} m with a "
                         f"heading off by {heading_gap:.4f} rad")
    s0 = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    return Track(seg_s0=jnp.asarray(s0), seg_len=jnp.asarray(lengths),
                 seg_kappa=jnp.asarray(curvatures), seg_x0=jnp.asarray(x0),
                 seg_y0=jnp.asarray(y0), seg_psi0=jnp.asarray(psi0),
                 length=jnp.asarray(float(lengths.sum())),
                 half_width=jnp.asarray(float(half_width)))


def oval(half_width: float = 0.4) -> Track:
    """The oval of Chapter 9 (public racing code): straight 1, left half-circle of length 4.5,
    straight 2, left half-circle 4.5, straight 1 (radius 4.5/pi); L = 13 m, counter-clockwise."""
    k = math.pi / 4.5
    return from_segments([1.0, 4.5, 2.0, 4.5, 1.0], [0.0, k, 0.0, k, 0.0], half_width)


def l_shape(half_width: float = 0.4) -> Track:
    """The L-shaped track of Chapter 9 (public racing code), counter-clockwise, L = 19.23 m:
    straight 1.0, left arc 4.5 (180 deg), right arc 2.25 (90 deg), left arc 4.5 (180 deg),
    straight 9/pi (2.865), left arc 2.25 (90 deg), straight 9/pi - 1 (1.865); radius 4.5/pi."""
    k = math.pi / 4.5
    straight = 2 * 4.5 / math.pi
    return from_segments([1.0, 4.5, 2.25, 4.5, straight, 2.25, straight - 1.0],
                         [0.0, k, -k, k, 0.0, k, 0.0], half_width)


TRACKS = {"oval": oval, "l_shape": l_shape}


def get_track(name: str) -> Track:
    """A built-in track by name ('oval' or 'l_shape')."""
    if name not in TRACKS:
        raise ValueError(f"name: expected one of {sorted(TRACKS)}, got {name!r}")
    return TRACKS[name]()


def _segment_index(track: Track, s):
    """Index of the segment holding s (s taken modulo L); s: (...) -> (...) int."""
    s_mod = jnp.mod(s, track.length)
    # compare_all: one broadcast comparison against the few segment starts; the default
    # "scan" method is a while loop of log2(#segments) gathers, ~20 us a call on XLA's CPU
    idx = jnp.searchsorted(track.seg_s0, s_mod, side="right", method="compare_all") - 1
    return jnp.clip(idx, 0, track.seg_s0.shape[0] - 1), s_mod


def curvature(track: Track, s):
    """kappa(s) of (9.12), piecewise constant; s: (...) -> (...)."""
    idx, _ = _segment_index(track, s)
    return track.seg_kappa[idx]


def centerline(track: Track, s):
    """Centreline pose (X, Y, psi) at arc length s; s: (...) -> three (...) arrays."""
    idx, s_mod = _segment_index(track, s)
    ds = s_mod - track.seg_s0[idx]
    return _advance(track.seg_x0[idx], track.seg_y0[idx], track.seg_psi0[idx], ds,
                    track.seg_kappa[idx])


def to_global(track: Track, s, e_y, e_psi):
    """(s, e_y, e_psi) -> (X, Y, psi): the centreline point plus e_y along its left normal."""
    xc, yc, psic = centerline(track, s)
    return xc - e_y * jnp.sin(psic), yc + e_y * jnp.cos(psic), wrap_angle(psic + e_psi)


def _project_segments(track: Track, x, y):
    """Closest point of each segment to scalar (x, y): (arc length into segment t, distance)."""
    x0, y0, psi0, kap, ln = (track.seg_x0, track.seg_y0, track.seg_psi0, track.seg_kappa,
                             track.seg_len)
    c, sn = jnp.cos(psi0), jnp.sin(psi0)
    # straight: projection on the tangent, clamped
    t_line = jnp.clip((x - x0) * c + (y - y0) * sn, 0.0, ln)
    # arc: centre at start + (1/kappa) * left normal; angle swept from the start radius
    small = jnp.abs(kap) < 1e-12
    k = jnp.where(small, 1.0, kap)
    cx, cy = x0 - sn / k, y0 + c / k
    rx0, ry0 = x0 - cx, y0 - cy
    px, py = x - cx, y - cy
    phi = jnp.arctan2(rx0 * py - ry0 * px, rx0 * px + ry0 * py) * jnp.sign(k)
    span = jnp.abs(k) * ln
    half_gap = jnp.pi - 0.5 * span  # centre the 2 pi window on the arc so clamping is nearest
    phi = jnp.mod(phi + half_gap, 2.0 * jnp.pi) - half_gap
    t_arc = jnp.clip(phi / jnp.abs(k), 0.0, ln)
    t = jnp.where(small, t_line, t_arc)
    xe, ye, _ = _advance(x0, y0, psi0, t, kap)
    return t, jnp.hypot(x - xe, y - ye)


def to_curvilinear(track: Track, x, y, psi):
    """(X, Y, psi) -> (s, e_y, e_psi) by the nearest centreline point; s in [0, L).

    Scalars in, scalars out (vmap for batches). Valid while the point is closer to its own
    stretch of centreline than to any other, i.e. on and near the track.
    """
    t, dist = _project_segments(track, x, y)
    i = jnp.argmin(dist)
    s = jnp.mod(track.seg_s0[i] + t[i], track.length)
    xc, yc, psic = centerline(track, track.seg_s0[i] + t[i])
    e_y = -(x - xc) * jnp.sin(psic) + (y - yc) * jnp.cos(psic)
    return s, e_y, wrap_angle(psi - psic)


def unwrap_progress(s_prev, s_mod, length):
    """Continuous arc length: s_prev (unwrapped, may exceed L) and a new s_mod in [0, L) ->
    s_prev + the shortest signed advance. Lap k is complete once the result >= k L (9.3)."""
    ds = jnp.mod(s_mod - jnp.mod(s_prev, length) + 0.5 * length, length) - 0.5 * length
    return s_prev + ds


def lap_count(track: Track, s_unwrapped):
    """Number of completed laps for unwrapped arc length(s)."""
    return jnp.floor_divide(s_unwrapped, track.length).astype(jnp.int32)


def lap_times(track: Track, s_unwrapped, dt: float, n_laps: int):
    """Times [s] at which an unwrapped arc-length trajectory s (T,) sampled every dt first
    reaches k L for k = 1..n_laps (linear interpolation), then their differences = the lap
    times (n_laps,); NaN for laps not completed. Time 0 is the first sample."""
    s = jnp.asarray(s_unwrapped)
    targets = [track.length * k for k in range(1, n_laps + 1)]

    def crossing(target):
        above = s >= target
        j = jnp.argmax(above)
        j0 = jnp.maximum(j - 1, 0)
        frac = jnp.where(j > 0, (target - s[j0]) / jnp.maximum(s[j] - s[j0], 1e-12), 0.0)
        return jnp.where(jnp.any(above), (j0.astype(frac.dtype) + frac) * dt, jnp.nan)

    times = jnp.stack([crossing(tg) for tg in targets])
    return jnp.diff(jnp.concatenate([jnp.zeros(1, times.dtype), times]))


def on_track(track: Track, e_y, margin: float = 0.0):
    """True where |e_y| <= half_width - margin (the state constraint of 10.4.2)."""
    return jnp.abs(e_y) <= track.half_width - margin


def pad(track: Track, n_segments: int) -> Track:
    """The same track with zero-length straights appended at the closing point, so that tracks
    with different segment counts share array shapes (one jit compilation for all)."""
    n = int(track.seg_len.shape[0])
    if not (isinstance(n_segments, int) and n_segments >= n):
        raise ValueError(f"n_segments: expected an int >= {n} (the track's segment count), "
                         f"got {n_segments!r}")
    k = n_segments - n
    xe, ye, psie = _advance(track.seg_x0[-1], track.seg_y0[-1], track.seg_psi0[-1],
                            track.seg_len[-1], track.seg_kappa[-1])

    def ext(a, v):
        return jnp.concatenate([a, jnp.full((k,), v, a.dtype)])

    return track._replace(seg_s0=ext(track.seg_s0, track.length), seg_len=ext(track.seg_len, 0.0),
                          seg_kappa=ext(track.seg_kappa, 0.0), seg_x0=ext(track.seg_x0, xe),
                          seg_y0=ext(track.seg_y0, ye), seg_psi0=ext(track.seg_psi0, psie))
