"""Benchmark: one control step of the racing LMPC (Chapter 9), split into sys-ID (9.13)-(9.14)
with the ATV linearisation (9.15)-(9.17), QP build (safe set (9.5)-(9.7) + QP numbers) and QP
solve, per backend. The steps are those of a real closed loop: a short race on the dynamic
bicycle plant records every step's inputs, which are then replayed in order (warm starts as
in the loop). Medians and 95th percentiles in ms.

    python -m experiments.bench.racing_step [--track oval] [--laps 4]
        [--backends osqp clarabel jax] [--out results/bench/racing_step.json]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from experiments._output import write_json
from experiments.bench._machine import machine, timing_stats

#: The thesis' figure; the authors' RacingLMPC is run beside this bench by
#: experiments/bench/reference.py --racing (docs/BENCHMARKS.md), not here.
REFERENCE = {"thesis_qp_ms": "< 10 (average, Fig. 9.6)", "target_ms_per_step": 5.0}


def record_steps(track, cfg, laps: int):
    """Races the bicycle plant with the racing LMPC for `laps` LMPC laps and records every
    step's `StepData`: (the recorded steps, the RaceResult), for replaying the same QPs."""
    import jax.numpy as jnp

    from jlmpc.racing import RacingLMPC, race
    from rollouts.envs import bicycle as bic

    bp = bic.BicycleParams()
    f = jax.jit(lambda x, u: bic.step(bp, track, x, u))
    rec = []
    ctrl = RacingLMPC(cfg, track)
    plain = ctrl.solve

    def recording(d):
        rec.append(d)
        return plain(d)

    ctrl.solve = recording
    res = race(lambda x, u: np.asarray(f(jnp.asarray(x), jnp.asarray(u))), track, cfg,
               n_lmpc_laps=laps, controller=ctrl)
    return rec, res


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", type=Path, default=Path("results/bench/racing_step.json"))
    p.add_argument("--track", default="oval", choices=("oval", "l_shape"))
    p.add_argument("--laps", type=int, default=4, help="LMPC laps recorded")
    p.add_argument("--backends", nargs="+", default=["osqp", "clarabel", "jax"])
    p.add_argument("--ay-margin", type=float, default=0.9,
                   help="soft lateral-acceleration limit as a fraction of mu g (as the "
                        "ch9-racing experiments; 0 turns it off)")
    p.add_argument("--mu", type=float, default=0.8)
    args = p.parse_args(argv)
    from experiments import _dispatch

    _dispatch.configure(host_loop=True)   # as `jlmpc run` runs a host loop (_dispatch.py)
    jax.config.update("jax_enable_x64", True)

    from jlmpc.racing import RacingConfig, RacingLMPC
    from jlmpc.racing.atv import atv_model
    from jlmpc.racing.sysid import velocity_models
    from jlmpc.solvers import usable
    from rollouts.envs import track as trk

    track = trk.get_track(args.track)
    cfg = RacingConfig(lateral_accel_max=args.ay_margin * args.mu * 9.81)
    rec, res = record_steps(track, cfg, args.laps)
    out = {"machine": machine(), "reference": REFERENCE, "track": args.track,
           "steps": len(rec), "lap_times": res.lap_times, "config": vars(cfg), "backends": {}}

    def sysid(d):
        vm = velocity_models(d.x_lin, d.sid_x, d.sid_u, d.sid_xn, d.sid_mask,
                             cfg.num_neighbours, cfg.bandwidth, cfg.sysid_weight, cfg.ridge)
        kappa = trk.curvature(track, d.x_lin[:, 4] + 0.5 * cfg.dt * d.x_lin[:, 0])
        return atv_model(d.x_lin, kappa, vm, cfg.dt)

    sysid_j = jax.jit(sysid)
    jax.block_until_ready(sysid_j(rec[0]))
    t_sysid = []
    for d in rec:
        t0 = time.perf_counter()
        jax.block_until_ready(sysid_j(d))
        t_sysid.append(time.perf_counter() - t0)
    out["sysid"] = timing_stats(t_sysid)
    for backend in args.backends:
        t_build, t_solve, status, iters = [], [], [], []
        if backend == "jax":
            c = RacingLMPC(cfg, track, backend="jax")
            t0 = time.perf_counter()
            c.solve(rec[0])
            first = time.perf_counter() - t0
            for d in rec:
                sol, _ = c.solve(d)
                t_solve.append(sol.time_solve)
                status.append(sol.status)
                iters.append(sol.iterations)
            entry = {"build_and_solve": timing_stats(t_solve), "compile_s": first,
                     "note": "build + ADMM fused in one jit: no split"}
        else:   # the host solvers through the solver layer (OSQP alone: no fallback)
            c = RacingLMPC(cfg, track, backend=backend, clarabel_fallback=False)
            c.solve(rec[0])
            for d in rec:
                sol, _ = c.solve(d)
                t_build.append(sol.time_build)
                t_solve.append(sol.time_solve)
                status.append(sol.status)
                iters.append(sol.iterations)
            tb_ = np.asarray(t_build)
            entry = {"sysid_plus_build": timing_stats(tb_),
                     "qp_build_only_estimate": timing_stats(np.maximum(
                         tb_ - np.median(t_sysid), 0.0)),
                     "solve": timing_stats(t_solve),
                     "total": timing_stats(tb_ + np.asarray(t_solve))}
            if backend == "clarabel":
                entry["note"] = "Clarabel set up anew each step (its matrices change)"
        entry["iterations_median"] = float(np.median(iters))
        entry["iterations_p95"] = float(np.percentile(iters, 95))
        entry["not_solved"] = int(sum(not usable(s) for s in status))
        out["backends"][backend] = entry
        print(backend, {k: v for k, v in entry.items()}, flush=True)
    print("sysid", out["sysid"])
    write_json(args.out, out)
    return out


if __name__ == "__main__":
    main()
