"""One ch6-exploration learning iteration: R closed loops of the robust LMPC (6.12) plus the
rebuild of CS~ (6.19) and Q~ (6.24), on the double integrator (6.26).

Measured, in one process:
- `host`: the closed loops with Clarabel, split over `--workers` CPU processes (the
  toolkit's default executor), then the set rebuild;
- `sets`: the rebuild alone for R roll-outs (hyperplane fits (6.22) as one batched call,
  qhull for the facets and the lower envelope), after compilation (second call timed);
- `baseline_osqp`: the way a direct implementation would run it: one closed loop at a time,
  one OSQP solve per step (persistent solver, default settings + polishing), on
  `--baseline-loops` loops, reported per loop and extrapolated to R (stated as such); with
  the OSQP statuses, since OSQP on this degenerate LP may only reach SOLVED_INACCURATE;
- `baseline_clarabel_serial`: the same loops one at a time with Clarabel in one process.

Iterations before the measured one are run (R roll-outs each) to reach its CS~ and Q~
(`--iteration`, default 1: CS~^0 = O).

    PYTHONPATH=. python experiments/bench/ch6_iteration.py --out results/bench/ch6_iteration.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from experiments import _robust  # noqa: E402
from experiments._output import write_json  # noqa: E402
from experiments.bench._machine import machine  # noqa: E402
from jlmpc.robust.host_loops import host_closed_loops  # noqa: E402
from jlmpc.robust.iteration import next_terminal, run_robust_iteration  # noqa: E402
from jlmpc.robust.sample_based import sample_based_sets  # noqa: E402
from jlmpc.solvers import Status, init, solve  # noqa: E402
from jlmpc.terminals import polyhedral_terminal  # noqa: E402
from rollouts.disturbances import box_uniform  # noqa: E402


def serial_loops(backend, ctrl, lp, O, x0, ws):
    """One closed loop at a time, one persistent solver: (seconds, statuses seen)."""
    from jlmpc.polytopes import as_h

    H, h = as_h(O)
    P, q, A, l, u = (np.array(a, dtype=float) for a in lp)
    state = init(backend, P, A)
    n = ctrl.n
    seen = {}
    t0 = time.perf_counter()
    for w in np.asarray(ws):
        x = np.asarray(x0, float).copy()
        for wt in w:
            if np.all(H @ x <= h + 1e-9):
                break
            l[:n], u[:n] = x, x
            res = solve(state, q, l, u)
            name = Status(int(res.status)).name
            seen[name] = seen.get(name, 0) + 1
            if res.status not in (Status.SOLVED, Status.SOLVED_INACCURATE):
                break
            x = ctrl.A @ x + ctrl.B @ np.asarray(res.x[n:n + ctrl.m]) + wt
    return time.perf_counter() - t0, seen


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _robust.add_common_arguments(p, R=1000)
    p.add_argument("--iteration", type=int, default=1)
    p.add_argument("--baseline-loops", type=int, default=20)
    p.add_argument("--jax-backend", default=None,
                   help="also time the jitted vmapped closed loops (executor 'jax') with this "
                        "LP backend, e.g. jax-ipm (first call incl. compilation, then warm)")
    p.add_argument("--skip-baselines", action="store_true")
    p.add_argument("--out", type=Path, default=Path("results/bench/ch6_iteration.json"))
    args = p.parse_args(argv)
    prob = _robust.problem(args)
    a = [-1.0, 0.0]
    terminal = polyhedral_terminal(prob.O)
    key = jax.random.PRNGKey(args.seed)
    box = ([-_robust.W_BOUND] * 2, [_robust.W_BOUND] * 2)
    lifted = []
    for _ in range(1, args.iteration):
        x0, _ = prob.ctrl.explore(prob.ctrl.lp(terminal), a, 1e-6)
        key, k = jax.random.split(key)
        res = run_robust_iteration(prob, terminal, x0, box_uniform(k, *box, (args.R, args.T)),
                            workers=args.workers)
        lifted.append(res.lifted)
        terminal = next_terminal(lifted)
    lp = prob.ctrl.lp(terminal)
    x0, _ = prob.ctrl.explore(lp, a, 1e-6)
    key, k = jax.random.split(key)
    ws = box_uniform(k, *box, (args.R, args.T))

    t0 = time.perf_counter()
    hl = host_closed_loops(prob.ctrl, lp, prob.O, x0, ws, args.workers)
    t1 = time.perf_counter()
    res = run_robust_iteration(prob, terminal, x0, ws, workers=args.workers)   # loops + sets
    t2 = time.perf_counter()
    steps = int(np.isfinite(hl.u).all(-1).sum())
    # the set rebuild alone (compiled by the call above)
    t3 = time.perf_counter()
    pts, vals, _ = sample_based_sets(prob.stage_cost, res.data, prob.O_vertices)
    new_terminal = next_terminal([*lifted, (pts, vals)])
    t4 = time.perf_counter()
    nb = min(args.baseline_loops, args.R)
    if args.skip_baselines:
        osqp_s = clar_s = float("nan")
        osqp_status = clar_status = {}
    else:
        osqp_s, osqp_status = serial_loops("osqp", prob.ctrl, lp, prob.O, x0, ws[:nb])
        clar_s, clar_status = serial_loops("clarabel", prob.ctrl, lp, prob.O, x0, ws[:nb])
    jax_part = {}
    if args.jax_backend:
        import jax.numpy as jnp

        from jlmpc.robust.iteration import closed_loop_runner

        runner = closed_loop_runner(prob, args.jax_backend)
        x0s = jnp.broadcast_to(jnp.asarray(x0), (args.R, 2))
        t5 = time.perf_counter()
        r = runner(lp, x0s, ws)
        jax.block_until_ready(r.x)
        t6 = time.perf_counter()
        r = runner(lp, x0s, ws)
        jax.block_until_ready(r.x)
        t7 = time.perf_counter()
        jres = run_robust_iteration(prob, terminal, x0, ws, "jax", args.jax_backend)
        t8 = time.perf_counter()
        both = (jres.arrival >= 0) & (res.arrival >= 0)
        same = both & (jres.arrival == res.arrival)
        dx = max((float(np.nanmax(np.abs(jres.x[i, :a + 1] - res.x[i, :a + 1])))
                  for i, a in enumerate(res.arrival) if same[i]), default=float("nan"))
        jax_part = {"jax_backend": args.jax_backend,
                    "jax_closed_loops_first_call_s": t6 - t5,
                    "jax_closed_loops_warm_s": t7 - t6,
                    "jax_iteration_s": t8 - t7,
                    "jax_steps_solved": int(np.sum(np.asarray(r.info.status) == 0)),
                    "jax_lp_statuses": {Status(int(k)).name: int(c) for k, c in zip(
                        *np.unique(np.asarray(r.info.status), return_counts=True))},
                    "jax_completed": int(((jres.arrival >= 0) & ~jres.failed).sum()),
                    "jax_same_arrival_as_host": int(same.sum()),
                    "jax_max_state_difference_vs_host": dx}
    out = {
        "benchmark": "ch6_iteration",
        "machine": machine(),
        "config": {"R": args.R, "iteration": args.iteration, "N": args.N,
                   "workers": args.workers, "mrpi_epsilon": args.mrpi_epsilon,
                   "lp_rows": int(lp.A.shape[0]), "lp_variables": int(lp.A.shape[1])},
        "x0": x0,
        "closed_loop_steps": steps,
        "host_closed_loops_s": t1 - t0,
        "host_iteration_s": t2 - t1,
        "sets_rebuild_s": t4 - t3,
        "cs_facets": int(np.asarray(new_terminal.h_mask).sum()),
        "q_pieces": int(np.asarray(new_terminal.g_mask).sum()),
        "stored_points": int(len(pts)),
        "baseline_loops": nb,
        "baseline_osqp_per_loop_s": osqp_s / nb,
        "baseline_osqp_extrapolated_R_s": osqp_s / nb * args.R,
        "baseline_osqp_statuses": osqp_status,
        "baseline_clarabel_serial_per_loop_s": clar_s / nb,
        "baseline_clarabel_serial_extrapolated_R_s": clar_s / nb * args.R,
        **jax_part,
    }
    out["speedup_vs_osqp_serial"] = out["baseline_osqp_extrapolated_R_s"] / out["host_iteration_s"]
    write_json(args.out, out)
    for k_, v in out.items():
        if k_ != "machine":
            print(f"{k_}: {v}")


if __name__ == "__main__":
    main()
