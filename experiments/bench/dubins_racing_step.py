"""Benchmark: time per closed-loop step of the Chapter 5 Dubins racing example (5.26)-(5.27)
with the relaxed time-varying LMPC, N = 4, 10 iterations from the 100-step first
trajectory (the authors' CasADi/IPOPT code is not run here: docs/BENCHMARKS.md). Each
step here is one vmapped batch of N arrival problems (box-constrained LM, jitted) plus,
when no arrival is feasible, the hull SQP on the host (Clarabel QPs). Compilation is
excluded by a warm-up iteration.

    python -m experiments.bench.dubins_racing_step [--configs 15:1 25:3 50:4 200:10]
        [--iterations 10] [--out results/bench/dubins_racing_step.json]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from experiments._output import write_json
from experiments.bench._machine import machine, timing_stats

#: No figure of the authors' DubinsRacing main here: a number from another day is not a
#: side-by-side ratio (docs/BENCHMARKS.md); experiments/bench/reference.py runs their code.
REFERENCE = {"authors_code": "not run by this bench"}



def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", type=Path, default=Path("results/bench/dubins_racing_step.json"))
    p.add_argument("--configs", nargs="+", default=["15:1", "25:3", "50:4", "200:10"])
    p.add_argument("--iterations", type=int, default=10)
    args = p.parse_args(argv)
    from experiments import _dispatch

    _dispatch.configure(host_loop=True)   # as `jlmpc run` runs a host loop (_dispatch.py)
    jax.config.update("jax_enable_x64", True)
    from jlmpc.examples import dubins_racing, racing_first_trajectory
    from jlmpc.timevarying import TVLMPC, learn_tv

    problem = dubins_racing()
    x0, u0 = racing_first_trajectory(problem)
    out = {"machine": machine(), "reference": REFERENCE, "iterations": args.iterations,
           "configs": {}}
    for spec in args.configs:
        P, i = (int(s) for s in spec.split(":"))
        policy = TVLMPC(problem, N=4, P=P, num_iterations=i, relaxed=True)
        learn_tv(policy, x0, u0, 1)                         # warm-up: compile
        t0 = time.perf_counter()
        res = learn_tv(policy, x0, u0, args.iterations)
        wall = time.perf_counter() - t0
        times = np.concatenate([r.step_time for r in res.iterations])
        kinds = [k for r in res.iterations for k in r.kinds]
        entry = {"P": P, "i": i, "run_s": wall, "steps_total": int(times.size),
                 "per_step": timing_stats(times), "T": res.steps, "monotone": res.monotone,
                 "failures": res.failures,
                 "hull_steps": kinds.count("hull"), "arrival_steps": kinds.count("arrival")}
        out["configs"][spec] = entry
        print(f"P={P} i={i}: run {wall:.2f} s ({times.size} steps), median "
              f"{entry['per_step']['median_ms']:.1f} ms/step, T {res.steps}")
    write_json(args.out, out)
    return out


if __name__ == "__main__":
    main()
