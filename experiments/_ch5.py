"""Shared pieces of the Chapter 5 experiments: run a grid of time-varying LMPC policies and
summarise them (their figures: `experiments._ch5_figures`)."""

from __future__ import annotations

import time

import numpy as np

from experiments import _progress
from experiments._compare import Equal, row
from jlmpc.timevarying import TVLMPC, learn_tv


def _learn(policy, first_x, first_u, iterations, log, args, start, save):
    """`learn_tv` with a line per iteration and a bar; (result, seconds of this call)."""
    P, i = policy.P, policy.num_iterations
    done = 0 if start is None else len(start.steps) - 1
    with _progress.bar(args, iterations, f"P={P} i={i}", initial=done) as bar:
        def cb(j, r):
            ms = 1e3 * np.median(r.step_time) if len(r.step_time) else float("nan")
            log(f"  P={P} i={i} iteration {j}: T = {r.steps} ({'ok' if r.ok else r.message}); "
                f"median {ms:.1f} ms/step")
            bar.update()

        t0 = time.perf_counter()
        res = learn_tv(policy, first_x, first_u, iterations, callback=cb, start=start,
                       checkpoint=save)
        return res, time.perf_counter() - t0


def run_configs(problem, first_x, first_u, configs, N, relaxed, iterations, log=_progress.log,
                progress=0.0, ckpt=None, args=None):
    """configs: [(P, i)]. Returns one dict per configuration (plain values). `progress`:
    `TVLMPC(progress=...)`, the MI LMPC's tie-breaker (default 0: none). ckpt: an
    `experiments._checkpoint.Checkpoint` (one stage per configuration); args: for the bars."""
    runs = []
    for P, i in configs:
        policy = TVLMPC(problem, N=N, P=P, num_iterations=i, relaxed=relaxed,
                        progress=progress)

        def learn(start, save, policy=policy):
            return _learn(policy, first_x, first_u, iterations, log, args, start, save)

        res, wall = ckpt.stage(f"P{P}_i{i}", learn) if ckpt is not None else learn(None, None)
        its = res.iterations
        runs.append({
            "P": P, "i": i, "steps": res.steps, "monotone": res.monotone,
            "failures": res.failures, "wall_s": wall,
            "converged_steps": res.steps[-1],
            "first_iteration_at_final": next(k for k, s in enumerate(res.steps)
                                             if s == res.steps[-1]),
            "median_step_ms": [1e3 * float(np.median(r.step_time)) if len(r.step_time) else None
                               for r in its],
            "mean_step_ms": [1e3 * float(np.mean(r.step_time)) if len(r.step_time) else None
                             for r in its],
            "max_step_ms": [1e3 * float(np.max(r.step_time)) if len(r.step_time) else None
                            for r in its],
            "problems_per_step": [float(np.mean(r.problems)) if len(r.problems) else None
                                  for r in its],
            "candidates_per_step": [float(np.mean(r.candidates))
                                    if r.candidates is not None and len(r.candidates) else None
                                    for r in its],
            "x_final": its[-1].x if its else first_x, "u_final": its[-1].u if its else first_u,
            "iterations_x": [r.x for r in its], "iterations_u": [r.u for r in its],
        })
    return runs


def summary(runs):
    """The JSON-friendly part of run_configs' output."""
    keep = ("P", "i", "steps", "monotone", "failures", "wall_s", "converged_steps",
            "first_iteration_at_final", "median_step_ms", "mean_step_ms", "max_step_ms",
            "problems_per_step", "candidates_per_step", "x_final", "u_final")
    return [{k: r[k] for k in keep} for r in runs]


def common_rows(runs, thesis_steps, figure):
    rows = []
    for r in runs:
        rows.append(row(f"converged T^j, P={r['P']} i={r['i']} (steps)", r["converged_steps"],
                        thesis_steps, Equal(), f"T^j per iteration {r['steps']}; {figure}"))
    bad = [f"P={r['P']} i={r['i']}: {f}" for r in runs for f in r["failures"]]
    rows.append(row("iteration costs non-increasing (Theorems 11-13)",
                    all(r["monotone"] for r in runs) and not bad, True, Equal(),
                    "FAILURE: " + "; ".join(bad) if bad else "every run, every iteration"))
    return rows
