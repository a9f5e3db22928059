"""The JAX interior point's normal-matrix forms on the Chapter 6 robust LP, in one process:
the dense `A'(d * A)` (a state set up from JAX arrays), the pair form (a state from host
matrices: `ipm.normal_pairs`), the pair form with compaction (`IPMSettings(compact=True)`)
and with the inverted Cholesky factor (`IPMSettings(inverse_factor=True)`),
each on the same batch of initial states around the LP's explored x0; compile time, warm
time (best of --repeats), iterations and whether statuses, iterations and values agree.

    python -m experiments.bench.ipm_forms --data .gpu-data/ch6_lifted.npz --iteration 10 \
        --batch-sizes 64 --out results/bench/ipm_forms.json

The LP is that of `ch6_iteration.py` (iteration 10's data: 3,233 x 82), its rows padded with
free rows as the batched closed loops pad them (`padded_rows`).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from experiments import _robust  # noqa: E402
from experiments._output import write_json  # noqa: E402
from experiments.bench._machine import machine  # noqa: E402
from experiments.bench.ch6_iteration import add_lp_arguments, load_lifted  # noqa: E402
from jlmpc.ftocp import set_initial_state  # noqa: E402
from jlmpc.robust.batched_loops import LOOP_IPM, padded_rows  # noqa: E402
from jlmpc.robust.iteration import reduced_terminal  # noqa: E402
from jlmpc.solvers import INF, IPM, init, solve_batch  # noqa: E402
from jlmpc.solvers._solver.ipm import normal_pairs  # noqa: E402


def padded_lp(args):
    """The Chapter 6 LP of `args` (`add_lp_arguments`) as the batched closed loops pad it:
    (P, q, A [m, n], Ap [padded_rows(m), n], l, u padded, the explored x0)."""
    prob = _robust.problem(args)
    box = ([-_robust.W_BOUND] * 2, [_robust.W_BOUND] * 2)
    terminal, _ = reduced_terminal(load_lifted(args, prob, box), args.envelope_rtol)
    lp = prob.ctrl.lp(terminal)
    x0, _ = prob.ctrl.explore(lp, [-1.0, 0.0], 1e-6)
    P, q, A, l, u = (np.asarray(a, dtype=float) for a in lp)
    extra = padded_rows(A.shape[0]) - A.shape[0]
    Ap = np.vstack([A, np.zeros((extra, A.shape[1]))])
    lp_ = np.concatenate([l, np.full(extra, -INF)])
    up_ = np.concatenate([u, np.full(extra, INF)])
    return P, q, A, Ap, lp_, up_, x0


def lp_bench_arguments(argv, doc: str, name: str, repeats: int):
    """The command line of a benchmark on the padded Chapter 6 LP (`add_lp_arguments`,
    --batch-sizes, --repeats, --out results/bench/NAME.json): (args, `padded_lp(args)`)."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    add_lp_arguments(p, iteration=10)
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[64])
    p.add_argument("--repeats", type=int, default=repeats)
    p.add_argument("--variants", nargs="*", default=[],
                   help="(ipm_profile) the IPMSettings variants to run (default: all)")
    p.add_argument("--out", type=Path, default=Path(f"results/bench/{name}.json"))
    args = p.parse_args(argv)
    return args, padded_lp(args)


def main(argv=None):
    args, (P, q, A, Ap, lp_, up_, x0) = lp_bench_arguments(argv, __doc__, "ipm_forms", 2)
    forms = {"dense": init(IPM(LOOP_IPM), jnp.asarray(P), jnp.asarray(Ap)),
             "pairs": init(IPM(LOOP_IPM), P, Ap),
             "pairs_compact": init(IPM(dataclasses.replace(LOOP_IPM, compact=True)), P, Ap),
             "pairs_inverse": init(IPM(dataclasses.replace(LOOP_IPM, inverse_factor=True)),
                                   P, Ap)}
    f = jax.jit(lambda s, Q, L, U: solve_batch(s, Q, L, U))
    out = {"benchmark": "ipm_forms", "machine": machine(),
           "lp": {"rows": int(A.shape[0]), "padded_rows": int(Ap.shape[0]),
                  "variables": int(A.shape[1]),
                  "pairs": len(normal_pairs(Ap)[0])},
           "runs": []}
    for B in args.batch_sizes:
        rng = np.random.default_rng(0)
        X = np.asarray(x0) + rng.uniform(-0.02, 0.02, (B, 2)) * [1.0, 0.1]
        L, U = set_initial_state(lp_, up_, X)
        Q = jnp.broadcast_to(jnp.asarray(q), (B, q.size))
        res, row = {}, {"batch": B}
        for name, st in forms.items():
            t0 = time.perf_counter()
            c = f.lower(st, Q, L, U).compile()
            comp = time.perf_counter() - t0
            times = []
            for _ in range(args.repeats + 1):
                t0 = time.perf_counter()
                r = jax.block_until_ready(c(st, Q, L, U))
                times.append(time.perf_counter() - t0)
            res[name] = r
            it = np.asarray(r.stats.iterations)
            row[name] = {"compile_s": comp, "warm_s": min(times[1:]),
                         "iterations_mean": float(it.mean()), "iterations_max": int(it.max()),
                         "solved": int(np.sum(np.asarray(r.status) == 0))}
            print(f"B={B} {name}: compile {comp:.2f} s, warm {min(times[1:]):.3f} s, "
                  f"iterations mean {it.mean():.1f} max {it.max()}", flush=True)
        ref = res["dense"]
        ok = np.asarray(ref.status) == 0
        for name in ("pairs", "pairs_compact", "pairs_inverse"):
            r = res[name]
            row[name]["same_status_and_iterations_as_dense"] = bool(
                np.array_equal(np.asarray(r.status), np.asarray(ref.status))
                and np.array_equal(np.asarray(r.stats.iterations),
                                   np.asarray(ref.stats.iterations)))
            row[name]["max_rel_value_diff_vs_dense"] = float(np.max(
                np.abs(np.asarray(r.obj)[ok] - np.asarray(ref.obj)[ok])
                / (1 + np.abs(np.asarray(ref.obj)[ok])), initial=0.0))
            row[name]["speedup_vs_dense"] = row["dense"]["warm_s"] / row[name]["warm_s"]
        out["runs"].append(row)
    write_json(args.out, out)
    print(out)
    return out


if __name__ == "__main__":
    main()
