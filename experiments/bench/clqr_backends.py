"""Benchmark: the ch4-clqr learning loop (convex LMPC, N = 3, 20 iterations) with each CPU
backend: time per closed-loop step, per QP solve and per learning iteration, and accuracy
against the CLQR optimum. Compilation (first run) is reported separately.

    python -m experiments.bench.clqr_backends [--out results/bench/clqr_backends.json]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from experiments._output import write_json
from experiments.bench._machine import machine
from jlmpc.examples import clqr_first_trajectory as first_trajectory
from jlmpc.examples import clqr_optimum, clqr_problem
from jlmpc.learning import learn

#: No figure of the authors' code here: their LinearLMPC main is timed side by side by
#: experiments/bench/reference.py (docs/BENCHMARKS.md, "Against the authors' code").
REFERENCE = {"authors_code": "experiments/bench/reference.py"}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", type=Path, default=Path("results/bench/clqr_backends.json"))
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--backends", nargs="+", default=["clarabel", "osqp"])
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    problem = clqr_problem()
    x0 = np.array([-15.0, 1.0])
    traj0 = first_trajectory(problem, x0, 10, 0.01, 1e-8)
    J_opt = clqr_optimum(problem, x0, 100)["dare_terminal"]
    out = {"machine": machine(), "reference": REFERENCE, "x0": x0.tolist(),
           "iterations": args.iterations, "backends": {}}
    for backend in args.backends:
        t0 = time.perf_counter()
        learn(problem, x0, traj0, 3, args.iterations, backend=backend)
        first = time.perf_counter() - t0
        walls, res = [], None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = learn(problem, x0, traj0, 3, args.iterations, backend=backend)
            walls.append(time.perf_counter() - t0)
        steps = np.concatenate([s.step_time for s in res.stats]) if res.stats else np.zeros(1)
        solves = np.concatenate([s.solve_time for s in res.stats]) if res.stats else np.zeros(1)
        iters = np.concatenate([s.iterations for s in res.stats]) if res.stats else np.zeros(1)
        J = res.iteration_cost
        wall = float(np.median(walls))
        out["backends"][backend] = {
            "ok": res.ok, "failure": res.failure,
            "first_run_s_incl_compilation": first,
            "learning_loop_s": wall,
            "per_iteration_s": wall / max(1, len(res.stats)),
            "closed_loop_steps": int(steps.size),
            "step_time_ms": {"median": 1e3 * float(np.median(steps)),
                             "p95": 1e3 * float(np.percentile(steps, 95))},
            "qp_solve_time_ms": {"median": 1e3 * float(np.median(solves)),
                                 "p95": 1e3 * float(np.percentile(solves, 95))},
            "solver_iterations": {"median": float(np.median(iters)), "max": int(iters.max())},
            "final_relative_gap": float((J[-1] - J_opt) / J_opt),
            "non_increasing": bool(np.all(np.diff(J) <= 1e-9 * J[:-1])),
            "max_increase": float(np.diff(J).max()) if J.size > 1 else 0.0,
        }
        b = out["backends"][backend]
        print(f"{backend:9s} loop {wall:.3f} s, "
              f"step median {b['step_time_ms']['median']:.2f} ms, QP median "
              f"{b['qp_solve_time_ms']['median']:.2f} ms, gap {b['final_relative_gap']:.2e}, "
              f"non-increasing {b['non_increasing']}, first run {first:.2f} s")
    write_json(args.out, out)
    print(f"written {args.out}")
    return out


if __name__ == "__main__":
    main()
