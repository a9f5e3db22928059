"""The Dubins car of Sections 4.6.2 and 5.6.1 as SQP problem pieces (pure JAX).

(4.26b): x = [z, y, v], u = [theta, a],  x+ = [z + v cos(theta), y + v sin(theta), v + a];
(4.26c): outside the ellipse ((z - z_o)/a_e)^2 + ((y - y_o)/b_e)^2 >= 1.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jlmpc.nlp.ocp import OCP


def dubins_step(x, u, p=None):
    """(4.26b) with unit sampling time."""
    return jnp.stack([x[0] + x[2] * jnp.cos(u[0]), x[1] + x[2] * jnp.sin(u[0]), x[2] + u[1]])


def ellipse_violation(x, obstacle):
    """(4.26c) as h(x) <= 0: 1 - ((z - z_o)/a_e)^2 - ((y - y_o)/b_e)^2, with
    obstacle = [z_o, y_o, a_e, b_e]."""
    zo, yo, ae, be = obstacle[0], obstacle[1], obstacle[2], obstacle[3]
    return jnp.atleast_1d(1.0 - ((x[0] - zo) / ae) ** 2 - ((x[1] - yo) / be) ** 2)


def dubins_reachable(x, point, steps: int, a_lb: float, a_ub: float,
                     rtol: float = 1e-4) -> bool:
    """A necessary condition for (4.26b) to reach `point` [z, y, v] from x [z, y, v] in `steps`
    steps with a in [a_lb, a_ub] and any heading: the speed must change by at most
    steps * a_bound, and the distance must be at most sum_k max |v_k| over the speed profiles
    that end at the point's speed (v_k in [v_0 + k a_lb, v_0 + k a_ub] and in
    [v_N - (N - k) a_ub, v_N - (N - k) a_lb]). False rules the point out (margin rtol
    (1 + bound), far above the SQP's feasibility tolerance); True decides nothing (the
    obstacle and the heading limits are ignored)."""
    return bool(dubins_reachable_many(x, np.asarray(point, float)[None], [steps], a_lb, a_ub,
                                      rtol)[0])


def dubins_reachable_many(x, points, steps, a_lb: float, a_ub: float,
                          rtol: float = 1e-4) -> np.ndarray:
    """`dubins_reachable` for many targets at once: points [K, 3], steps [K] (ints >= 1)
    -> bool [K] (the same test row by row, vectorised over a [K, max steps] mask)."""
    x, points = np.asarray(x, float), np.atleast_2d(np.asarray(points, float))
    steps = np.asarray(steps, np.int64).reshape(-1)
    v0, vN = x[2], points[:, 2:3]
    k = np.arange(int(steps.max(initial=1)))[None, :]
    used = k < steps[:, None]
    n = steps[:, None]
    lo = np.maximum(v0 + k * a_lb, vN - (n - k) * a_ub)
    hi = np.minimum(v0 + k * a_ub, vN - (n - k) * a_lb)
    gap = np.max(np.where(used, lo - hi, -np.inf), axis=1)    # an empty speed interval
    ok = gap <= rtol * (1.0 + abs(v0) + np.abs(vN[:, 0]))
    reach = np.sum(np.where(used, np.maximum(np.abs(lo), np.abs(hi)), 0.0), axis=1)
    dist = np.hypot(points[:, 0] - x[0], points[:, 1] - x[1])
    return ok & (dist <= reach + rtol * (1.0 + reach))


def quadratic_dubins_ocp(N: int) -> OCP:
    """A test family: the Dubins car (4.26b) with the ellipse obstacle (4.26c) and the
    tracking cost sum_k |x_k - goal|_Q^2 + |u_k|_R^2 + |x_N - goal|_Qf^2. Parameters
    p = dict(goal [3], obstacle [4], Q [3], R [2], Qf [3]) (diagonal weights)."""
    def stage(x, u, p):
        e = x - p["goal"]
        return jnp.sum(p["Q"] * e * e) + jnp.sum(p["R"] * u * u)

    def terminal(x, w, p):
        e = x - p["goal"]
        return jnp.sum(p["Qf"] * e * e)

    return OCP(n=3, m=2, N=N, dynamics=dubins_step, stage_cost=stage, terminal_cost=terminal,
               state_ineq=lambda x, p: ellipse_violation(x, p["obstacle"]))
