"""Batched, fully jitted ch4-clqr closed loops: the convex LMPC (4.19), N = 3, double
integrator (CLQR (4.25)), with a fixed terminal hull (`terminal_hull(memory, goal,
prune=False)`), the QP solved by the JAX ADMM with one shared factor (`jlmpc.closed_loop`).

Terminal block (`--terminal`): "epigraph" (default) is the hull in facet form
(`terminal_epigraph`: conv as H x <= h, the cost (4.14) as the max of the lower-envelope
planes, one epigraph variable: exactly (4.19e) with (4.14)); "hull" is the K-multiplier form.
Engine (`--engine`): "batch" (one scan over time around `solve_batch`) or "vmap" (vmap of
per-loop scans).

The hull: the memory of a few LMPC iterations from x_S = [-15, 1]. On a machine with
Clarabel these are learned (`jlmpc.learning.learn`, Clarabel) and saved next to --out; on a
GPU machine without Clarabel pass --memory FILE (that .npz), or the script learns them with
another host backend (`--learn-backend daqp|osqp`; default: the first of clarabel, daqp,
osqp that is installed; `learn` runs on the host, so the JAX backends are not options).
Initial states:
random convex combinations of stored states (inside the convex safe set, so feasible).
Reference (skippable with --no-cpu-baselines): the same closed loops one by one on the host
with OSQP and with Clarabel, both on the K-multiplier form (4.19); reported: max relative
difference of the iteration cost (realised cost) and the host time per closed loop.

    PYTHONPATH=. python experiments/bench/closed_loop_batch.py --out results/bench/cl.json
    PYTHONPATH=. python experiments/bench/closed_loop_batch.py --no-cpu-baselines \\
        --batch-sizes 1000,100000 --out cl_gpu.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)  # the script, not the library, chooses float64

from experiments.bench._machine import machine  # noqa: E402
from jlmpc import closed_loop as cl  # noqa: E402
from jlmpc.examples import CLQR_START, clqr_first_trajectory, clqr_problem  # noqa: E402
from jlmpc.memory import add_iteration, empty_memory  # noqa: E402
from jlmpc.policies import ConvexLMPC  # noqa: E402
from jlmpc.solvers import EqualityEliminated, IPMSettings, JaxQPSettings  # noqa: E402
from jlmpc.terminals import terminal_epigraph, terminal_hull  # noqa: E402

X_START = CLQR_START
GOAL_TOL = 1e-8


def host_closed_loop(solve, problem, x0, steps):
    """Closed loop on the host with the same goal test and step count; returns the cost."""
    A, B = np.asarray(problem.system.A), np.asarray(problem.system.B)
    Q, R = np.asarray(problem.cost.Q), np.asarray(problem.cost.R)
    x, J = np.asarray(x0, float), 0.0
    for _ in range(steps):
        if x @ x <= GOAL_TOL:
            break
        u = np.asarray(solve(x).u0, float)
        J += x @ Q @ x + u @ R @ u
        x = A @ x + B @ u
    if x @ x <= GOAL_TOL:
        J += x @ Q @ x
    return J


#: host backends `learn` can use, in the order the default picks the first installed one
LEARN_BACKENDS = ("clarabel", "daqp", "osqp")


def learn_backend() -> str:
    """The first installed of LEARN_BACKENDS (ValueError naming --memory when none is)."""
    import importlib.util

    for name in LEARN_BACKENDS:
        if importlib.util.find_spec(name) is not None:
            return name
    raise ValueError("closed_loop_batch: no host QP solver (clarabel, daqp, osqp) to learn "
                     "the hull with; pass --memory FILE (a .npz saved by a run elsewhere)")


def learned_memory(problem, iterations, backend):
    """Memory after `iterations` LMPC iterations from X_START (capacity = longest loop)."""
    from jlmpc.learning import learn

    traj0 = clqr_first_trajectory(problem, X_START, 10, 0.01, GOAL_TOL)
    res = learn(problem, X_START, traj0, 3, iterations, backend=backend,
                max_steps=traj0.x.shape[0], prune=True)
    if not res.ok:
        raise RuntimeError(res.failure)
    trajs = res.trajectories
    return [np.asarray(t.x) for t in trajs], [np.asarray(t.u) for t in trajs]


def memory_from(xs, us, problem):
    steps = max(x.shape[0] for x in xs)
    mem = empty_memory(len(xs), steps, 2, 1, dtype=jnp.float64)
    for x, u in zip(xs, us):
        mem = add_iteration(mem, problem.cost, x, u, problem.cost.u_ref)
    return mem


def initial_states(memory, B, seed=0):
    pts, _, mask = (np.asarray(a) for a in memory.flat())
    pts = pts[mask]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, pts.shape[0], (B, 3))
    w = rng.dirichlet(np.ones(3), B)
    return np.einsum("bk,bkn->bn", w, pts[idx])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-sizes", default="1000")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--iterations", type=int, default=2, help="LMPC iterations in the hull")
    ap.add_argument("--eps", type=float, default=1e-8, help="ADMM eps_abs = eps_rel")
    ap.add_argument("--memory", default=None, help=".npz with the stored trajectories")
    ap.add_argument("--learn-backend", default=None, choices=list(LEARN_BACKENDS))
    ap.add_argument("--reference", type=int, default=100,
                    help="closed loops re-run one by one with Clarabel for the agreement")
    ap.add_argument("--no-cpu-baselines", action="store_true")
    ap.add_argument("--terminal", default="epigraph", choices=["epigraph", "hull"])
    ap.add_argument("--engine", default="batch", choices=["batch", "vmap"])
    ap.add_argument("--backend", default="jax-ipm", choices=["jax-ipm", "jax"],
                    help="the reduced interior point (default) or the ADMM")
    ap.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    ap.add_argument("--chunk", type=int, default=0,
                    help="solve only unfinished loops, this many at a time (0: all, every step)")
    ap.add_argument("--out", default="results/bench/closed_loop_batch.json")
    args = ap.parse_args(argv)
    sizes = [int(float(s)) for s in args.batch_sizes.split(",")]
    problem = clqr_problem()
    have_cpu = not args.no_cpu_baselines
    if have_cpu:
        try:
            import clarabel  # noqa: F401
        except ImportError:
            print("Clarabel unavailable; skipping CPU baselines", file=sys.stderr)
            have_cpu = False
    out = Path(args.out)
    if args.memory:
        d = np.load(args.memory)
        xs = [d[f"x{j}"] for j in range(int(d["count"]))]
        us = [d[f"u{j}"] for j in range(int(d["count"]))]
    else:
        backend = args.learn_backend or learn_backend()
        xs, us = learned_memory(problem, args.iterations, backend)
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(out.with_suffix(".memory.npz"), count=len(xs),
                 **{f"x{j}": x for j, x in enumerate(xs)}, **{f"u{j}": u for j, u in enumerate(us)})
    memory = memory_from(xs, us, problem)
    hull = terminal_hull(memory, problem.goal, prune=False)
    terminal = terminal_epigraph(hull) if args.terminal == "epigraph" else hull
    lmpc = ConvexLMPC(problem.system, problem.cost, problem.state_set, problem.input_set, 3)
    dt = jnp.float64 if args.dtype == "float64" else jnp.float32
    eps = args.eps if args.dtype == "float64" else max(args.eps, 1e-4)
    settings = (IPMSettings() if args.backend == "jax-ipm"
                else JaxQPSettings(eps_abs=eps, eps_rel=eps))
    X_all = initial_states(memory, max(sizes))
    payload = {"benchmark": "closed_loop_batch", "machine": machine(),
               "problem": {"name": "ch4-clqr convex LMPC (4.19)", "N": 3,
                           "hull_points": int(hull.points.shape[0]), "steps": args.steps,
                           "goal_tol": GOAL_TOL, "stored_iterations": len(xs),
                           "terminal": args.terminal},
               "settings": {"eps": eps if args.backend == "jax" else "IPMSettings()",
                            "dtype": args.dtype, "engine": args.engine,
                            "backend": args.backend, "chunk": args.chunk},
               "runs": []}
    if args.terminal == "epigraph":
        payload["problem"]["epigraph_rows"] = {"hull_facets": int(terminal.H.shape[0]),
                                               "cost_planes": int(terminal.G.shape[0])}
    t0 = time.perf_counter()
    def cast(tree):
        return jax.tree_util.tree_map(
            lambda a: jnp.asarray(a, dt) if jnp.issubdtype(jnp.asarray(a).dtype, jnp.floating)
            else a, tree)

    lmpc_dt = ConvexLMPC(cast(problem.system), cast(problem.cost), problem.state_set,
                         problem.input_set, 3)
    terminal_dt = cast(terminal)
    policy, factor = cl.lmpc_policy(lmpc_dt, terminal_dt, settings,
                                    calibration_states=jnp.asarray(X_all[:8], dt),
                                    backend=args.backend)
    run = cl.batched_closed_loop(problem.system, policy, args.steps,
                                 cl.goal_test(problem.goal, GOAL_TOL), engine=args.engine,
                                 chunk=args.chunk or None)
    payload["setup_seconds"] = time.perf_counter() - t0
    nz, nc = factor.nz, factor.nc
    eliminated = isinstance(factor.solver, EqualityEliminated)
    payload["structure"] = {"nz": nz, "nc": nc, "equalities_eliminated": eliminated}
    if eliminated:
        payload["structure"].update(iterated_variables=int(factor.data.red.Z.shape[1]),
                                    iterated_rows=int(factor.data.red.Ar.shape[0]))
    if args.backend == "jax":
        inner = factor.data.inner if eliminated else factor.data
        payload["structure"]["rho"] = float(inner.op.rho)
    for B in sizes:
        X0 = jnp.asarray(X_all[:B], dt)
        t0 = time.perf_counter()
        r = run(X0)
        jax.block_until_ready(r)
        first = time.perf_counter() - t0
        best = np.inf
        for _ in range(3 if B <= 10000 else 1):
            t0 = time.perf_counter()
            r = run(X0)
            jax.block_until_ready(r)
            best = min(best, time.perf_counter() - t0)
        J = np.asarray(cl.iteration_costs(problem.cost, r))
        st = np.asarray(r.info.status)
        it = np.asarray(r.info.iterations)
        active = ~np.asarray(r.done[:, :-1])
        row = {"batch": B, "seconds": best, "first_call_seconds_incl_compile": first,
               "closed_loops_per_second": B / best,
               "qp_solves_per_second_unfinished_loops": int(
                   (~np.asarray(r.done[:, :-1])).sum()) / best,
               "status_counts_active_steps": {int(v): int(c) for v, c in
                                              zip(*np.unique(st[active], return_counts=True))},
               "iterations_mean": float(it[active].mean()), "iterations_max": int(it.max()),
               "reached_goal": int(np.asarray(r.done[:, -1]).sum())}
        if have_cpu and args.reference:
            from jlmpc.solvers import OSQPSettings

            k = min(B, args.reference)
            row["reference_closed_loops"] = k
            for name, sett in (("osqp", OSQPSettings()), ("clarabel", None)):
                host = lmpc.host(hull, name, sett)
                t0 = time.perf_counter()
                Jh = np.array([host_closed_loop(host.solve, problem, X_all[b], args.steps)
                               for b in range(k)])
                row[f"{name}_loop_seconds_per_closed_loop"] = (time.perf_counter() - t0) / k
                err = np.abs(J[:k] - Jh) / np.maximum(1.0, np.abs(Jh))
                row[f"{name}_failed_closed_loops"] = int(np.sum(~np.isfinite(Jh)))
                row[f"max_rel_iteration_cost_diff_vs_{name}"] = float(np.nanmax(err))
        payload["runs"].append(row)
        print(f"B={B}: {best:.3f} s ({B / best:.3g} loops/s), compile+run {first:.1f} s, "
              f"iters mean {row['iterations_mean']:.0f} max {row['iterations_max']}, "
              f"diff vs OSQP {row.get('max_rel_iteration_cost_diff_vs_osqp')}, vs Clarabel "
              f"{row.get('max_rel_iteration_cost_diff_vs_clarabel')}", flush=True)
    from experiments._output import write_json

    write_json(out, payload)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
