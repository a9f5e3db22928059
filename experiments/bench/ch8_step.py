"""Benchmark: one step of the tube LMPC (8.15) (Algorithm 2), host against batched, in one
process on the same QP (Section 8.4's double integrator, N = 3, the safe set after
`--iterations` learning iterations).

* host: `HostTube.solve` (Clarabel, set up once, the bounds from (x_t, xbar_{t-1},
  ubar_{t-1|t-1}) each call), one state after another: seconds per step;
* batched: `batched_tube_loop`'s step, one `solve_batch` of the JAX interior point over B
  states (facet-form terminal), jitted: seconds per call and steps per second, at each
  `--batch` size, on the default JAX device.

The states are those of B disturbed closed loops at their time step `--t` (from a first
batched run). Ratio = host seconds per step / batched seconds per step.

    python -m experiments.bench.ch8_step [--batch 100 1000] [--iterations 5]
        [--out results/bench/ch8_step.json]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from experiments._output import write_json
from experiments.bench._machine import machine, timing_stats


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", type=Path, default=Path("results/bench/ch8_step.json"))
    p.add_argument("--batch", type=int, nargs="+", default=[100, 1000])
    p.add_argument("--iterations", type=int, default=5)
    p.add_argument("--t", type=int, default=5, help="time step whose states are replayed")
    p.add_argument("--host-states", type=int, default=200)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)

    import jax

    from experiments import _dispatch

    _dispatch.configure()   # CPU calls inline, as in `jlmpc run` (experiments/_dispatch.py)
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from experiments.ch8_tube import X0_DEFAULT, problem_and_sets
    from jlmpc.solvers import IPM, IPMSettings, init, solve_batch
    from jlmpc.tube import (
        HostTube,
        TubeLMPC,
        batched_tube_loop,
        first_nominal_trajectory,
        learn_tube,
        nominal_terminal,
        tube_bounds,
    )
    from rollouts.disturbances import box_uniform

    problem, sets = problem_and_sets()
    x0 = np.asarray(X0_DEFAULT)
    first = first_nominal_trajectory(problem, sets, x0)
    key = jax.random.PRNGKey(0)
    dist = np.asarray(box_uniform(key, -0.1 * np.ones(2), 0.1 * np.ones(2),
                                  (args.iterations, 60)))
    res = learn_tube(problem, sets, x0, first, 3, args.iterations, dist)
    lmpc = TubeLMPC(problem.system, problem.cost, sets, 3)
    term = nominal_terminal(res.memory, problem.goal, facets=True)
    out = {"machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M:%S"),
           "command": "python -m experiments.bench.ch8_step " + " ".join(argv or []),
           "iterations": args.iterations, "t": args.t}
    Bmax = max(args.batch + [args.host_states])
    W = np.asarray(box_uniform(jax.random.PRNGKey(1), -0.1 * np.ones(2), 0.1 * np.ones(2),
                               (Bmax, args.t + 1)))
    loops = batched_tube_loop(lmpc, term)(np.tile(x0, (Bmax, 1)), W)
    X = np.asarray(loops.x[:, args.t])
    XP = np.asarray(loops.xbar[:, args.t - 1])
    UP = np.asarray(loops.ubar[:, args.t - 1])     # ubar_{t-1|t-1} differs from ubar_{t-1}
    # (8.18) in general; any feasible pair serves for timing: use the stored one
    host = HostTube(lmpc, term)
    t_host = []
    for b in range(args.host_states):
        t0 = time.perf_counter()
        host.solve(X[b], XP[b], UP[b], first=False)
        t_host.append(time.perf_counter() - t0)
    out["host_clarabel_step"] = timing_stats(t_host)
    qp, lay, tb = lmpc.qp(term)
    state = init(IPM(IPMSettings()), jnp.asarray(qp.P), jnp.asarray(qp.A))
    tbj = type(tb)(*(jnp.asarray(a) for a in tb))
    q = jnp.asarray(qp.q)

    @jax.jit
    def step(x, xp, up):
        L, U = jax.vmap(lambda a, b, c: tube_bounds(tbj, a, b, c, False))(x, xp, up)
        r = solve_batch(state, q, L, U)
        return lay.states(r.x)[:, 0], lay.inputs(r.x)[:, 0], r.status

    out["batched_ipm_step"] = {}
    host_med = out["host_clarabel_step"]["median_ms"] / 1e3
    for B in args.batch:
        a = (jnp.asarray(X[:B]), jnp.asarray(XP[:B]), jnp.asarray(UP[:B]))
        jax.block_until_ready(step(*a))
        ts = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(step(*a))
            ts.append(time.perf_counter() - t0)
        med = float(np.median(ts))
        st = np.asarray(step(*a)[2])
        out["batched_ipm_step"][str(B)] = {
            "call": timing_stats(ts), "per_step_us": med / B * 1e6,
            "steps_per_s": B / med, "ratio_host_over_batched": host_med / (med / B),
            "solved": int((st == 0).sum())}
        print(f"B = {B}: {med * 1e3:.1f} ms per call, {med / B * 1e6:.1f} us per step; host "
              f"{host_med * 1e6:.1f} us per step; ratio {host_med / (med / B):.2f}")
    write_json(args.out, out)
    return out


if __name__ == "__main__":
    main()
