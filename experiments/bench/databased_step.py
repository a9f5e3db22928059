"""Benchmark: the data-based policy of Chapter 10 against the racing LMPC, in one run.

1. Racing (Table 10.3): a race on the dynamic bicycle plant (2 path-following laps, then
   `--laps` LMPC laps, recorded), then the states of its last LMPC lap are replayed through
   (a) the racing LMPC step (sys-ID, QP build and OSQP solve: `RacingLMPC.solve` on each
   recorded `StepData`) and (b) the local data-based step (10.11)-(10.12) on the latest M = 8
   laps before it (K^j(x) selection, DAQP on the dual LP, the input): the same states, in the
   same process. Ratio = LMPC step / data-based step (medians).
2. Double integrator (Section 10.4.1, one stored trajectory): the host policy per call (DAQP)
   against a direct Clarabel solve of the primal LP (10.8), and the batched policy
   (`data_policy_batch`, JAX interior point, one jitted call) and the same policy from the
   precomputed facets of the lifted data (`envelope_policy`), in evaluations per second at
   each `--batch` size, on the default JAX device (run it on a GPU machine for the GPU row).

    python -m experiments.bench.databased_step [--laps 8] [--passes 5] [--batch 1000 10000]
        [--no-racing] [--out results/bench/databased_step.json]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from experiments._args import positive_int
from experiments._output import write_json
from experiments.bench._machine import machine, timing_stats


def racing(laps: int, track_name: str, passes: int = 5) -> dict:
    import jax

    from experiments.bench.racing_step import record_steps
    from jlmpc.racing import DataBasedConfig, DataBasedRacer, RacingConfig, RacingLMPC
    from rollouts.envs import track as trk

    track = trk.get_track(track_name)
    cfg = RacingConfig(lateral_accel_max=0.9 * 0.8 * 9.81)
    dcfg = DataBasedConfig(penalty=(100.0,) * 6, max_residual=0.05)
    rec, res = record_steps(track, cfg, laps)
    j = len(res.lap_starts) - 2                           # the last LMPC lap
    if j < dcfg.laps:
        raise ValueError(f"--laps: the data-based policy needs {dcfg.laps} laps before the "
                         f"replayed one, got {j}")
    states = [d for d in rec if d.x[4] >= 0][-(res.lap_starts[j + 1] - res.lap_starts[j]):]
    ctrl = RacingLMPC(cfg, track)
    ctrl.solve(states[0])
    racer = DataBasedRacer(dcfg)
    racer.start_lap(res.states, res.inputs, res.lap_starts, j, float(track.length), 256)
    racer.step(states[0].x)
    t_lmpc, t_data, t_sel, t_lp, inside = [], [], [], [], 0
    for k in range(passes):          # the two controllers' passes alternate: the same minutes
        for d in states:
            t0 = time.perf_counter()
            ctrl.solve(d)
            t_lmpc.append(time.perf_counter() - t0)
        for d in states:
            t0 = time.perf_counter()
            s, a, b = racer.step(d.x)
            t_data.append(time.perf_counter() - t0)
            t_sel.append(a)
            t_lp.append(b)
            inside += int(k == 0 and float(s.residual) <= dcfg.max_residual)
    jax.block_until_ready(0)
    lm, db = timing_stats(t_lmpc), timing_stats(t_data)
    return {"track": track_name, "replayed_states": len(states), "lap": j, "passes": passes,
            "lmpc_step": lm, "data_based_step": db,
            "data_based_select": timing_stats(t_sel), "data_based_lp": timing_stats(t_lp),
            "states_within_max_residual": inside,
            "ratio_lmpc_over_data_median": lm["median_ms"] / db["median_ms"],
            "ratio_lmpc_over_data_mean": lm["mean_ms"] / db["mean_ms"],
            "thesis": {"lmpc_mean_ms": 29.5, "data_based_mean_ms": 1.3, "ratio": 29.5 / 1.3}}


def double_integrator(batches, repeats: int = 3, max_iter=None) -> dict:
    import jax
    import jax.numpy as jnp

    from experiments.ch10_double_integrator import random_states
    from jlmpc.databased import (
        HostDataPolicy,
        data_policy_batch,
        envelope,
        envelope_policy,
        policy_data,
    )
    from jlmpc.examples import DATABASED_START, clqr_trajectory, databased_problem
    from jlmpc.memory import add_iteration, empty_memory
    from jlmpc.qfunctions import barycentric_lp
    from jlmpc.solvers import IPMSettings, solve_qp

    prob = databased_problem()
    x, u, _ = clqr_trajectory(prob, DATABASED_START)
    data = policy_data(add_iteration(empty_memory(1, len(x), 2, 1), prob.cost, x, u))
    X = random_states(data, max(batches))
    host = HostDataPolicy(data)
    for v in X[:20]:
        host(v)
    t_host = []
    for v in X[:500]:
        t0 = time.perf_counter()
        host(v)
        t_host.append(time.perf_counter() - t0)
    t_cl = []
    for v in X[:100]:
        qp = [np.asarray(a) for a in barycentric_lp(jnp.asarray(data.x), jnp.asarray(data.cost),
                                                    jnp.asarray(data.mask), jnp.asarray(v))]
        t0 = time.perf_counter()
        solve_qp(*qp, backend="clarabel", check=False)
        t_cl.append(time.perf_counter() - t0)
    out = {"samples": int(np.asarray(data.mask).sum()), "host_daqp": timing_stats(t_host),
           "clarabel_primal": timing_stats(t_cl), "batched": {},
           "device": jax.devices()[0].device_kind, "dtype": str(jnp.zeros(()).dtype)}
    settings = None if max_iter is None else IPMSettings(max_iter=max_iter)
    f = jax.jit(lambda Z: data_policy_batch(data, Z, settings=settings))
    ref = np.array([host(v).value for v in X[:200]])     # the host policy (DAQP), for accuracy
    for B in batches:
        Z = jnp.asarray(X[:B])
        t0 = time.perf_counter()
        s = jax.block_until_ready(f(Z))
        first = time.perf_counter() - t0
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            s = jax.block_until_ready(f(Z))
            best = min(best, time.perf_counter() - t0)
        status = np.asarray(s.status)
        ok = int(np.isin(status, (0, 1)).sum())
        k = min(B, 200)
        err = float(np.nanmax(np.abs(np.asarray(s.value)[:k] - ref[:k])))
        out["batched"][str(B)] = {"seconds": best, "first_call_s": first,
                                  "evaluations_per_s": B / best, "usable": ok,
                                  "statuses": {int(c): int(n) for c, n in
                                               zip(*np.unique(status, return_counts=True))},
                                  "max_value_diff_vs_host_first_200": err}
        print(f"batched B={B}: {B / best:.3g} evaluations/s ({ok}/{B} usable, statuses "
              f"{out['batched'][str(B)]['statuses']}, |value - host| <= {err:.2g})", flush=True)
    # the same policy from the precomputed facets of the lifted data (fixed data)
    t0 = time.perf_counter()
    env = envelope(data)
    out["envelope_build_s"] = time.perf_counter() - t0
    out["envelope_facets"] = int(np.shape(env.G)[0])
    out["envelope"] = {}
    g = jax.jit(lambda Z: envelope_policy(env, Z))
    for B in batches:
        Z = jnp.asarray(X[:B])
        s = jax.block_until_ready(g(Z))
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            s = jax.block_until_ready(g(Z))
            best = min(best, time.perf_counter() - t0)
        k = min(B, 200)
        err = float(np.max(np.abs(np.asarray(s.value)[:k] - ref[:k])))
        ok = int(np.sum(np.asarray(s.status) == 0))
        out["envelope"][str(B)] = {"seconds": best, "evaluations_per_s": B / best,
                                   "usable": ok, "max_value_diff_vs_host_first_200": err}
        print(f"envelope B={B}: {B / best:.3g} evaluations/s ({ok}/{B} inside CS, |value - "
              f"host| <= {err:.2g})", flush=True)
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", type=Path, default=Path("results/bench/databased_step.json"))
    p.add_argument("--laps", type=int, default=8, help="LMPC laps recorded (>= 7)")
    p.add_argument("--track", default="oval", choices=("oval", "l_shape"))
    p.add_argument("--batch", type=int, nargs="+", default=[1000, 10000])
    p.add_argument("--passes", type=positive_int, default=5,
                   help="replays of the racing lap through each controller (alternating); "
                        "the step times are over all of them")
    p.add_argument("--no-racing", action="store_true", help="the double integrator only "
                   "(e.g. on a GPU machine without the racing stack)")
    p.add_argument("--float32", action="store_true")
    p.add_argument("--max-iter", type=int, default=None,
                   help="the batched interior point's iteration cap (default: IPMSettings')")
    p.add_argument("--host-loop", action="store_true",
                   help="pinned to one CPU, as `jlmpc run ch10-racing-*` runs (a host loop: "
                        "experiments/_dispatch.py); the racing LMPC step gains more from it "
                        "than the data-based step")
    args = p.parse_args(argv)
    import jax

    from experiments import _dispatch

    _dispatch.configure(host_loop=args.host_loop)   # CPU calls inline, as in `jlmpc run`
    jax.config.update("jax_enable_x64", not args.float32)
    out = {"machine": machine(), "command": "python -m experiments.bench.databased_step " +
           " ".join(argv or [])}
    out["double_integrator"] = double_integrator(args.batch, max_iter=args.max_iter)
    out["double_integrator"]["max_iter"] = args.max_iter
    print("double integrator:", {k: v for k, v in out["double_integrator"].items()
                                 if k != "batched"}, flush=True)
    write_json(args.out, out)
    if not args.no_racing:
        out["racing"] = racing(args.laps, args.track, args.passes)
        r = out["racing"]
        print(f"racing: LMPC step median {r['lmpc_step']['median_ms']:.3f} ms, data-based "
              f"{r['data_based_step']['median_ms']:.3f} ms: ratio "
              f"{r['ratio_lmpc_over_data_median']:.1f}x (thesis 22.7x on means)", flush=True)
        write_json(args.out, out)
    return out


if __name__ == "__main__":
    main()
