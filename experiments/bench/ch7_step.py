"""Chapter 7 timings: Algorithm 1's step (N + 1 = 4 LPs of (7.23) in one batched jax-ipm call vs
one by one with Clarabel), the safe policy (7.21) batched over many states, and the Q-function
rebuild of one iteration ((7.15), one batched call per level vs one Clarabel LP per state).

    PYTHONPATH=. python experiments/bench/ch7_step.py [--states 100000] [--repeats 5]
        [--out results/bench/ch7_step.json]

The sets are CS^1 (iteration 0's tube MPC from [5.656, 0]) and CS^2 (one LMPC iteration).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments._output import write_json
from experiments.bench._machine import machine, timing_stats


def _time(f, repeats):
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        out.append(time.perf_counter() - t0)
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--states", type=int, default=100000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--lp-states", type=int, default=2000,
                   help="states of the batched-LP safe policy (its normal matrices take "
                        "columns^2 x 8 bytes per state: 1e5 states of 256 columns need 52 GB)")
    p.add_argument("--out", type=Path, default=Path("results/bench/ch7_step.json"))
    args = p.parse_args(argv)
    from experiments import _dispatch

    _dispatch.configure()   # CPU calls inline, as in `jlmpc run` (experiments/_dispatch.py)
    jax.config.update("jax_enable_x64", True)
    from jlmpc.policy_robust.iteration import first_iterations
    from jlmpc.policy_robust.lmpc import (
        algorithm1_one_by_one,
        solve_algorithm1,
    )
    from jlmpc.policy_robust.problem import section_7_5
    from jlmpc.policy_robust.qfunction import (
        cost_to_go,
        cost_to_go_one_by_one,
        safe_policy,
        safe_policy_envelope,
        safe_policy_facets,
    )
    from jlmpc.policy_robust.vertex_set import padded

    prob = section_7_5()
    x0 = np.array([5.656, 0.0])
    _, cs1, cs2, alg, loop = first_iterations(prob, x0)
    rng = np.random.default_rng(0)
    xs = rng.dirichlet(np.full(cs1.size, 0.2), size=20) @ np.asarray(cs1.X)

    solve_algorithm1(alg, xs[0], fallback=False)                       # compile
    batched = _time(lambda: [solve_algorithm1(alg, x, fallback=False) for x in xs], 1)[0] / 20
    serial = _time(lambda: [algorithm1_one_by_one(alg, x) for x in xs], 1)[0] / 20
    daqp = _time(lambda: [solve_algorithm1(alg, x, fallback=False, backend="daqp")
                          for x in xs], 1)[0] / 20
    out = {"machine": machine(), "lp_shape": list(alg.A.shape),
           "algorithm1_step_s": {"batched_jax_ipm": batched, "host_daqp": daqp,
                                 "clarabel_one_by_one": serial, "thesis": 4.6}}

    pc = padded(cs2)
    S = rng.dirichlet(np.full(cs2.size, 0.3), size=args.states) @ np.asarray(cs2.X)
    Sj = jnp.asarray(S)
    Sl = Sj[:args.lp_states]
    jax.block_until_ready(safe_policy(pc, Sl))
    ts = _time(lambda: jax.block_until_ready(safe_policy(pc, Sl)), args.repeats)
    _, q_lp, st = (np.asarray(v) for v in safe_policy(pc, Sl))
    out["safe_policy"] = {"states": int(Sl.shape[0]), "columns": cs2.size, "padded": pc.size,
                          "per_state_s": timing_stats(np.array(ts) / int(Sl.shape[0])),
                          "solved": int(np.sum(st == 0)), "thesis_s": 5e-3}
    t0 = time.perf_counter()
    env = safe_policy_facets(cs2)
    build = time.perf_counter() - t0
    f = jax.jit(lambda Z: safe_policy_envelope(env, Z))
    jax.block_until_ready(f(Sj))
    te = _time(lambda: jax.block_until_ready(f(Sj)), args.repeats)
    ue, qe, se = (np.asarray(v) for v in f(Sj))
    ok = st == 0
    out["safe_policy_envelope"] = {
        "states": args.states, "facets": int(len(env.g)), "build_s": build,
        "per_state_s": timing_stats(np.array(te) / args.states),
        "solved": int(np.sum(se == 0)),
        "max_abs_q_diff_vs_lp": float(np.max(np.abs(qe[:ok.size][ok] - q_lp[ok])))
        if ok.any() else None,
        "device": jax.devices()[0].device_kind}

    trees = loop.trees
    cost_to_go(prob, trees, cs1)                                        # compile
    tb = _time(lambda: cost_to_go(prob, trees, cs1), args.repeats)
    t1 = _time(lambda: cost_to_go_one_by_one(prob, trees, cs1), 1)
    nlp = sum(int(np.prod(s.shape[:2])) for s in trees.states)
    out["q_rebuild"] = {"lps": nlp, "batched_s": timing_stats(tb), "clarabel_one_by_one_s": t1[0]}
    write_json(args.out, out)
    print(out)
    return out


if __name__ == "__main__":
    main()
