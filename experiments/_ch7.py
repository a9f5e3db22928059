"""Shared pieces of the Chapter 7 experiments (jlmpc.policy_robust)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments import _progress


def setup():
    jax.config.update("jax_enable_x64", True)
    from jlmpc.policy_robust.problem import section_7_5

    return section_7_5()


def iteration_cost(problem, loop) -> float:
    return float(np.sum(loop.cost))


def domain_iterations(args, problem, iterations: int, seed: int, steps: int):
    """Section 7.5.2: x0^j the furthest feasible point along a^j = [(-1)^j, 0] (C^j of (7.25)),
    the closed loop of (7.1), (7.24) under uniform disturbances on W, then CS^j, Q^j. An
    iteration whose loop meets a state with no usable LP ends the run there: its record has
    `failure`, and `history` holds the sets of the iterations before it."""
    from jlmpc.policy_robust.iteration import closed_loop, update_safe_set
    from jlmpc.policy_robust.lmpc import (
        LMPCInfeasible,
        algorithm1_problems,
        explore,
        safe_set_forms,
    )
    from jlmpc.policy_robust.vertex_set import goal_set

    rng = np.random.default_rng(seed)
    cs = goal_set(problem.O_vertices, problem.K)
    history = [cs]
    records = []
    for j in range(1, iterations + 1):
        t0 = time.perf_counter()
        forms = safe_set_forms(cs)
        alg = algorithm1_problems(problem, forms)
        a = np.array([(-1.0) ** j, 0.0])
        x0 = explore(problem, alg, a, margin=1e-4)
        ws = rng.uniform(-0.1, 0.1, size=(steps, problem.n))
        try:
            loop = closed_loop(problem, alg, forms, x0, ws, steps=steps)
        except LMPCInfeasible as e:          # no usable LP at a step: reported, not raised
            records.append({"j": j, "x0": x0.tolist(), "failure": str(e)[:500],
                            "seconds": time.perf_counter() - t0})
            _progress.note(args, f"ch7: iteration {j} failed: {str(e)[:200]}")
            break
        cs = update_safe_set(problem, cs, [loop.trees], forms)
        history.append(cs)
        records.append({"j": j, "x0": x0.tolist(), "steps": int(len(loop.u)),
                        "arrival": int(loop.arrival), "columns": cs.size,
                        "realised_cost": float(np.sum(loop.cost)),
                        "max_abs_x": float(np.abs(loop.x).max()),
                        "max_abs_u": float(np.abs(loop.u).max()),
                        "seconds": time.perf_counter() - t0})
        _progress.note(args, f"ch7: iteration {j}: x0 = {x0.round(4).tolist()}, "
                             f"{cs.size} columns, {records[-1]['seconds']:.1f} s")
    return history, records


def q_grid(cs_list, n_grid: int = 41):
    """Q^j on a grid (NaN outside CS^j) for every j: [J, n_grid, n_grid], from Q^j's
    precomputed facets (`safe_policy_facets`: exact, tested against Clarabel; the batched LP
    ends MAX_ITER at some grid points on the hull's boundary)."""
    from jlmpc.policy_robust.qfunction import safe_policy_envelope, safe_policy_facets
    from jlmpc.solvers import Status

    g = np.linspace(-10, 10, n_grid)
    P = np.stack(np.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)
    out = []
    for cs in cs_list:
        _, v, st = safe_policy_envelope(safe_policy_facets(cs), jnp.asarray(P))
        v = np.where(np.asarray(st) == Status.SOLVED, np.asarray(v), np.nan)
        out.append(v.reshape(n_grid, n_grid))
    return g, np.array(out), P


def hull_polygon(cs):
    from scipy.spatial import ConvexHull

    X = np.asarray(cs.X)
    h = ConvexHull(X)
    v = X[h.vertices]
    return np.vstack([v, v[:1]])
