"""System identification for racing (Section 9.3).

* Kinematics (9.12): Euler-discretised curvilinear position update from the velocities,
  linearised exactly with `jax.jacfwd` (kappa(s) is piecewise constant, so d kappa / ds = 0).
* Dynamics (9.13)-(9.14): for v_x, v_y, w_z a local linear model
  v_{k+1} = Gamma [v_x, v_y, w_z, input, 1] fitted by weighted least squares over the P
  nearest stored transitions in the ||.||_Q norm, weighted by the Epanechnikov kernel
  K(||x - x_k||_Q^2 / h); input = a for v_x, delta for v_y and w_z. Closed form (normal
  equations, 5 x 5), batched over the horizon's linearisation points.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


def epanechnikov(u):
    """K(u) = 3/4 (1 - u^2) for |u| < 1, else 0 (Section 9.3.2); elementwise."""
    return jnp.where(jnp.abs(u) < 1.0, 0.75 * (1.0 - u ** 2), 0.0)


def kinematics(x, kappa, dt):
    """(9.12): [e_psi, s, e_y] at k+1 from x = [v_x, v_y, w_z, e_psi, s, e_y] [n] at k and the
    curvature kappa = kappa(s_k) (a number); -> [3]."""
    vx, vy, wz, epsi, s, ey = (x[i] for i in range(6))
    sdot = (vx * jnp.cos(epsi) - vy * jnp.sin(epsi)) / (1.0 - kappa * ey)
    return jnp.stack([epsi + dt * (wz - sdot * kappa), s + dt * sdot,
                      ey + dt * (vx * jnp.sin(epsi) + vy * jnp.cos(epsi))])


def kinematics_substepped(x, track, dt, n_sub: int):
    """(9.12) integrated with `n_sub` Euler sub-steps of dt / n_sub, the curvature looked up
    at each sub-step's s (as the plants integrate the curvilinear equations), the velocities
    held at x[0:3] over the step: [e_psi, s, e_y] at k+1 -> [3]. n_sub = 1 with kappa(s_k) is
    `kinematics`. Across a curvature jump between track segments this is exact up to the
    sub-step; the single Euler step is not (at 3-4 m/s one 0.1 s step covers 0.3-0.4 m)."""
    from rollouts.envs import track as trk

    h = dt / n_sub
    vx, vy, wz = x[0], x[1], x[2]

    def body(_, p):
        epsi, s, ey = p[0], p[1], p[2]
        kappa = trk.curvature(track, s)
        sdot = (vx * jnp.cos(epsi) - vy * jnp.sin(epsi)) / (1.0 - kappa * ey)
        return p + h * jnp.stack([wz - sdot * kappa, sdot,
                                  vx * jnp.sin(epsi) + vy * jnp.cos(epsi)])

    # unrolled: n_sub is a small static count, and each pass of an XLA while loop costs
    # more on the CPU than the few scalar operations of the body
    return jax.lax.fori_loop(0, n_sub, body, x[3:6], unroll=True)


def kinematics_substepped_jacobian(x, track, dt, n_sub: int):
    """(f [3], df/dx [3, 6]) of `kinematics_substepped` (forward-mode, the value from the
    same pass; d kappa / ds = 0)."""
    def both(y):
        f = kinematics_substepped(y, track, dt, n_sub)
        return f, f

    J, f = jax.jacfwd(both, has_aux=True)(x)
    return f, J


def kinematics_jacobian(x, kappa, dt):
    """(f [3], df/dx [3, 6]) of (9.12) at x (exact, by forward-mode autodiff)."""
    f = kinematics(x, kappa, dt)
    return f, jax.jacfwd(kinematics)(x, kappa, dt)


class VelocityModels(NamedTuple):
    """Gamma^l(x_bar) of (9.13) for l = v_x, v_y, w_z at each of B points: gamma [B, 3, 5]
    (rows v_x, v_y, w_z; columns v_x, v_y, w_z, input, 1); weights [B, W]: the kernel weight
    of every stored transition (zero outside the P nearest); neighbours [B]: how many
    transitions are among the P nearest (P, or more with ties at the P-th distance)."""

    gamma: jax.Array
    weights: jax.Array
    neighbours: jax.Array


def _bisect_count(w, k, nbits: int, where=None):
    """The smallest t in [0, 2^nbits - 1] with #{w <= t (and `where`)} >= k, per row of the
    non-negative integers w [..., W] (k [...] or an int): nbits counting passes."""
    lo = jnp.zeros(w.shape[:-1], w.dtype)
    hi = jnp.full(w.shape[:-1], 2 ** nbits - 1, w.dtype)

    def body(_, c):
        lo, hi = c
        mid = lo + (hi - lo) // 2
        le = w <= mid[..., None]
        big = jnp.sum(le if where is None else le & where, axis=-1) >= k
        return jnp.where(big, lo, mid + 1), jnp.where(big, mid, hi)

    return jax.lax.fori_loop(0, nbits, body, (lo, hi))[0]


def kth_smallest(d, k: int):
    """Exact k-th smallest entry along the last axis of d [..., W] (entries >= 0, +inf
    allowed), by bisection on the IEEE-754 bit pattern (monotone for non-negative floats),
    no sort: float32 in 31 counting passes; float64 in two stages of 32-bit words, the high
    word's 31 passes, then the low word's 32 among the entries of that high word, skipped when
    every row has one such entry (typical for distances). XLA's CPU top_k/sort at W = 640,
    k = 80 cost ~1-2 ms here; the 64 passes over the 64-bit pattern 0.21 ms; this ~0.12 ms.
    -> [...]."""
    if d.dtype != jnp.float64:
        bits = jax.lax.bitcast_convert_type(d, jnp.int32)
        return jax.lax.bitcast_convert_type(_bisect_count(bits, k, 31), d.dtype)
    bits = jax.lax.bitcast_convert_type(d, jnp.int64)
    high = (bits >> 32).astype(jnp.int32)                    # >= 0: the sign bit is 0
    low = (bits & 0xFFFFFFFF).astype(jnp.uint32)
    th = _bisect_count(high, k, 31)
    bucket = high == th[..., None]
    k_low = k - jnp.sum(high < th[..., None], axis=-1)       # rank inside the bucket, >= 1
    tl = jax.lax.cond(jnp.all(jnp.sum(bucket, axis=-1) == 1),
                      lambda: jnp.max(jnp.where(bucket, low, jnp.uint32(0)), axis=-1),
                      lambda: _bisect_count(low, k_low, 32, bucket))
    out = (th.astype(jnp.int64) << 32) | tl.astype(jnp.int64)
    return jax.lax.bitcast_convert_type(out, d.dtype)


def kth_threshold(d, k: int):
    """A threshold t [...] per row of d [..., W] (entries >= 0, +inf allowed) with
    {d <= t} = {d <= kth_smallest(d, k)}: the k smallest entries, with ties at the k-th.
    Bisection on the IEEE-754 bit pattern between the row's minimum and maximum that stops
    where a midpoint has exactly k entries at or below it (then no entry lies between the k-th
    and it), else at the k-th smallest itself (ties there). A while loop over the rows not yet
    done: on the racing sys-ID's distances ~19 passes instead of `kth_smallest`'s 31-63."""
    ibits = {jnp.dtype(jnp.float64): jnp.int64, jnp.dtype(jnp.float32): jnp.int32}
    if d.dtype not in ibits:
        raise TypeError(f"kth_threshold: argument 'd' must be float32 or float64, got "
                        f"{d.dtype}")
    bits = jax.lax.bitcast_convert_type(d, ibits[d.dtype])    # monotone: d >= 0
    lo, hi = jnp.min(bits, axis=-1), jnp.max(bits, axis=-1)
    # the answer lies in [lo, hi]; every entry is at or below hi, so hi is done when k = W
    done = jnp.full(lo.shape, d.shape[-1] == k)

    def cond(c):
        lo, hi, done = c
        return jnp.any(~done & (lo < hi))

    def body(c):
        lo, hi, done = c
        mid = lo + (hi - lo) // 2
        count = jnp.sum(bits <= mid[..., None], axis=-1)
        big = (count >= k) & ~done
        return (jnp.where(big | done, lo, mid + 1), jnp.where(big, mid, hi),
                done | (count == k))

    hi = jax.lax.while_loop(cond, body, (lo, hi, done))[1]
    return jax.lax.bitcast_convert_type(hi, d.dtype)


def spd_solve(G, r):
    """Solves G X = r for small symmetric positive definite G [..., f, f], r [..., f, o] by
    unrolled Gauss-Jordan elimination without pivoting (stable for SPD; ~10x faster than a
    batched LAPACK call on CPU at f = 5)."""
    f = G.shape[-1]
    Ab = jnp.concatenate([G, r], axis=-1)
    for i in range(f):
        piv = Ab[..., i:i + 1, :] / Ab[..., i:i + 1, i:i + 1]
        Ab = (Ab - Ab[..., :, i:i + 1] * piv).at[..., i:i + 1, :].set(piv)
    return Ab[..., f:]


def local_linear_regression(features, targets, weights, ridge=0.0):
    """Weighted least squares argmin_G sum_i w_i ||y_i - G phi_i||^2 (+ ridge ||G||^2), closed
    form (normal equations). features [..., P, f], targets [..., P, o], weights [..., P]
    -> G [..., o, f]."""
    wf = features * weights[..., None]
    gram = jnp.einsum("...pi,...pj->...ij", wf, features)
    rhs = jnp.einsum("...pi,...po->...io", wf, targets)
    gram = gram + ridge * jnp.eye(features.shape[-1], dtype=features.dtype)
    return jnp.swapaxes(spd_solve(gram, rhs), -1, -2)


def velocity_models(x_bar, x_data, u_data, x_next, mask, num_neighbours: int, bandwidth,
                    weight, ridge=0.0) -> VelocityModels:
    """(9.13)-(9.14) at B linearisation points, batched.

    x_bar [B, n]; stored transitions x_data [W, n], u_data [W, 2] (delta, a), x_next [W, n],
    mask [W] (valid ones); num_neighbours P (static int); bandwidth h; weight [n] the
    diagonal of Q (Table 9.1: (0.1, 1, 1, 0, 0, 0)), ||y||_Q^2 = sum (q_i y_i)^2 as the
    thesis writes it (y'Q'Qy). The P nearest (I(x) of (9.13)) are selected by a threshold at
    the P-th smallest distance; the regression runs over the whole window with zero weight
    outside them (same result, no gather).
    """
    W = x_data.shape[0]
    if not isinstance(num_neighbours, int) or not 1 <= num_neighbours <= W:
        raise ValueError(f"velocity_models: argument 'num_neighbours' must be an int in "
                         f"[1, {W}], got {num_neighbours!r}")
    w_np = np.asarray(weight, dtype=float)
    cols = np.nonzero(w_np)[0]                      # static: only weighted coordinates
    # a sum of one [B, W] term per weighted coordinate: XLA's CPU reduction over a short
    # minor axis (jnp.sum of [B, W, 3] over the 3) costs ~10x more than the terms
    d2 = jnp.zeros((x_bar.shape[0], W), x_data.dtype)                      # [B, W]
    for c in cols:
        d2 = d2 + ((x_bar[:, c, None] - x_data[None, :, c])
                   * jnp.asarray(w_np[c], x_data.dtype)) ** 2
    d2 = jnp.where(mask[None], d2, jnp.inf)
    tau = kth_threshold(d2, num_neighbours)                 # [B]: the same set as the k-th
    near = (d2 <= tau[:, None]) & mask[None]
    kern = jnp.where(near, epanechnikov(jnp.where(near, d2, 0.0) / bandwidth), 0.0)
    one = jnp.ones_like(x_data[:, :1])
    phi_a = jnp.concatenate([x_data[:, :3], u_data[:, 1:2], one], axis=-1)   # v_x: input a
    phi_d = jnp.concatenate([x_data[:, :3], u_data[:, 0:1], one], axis=-1)   # v_y, w_z: delta
    # all weighted sums of the normal equations in one [B, W] @ [W, 65] product
    W_ = x_data.shape[0]
    F = jnp.concatenate([(phi_a[:, :, None] * phi_a[:, None, :]).reshape(W_, 25),
                         phi_a * x_next[:, 0:1],
                         (phi_d[:, :, None] * phi_d[:, None, :]).reshape(W_, 25),
                         (phi_d[:, :, None] * x_next[:, None, 1:3]).reshape(W_, 10)], axis=-1)
    S = kern @ F
    B = x_bar.shape[0]
    eye = ridge * jnp.eye(5, dtype=x_data.dtype)[None]
    g_vx = spd_solve(S[:, :25].reshape(B, 5, 5) + eye, S[:, 25:30].reshape(B, 5, 1))
    g_lat = spd_solve(S[:, 30:55].reshape(B, 5, 5) + eye, S[:, 55:65].reshape(B, 5, 2))
    gamma = jnp.concatenate([jnp.swapaxes(g_vx, -1, -2), jnp.swapaxes(g_lat, -1, -2)], axis=1)
    return VelocityModels(gamma, kern, jnp.sum(near, axis=-1))
