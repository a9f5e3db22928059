"""Time per LP of the JAX interior-point backend (`jlmpc.solvers.IPM`) on the chapter 6
robust LMPC LP (double integrator, N = 3, 130 variables, 2401 rows), A shared across a
vmapped batch of initial states (only the x_0 rows of l, u differ), beside Clarabel solving
the same LPs one by one (skipped with --no-reference).

    PYTHONPATH=. python3 experiments/bench/ipm_robust_lp.py --batch-sizes 1 100 1000 --out r.json
    PYTHONPATH=. python3 experiments/bench/ipm_robust_lp.py --batch-sizes 1000 --no-reference \
        --out r.json     # GPU machine without Clarabel

On a CPU, OpenBLAS threading is set to 1 (before numpy loads) unless OPENBLAS_NUM_THREADS is
set: on an oversubscribed machine a threaded 130 x 130 LAPACK Cholesky took ~0.12 s.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

from experiments._output import write_json  # noqa: E402
from experiments.bench._machine import machine  # noqa: E402
from jlmpc.solvers import IPMSettings, init, solve, solve_qp  # noqa: E402


def robust_lp():
    from jlmpc.examples import robust_double_integrator as double_integrator_problem
    from jlmpc.terminals import polyhedral_terminal

    prob = double_integrator_problem(mrpi_epsilon=1e-2)
    return prob.ctrl.lp(polyhedral_terminal(prob.O))


def initial_states(B, seed=0):
    """Around x = (-1.5, 0) (the test point), inside the feasible region."""
    rng = np.random.default_rng(seed)
    X = np.tile([-1.5, 0.0], (B, 1)) + rng.uniform([-0.5, -0.3], [0.5, 0.3], (B, 2))
    X[0] = [-1.5, 0.0]
    return X


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 100, 1000])
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--no-reference", action="store_true", help="skip Clarabel")
    ap.add_argument("--reference-count", type=int, default=50)
    ap.add_argument("--out", type=Path, default=Path("results/bench/ipm_robust_lp.json"))
    args = ap.parse_args(argv)
    dt = jnp.dtype(args.dtype)
    lp = robust_lp()
    P, q, A, l, u = (jnp.asarray(a, dt) for a in lp)
    n = 2
    settings = IPMSettings()

    @jax.jit
    def batch(X):
        def one(x):
            return solve_qp(P, q, A, l.at[:n].set(x), u.at[:n].set(x), backend="jax-ipm",
                            settings=settings, check=False)
        return jax.vmap(one)(X)

    out = {"machine": machine(), "problem": {"nz": int(q.shape[0]), "nc": int(l.shape[0])},
           "dtype": args.dtype, "settings": repr(settings), "runs": []}
    ref_obj = {}
    if not args.no_reference:
        X = initial_states(max(args.batch_sizes))[:args.reference_count]
        Pn, qn, An = (np.asarray(a, np.float64) for a in lp[:3])
        state = init("clarabel", Pn, An)
        t0 = time.perf_counter()
        iters = []
        for i, x in enumerate(X):
            ln, un = np.asarray(lp.l, np.float64).copy(), np.asarray(lp.u, np.float64).copy()
            ln[:n] = un[:n] = x
            r = solve(state, qn, ln, un)
            ref_obj[i] = (r.obj, r.status)
            iters.append(r.iterations)
        out["clarabel"] = {"count": len(X), "s_per_lp": (time.perf_counter() - t0) / len(X),
                           "iterations_mean": float(np.mean(iters))}
        print(f"clarabel: {out['clarabel']['s_per_lp'] * 1e3:.2f} ms/LP, "
              f"{np.mean(iters):.1f} iterations", flush=True)
    for B in args.batch_sizes:
        X = jnp.asarray(initial_states(B), dt)
        t0 = time.perf_counter()
        res = jax.block_until_ready(batch(X))
        compile_s = time.perf_counter() - t0
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = jax.block_until_ready(batch(X))
            times.append(time.perf_counter() - t0)
        st = np.asarray(res.status)
        it = np.asarray(res.iterations)
        run = {"batch": B, "first_call_s": compile_s, "s_per_batch": min(times),
               "s_per_lp": min(times) / B, "solved": int((st == 0).sum()),
               "statuses": {int(k): int(v) for k, v in zip(*np.unique(st, return_counts=True))},
               "iterations_mean": float(it.mean()), "iterations_max": int(it.max())}
        if ref_obj:
            idx = [i for i in ref_obj if i < B]
            errs = [abs(float(res.obj[i]) - ref_obj[i][0]) / max(1.0, abs(ref_obj[i][0]))
                    for i in idx if ref_obj[i][1] == 0]
            run["max_rel_obj_err_vs_clarabel"] = float(np.max(errs)) if errs else None
            agree = sum(int(st[i]) == ref_obj[i][1] for i in idx)
            run["status_agrees_with_clarabel"] = f"{agree}/{len(idx)}"
        out["runs"].append(run)
        print(run, flush=True)
    write_json(args.out, out)
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
