"""Where an interior-point iteration's time goes on the Chapter 6 robust LP, batched: each
kind of operation the iteration performs, timed alone at the LP's shapes (jitted, vmapped over
B, best of --repeats), beside the whole batched solve's time per iteration, in one process.

    python -m experiments.bench.ipm_parts --data .gpu-data/ch6_lifted.npz --iteration 10 \
        --batch-sizes 1024 --out results/bench/ipm_parts.json

Per iteration the interior point (jlmpc/solvers/_solver/ipm.py, `_iterate` and `_check`)
assembles one normal matrix, factors it once, and solves with the factor 2 (1 + refine_iters)
times, with about 2 (2 + 3 refine_iters) + 3 products by A or A' and a few dozen elementwise
passes over the m rows. The parts are timed as such calls; `per_iteration_estimate_s` adds
them with those counts, to set against `solve_per_iteration_s` (the whole solve's time / its
largest iteration count: a batch runs until its slowest problem stops).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from experiments._output import write_json  # noqa: E402
from experiments.bench._machine import machine  # noqa: E402
from experiments.bench.ipm_forms import lp_bench_arguments  # noqa: E402
from jlmpc.ftocp import set_initial_state  # noqa: E402
from jlmpc.robust.batched_loops import LOOP_IPM  # noqa: E402
from jlmpc.solvers import IPM, init, solve_batch  # noqa: E402
from jlmpc.solvers._solver.ipm import normal_pairs  # noqa: E402


def _best(f, args, repeats):
    c = jax.jit(f).lower(*args).compile()
    jax.block_until_ready(c(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(c(*args))
        times.append(time.perf_counter() - t0)
    return min(times)


def parts(Ah, K, index, B: int, repeats: int, rng) -> dict:
    """Seconds of each operation kind for a batch of B at A~ [m, n] (host arrays)."""
    m, n = Ah.shape
    A = jnp.asarray(Ah)
    Kd, idx = jnp.asarray(K), jnp.asarray(index)
    d = jnp.asarray(rng.uniform(0.5, 2.0, (B, m)))
    Z = jnp.asarray(rng.normal(size=(B, n)))
    Y = jnp.asarray(rng.normal(size=(B, m)))
    M = jax.vmap(lambda di: A.T @ (di[:, None] * A))(d) + 10.0 * jnp.eye(n)
    Lf = jnp.linalg.cholesky(M)

    def pairs(di):
        h = jnp.concatenate([di @ Kd, jnp.zeros((1,))])
        return h[idx]

    out = {
        "normal_dense_s": _best(jax.vmap(lambda di: A.T @ (di[:, None] * A)), (d,), repeats),
        "normal_pairs_s": _best(jax.vmap(pairs), (d,), repeats),
        "cholesky_s": _best(jnp.linalg.cholesky, (M,), repeats),
        "cho_solve_s": _best(jax.vmap(lambda L_, b: jax.scipy.linalg.cho_solve((L_, True), b)),
                             (Lf, Z), repeats),
        "A_times_z_s": _best(jax.vmap(lambda z: A @ z), (Z,), repeats),
        "At_times_y_s": _best(jax.vmap(lambda y: A.T @ y), (Y,), repeats),
        "elementwise_pass_s": _best(lambda a, b: jnp.where(a > 1.0, a * b / (a + 1.0), b),
                                    (d, Y), repeats),
        "row_reduction_s": _best(lambda a, b: jnp.min(jnp.where(b < 0, -a / b, jnp.inf),
                                                      axis=1), (d, Y), repeats),
    }
    r = LOOP_IPM.refine_iters
    solves, products = 2 * (1 + r), 2 * (2 + 3 * r) + 3
    out["counts_per_iteration"] = {"normal": 1, "cholesky": 1, "cho_solve": solves,
                                   "products": products, "elementwise_passes": 40,
                                   "row_reductions": 12}
    out["per_iteration_estimate_s"] = (
        out["normal_pairs_s"] + out["cholesky_s"] + solves * out["cho_solve_s"]
        + products * 0.5 * (out["A_times_z_s"] + out["At_times_y_s"])
        + 40 * out["elementwise_pass_s"] + 12 * out["row_reduction_s"])
    return out


def main(argv=None):
    args, (P, q, A, Ap, lp_, up_, x0) = lp_bench_arguments(argv, __doc__, "ipm_parts", 3)
    st = init(IPM(LOOP_IPM), P, Ap)
    if st.data.K is None:
        raise SystemExit("ipm_parts: the LP's state has no pair-form normal matrix")
    K, index = np.asarray(st.data.K), np.asarray(st.data.index)
    out = {"benchmark": "ipm_parts", "machine": machine(),
           "lp": {"rows": int(A.shape[0]), "padded_rows": int(Ap.shape[0]),
                  "variables": int(A.shape[1]), "pairs": len(normal_pairs(Ap)[0]),
                  "pair_columns": int(np.shape(K)[1])},
           "refine_iters": LOOP_IPM.refine_iters, "runs": []}
    f = jax.jit(lambda s, Q, L, U: solve_batch(s, Q, L, U))
    for B in args.batch_sizes:
        rng = np.random.default_rng(0)
        X = np.asarray(x0) + rng.uniform(-0.02, 0.02, (B, 2)) * [1.0, 0.1]
        L, U = set_initial_state(lp_, up_, X)
        Q = jnp.broadcast_to(jnp.asarray(q), (B, q.size))
        c = f.lower(st, Q, L, U).compile()
        r = jax.block_until_ready(c(st, Q, L, U))
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            r = jax.block_until_ready(c(st, Q, L, U))
            times.append(time.perf_counter() - t0)
        its = np.asarray(r.stats.iterations)
        row = {"batch": B, "solve_s": min(times), "iterations_max": int(its.max()),
               "iterations_mean": float(its.mean()),
               "solve_per_iteration_s": min(times) / max(int(its.max()), 1)}
        row.update(parts(Ap, K, index, B, args.repeats, rng))
        out["runs"].append(row)
        print({k: (f"{v:.3g}" if isinstance(v, float) else v) for k, v in row.items()},
              flush=True)
    write_json(args.out, out)
    return out


if __name__ == "__main__":
    main()
