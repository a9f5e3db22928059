"""Benchmark: one closed-loop step of the local LMPC (4.21) on the minimum-time Dubins car
(ch4-dubins), against CasADi/IPOPT solving the same FTOCPs in the same process.

The learning loop runs `--iterations` iterations (the authors' script runs 6) and records, at
every step, the state, the warm start and the terminal candidates. Reported, medians in ms:

* ours: the whole `LocalLMPC.step` (candidate search, batched SQP, argmin), warm (a first
  run compiles);
* per FTOCP: our SQP on one terminal-point FTOCP vs IPOPT on the same problem, same warm
  start (IPOPT through CasADi, set up once, parameters changed per solve);
* IPOPT per step, "same search": IPOPT on the candidates our search solved at that step;
* IPOPT per step, "all candidates": IPOPT on every candidate (the authors' code solves up to
  20 NLPs per step, skipping those that cannot lower the cost).

    python -m experiments.bench.dubins_step [--iterations 6] [--sample 40]
        [--out results/bench/dubins_step.json]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from experiments._output import write_json
from experiments.bench._machine import machine, timing_stats

#: The authors' CasADi/IPOPT main is timed side by side by experiments/bench/reference.py
#: (docs/BENCHMARKS.md); this bench compares with IPOPT in the same process only.
REFERENCE = {"authors_code": "experiments/bench/reference.py"}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", type=Path, default=Path("results/bench/dubins_step.json"))
    p.add_argument("--iterations", type=int, default=6)
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[4, 1, 0],
                   help="candidate batch sizes to time (0: all candidates in one batch)")
    p.add_argument("--backend", default="clarabel", choices=["clarabel", "osqp"])
    p.add_argument("--sample", type=int, default=40,
                   help="recorded steps replayed with IPOPT (evenly spaced)")
    args = p.parse_args(argv)
    from experiments import _dispatch

    _dispatch.configure(host_loop=True)   # as `jlmpc run` runs a host loop (_dispatch.py)
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jlmpc.examples import dubins_first_trajectory as first_trajectory
    from jlmpc.examples import dubins_task
    from jlmpc.memory import add_iteration, empty_memory
    from jlmpc.nlp import Guess, NLPStatus, SQPSettings, solve_ocp_batch
    from jlmpc.nlp.reference import IpoptDubins
    from jlmpc.policies.local_lmpc import LocalLMPC, run_local_iteration

    task = dubins_task()
    x0, u0 = first_trajectory(39)
    settings = SQPSettings(max_iter=30, backend=args.backend, second_order_correction=True)
    N = 6

    def learn(batch, record=None):
        mem = add_iteration(empty_memory(args.iterations + 1, 60, 3, 2), task.cost, x0, u0)
        pol = LocalLMPC(task, N, 10, 2, settings=settings, batch_size=batch)
        if record is not None:
            plain = pol

            class Recording(LocalLMPC):      # the same controller, recording its steps
                def step(self, state, x):
                    rec = {"x": np.asarray(x, float), "guess": state.guess,
                           "cands": plain.candidates(state)}
                    u, state, info = plain.step(state, x)
                    rec["solved"] = info.solved
                    record.append(rec)
                    return u, state, info

            pol = Recording(task, N, 10, 2, settings=settings, batch_size=batch)
        times, durations = [], [len(u0)]
        t0 = time.perf_counter()
        for _ in range(args.iterations):
            it = run_local_iteration(pol, mem, np.zeros(3), 200)
            if it.failure:
                raise RuntimeError(it.failure)
            mem = add_iteration(mem, task.cost, it.x, it.u)
            times += list(it.step_time)
            durations.append(len(it.u))
        return times, durations, time.perf_counter() - t0, pol

    ours = {}
    record = []
    for bs in args.batch_sizes:
        batch = None if bs == 0 else bs
        learn(batch)                                   # compile
        times, durations, total, pol = learn(batch, record if bs == args.batch_sizes[0]
                                             else None)
        ours[f"batch_{bs}"] = {"step": timing_stats(times), "durations": durations,
                               "learning_s": total}

    # replay a sample of the recorded steps: our SQP vs IPOPT per FTOCP
    ip = IpoptDubins(N, mode="terminal_point")
    obs = np.asarray([27.0, -1.0, 8.0, 6.0])
    idx = np.unique(np.linspace(0, len(record) - 1, min(args.sample, len(record))).astype(int))
    sqp_t, ipopt_t, agree, ipopt_same, ipopt_all = [], [], [], [], []
    for i in idx:
        rec = record[i]
        g = rec["guess"]
        t_same = t_all = 0.0
        for k, c in enumerate(rec["cands"]):
            if c.arrival:           # IPOPT reference covers terminal points; arrival a < N
                continue            # problems are the same NLP with more fixed states
            b = pol._bounds([c])
            t = time.perf_counter()
            r = solve_ocp_batch(pol.ocp, jnp.asarray(rec["x"]), None, b,
                                Guess(g.x, g.u, g.w), settings, batch_size=1,
                                params_batched=False)
            sqp_t.append(time.perf_counter() - t)
            _, _, _, ok, dt = ip.solve(rec["x"], {"goal": c.point, "obstacle": obs},
                                       g.x, g.u)
            ipopt_t.append(dt)
            agree.append(bool(r.status[0] == int(NLPStatus.CONVERGED)) == ok)
            t_all += dt
            if k < rec["solved"]:
                t_same += dt
        ipopt_same.append(t_same)
        ipopt_all.append(t_all)

    main_key = f"batch_{args.batch_sizes[0]}"
    med = ours[main_key]["step"]["median_ms"] / 1e3
    result = {
        "benchmark": "dubins_step",
        "machine": machine(),
        "config": {**{k: (str(v) if isinstance(v, Path) else v)
                      for k, v in vars(args).items()}, "N": N, "K": 10, "num_iterations": 2},
        "reference": REFERENCE,
        "ours": ours,
        "per_ftocp": {"sqp": timing_stats(sqp_t), "ipopt": timing_stats(ipopt_t),
                      "feasibility_verdicts_agree": float(np.mean(agree)) if agree else None,
                      "n": len(sqp_t)},
        "ipopt_per_step_same_search": timing_stats(ipopt_same),
        "ipopt_per_step_all_candidates": timing_stats(ipopt_all),
        "speedup_vs_ipopt_all_candidates_same_process":
            float(np.median(ipopt_all)) / med if ipopt_all else None,
    }
    write_json(args.out, result)
    print(f"ours ({main_key}): {med * 1e3:.1f} ms/step median; IPOPT same process: "
          f"{np.median(ipopt_all) * 1e3:.1f} ms/step (all candidates), "
          f"{np.median(ipopt_same) * 1e3:.1f} ms/step (our search); per FTOCP SQP "
          f"{np.median(sqp_t) * 1e3:.2f} ms vs IPOPT {np.median(ipopt_t) * 1e3:.2f} ms; "
          f"verdicts agree {np.mean(agree):.2%}; -> {args.out}")
    return result


if __name__ == "__main__":
    main()
