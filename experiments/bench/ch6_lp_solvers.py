"""The LP of (6.12) at a given iteration's data, solved by each candidate backend on the same
states, in one process: DAQP and Clarabel (host, one by one, persistent sessions), the JAX
interior point (`jax-ipm`, one batched call) and mpax's r2HPDHG (JAX PDHG, vmapped, if
installed) at two tolerances. Reported: seconds per LP, iterations, statuses, and the largest
relative difference of the optimal value from Clarabel's. The reason docs/ROBUST.md gives for
the backends chosen.

    python -m experiments.bench.ch6_lp_solvers --data .gpu-data/ch6_lifted.npz --iteration 10
"""

from __future__ import annotations

import argparse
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
from jlmpc.robust.host_loops import default_solver  # noqa: E402
from jlmpc.robust.iteration import reduced_terminal  # noqa: E402
from jlmpc.solvers import INF, IPM, Status, init, solve, solve_batch  # noqa: E402


def _host(backend, lp, xs):
    P, q, A, l, u = (np.asarray(a, float) for a in lp)
    st = init(backend, P, A)
    out = []
    t0 = time.perf_counter()
    for x in xs:
        r = solve(st, q, *set_initial_state(l, u, x))
        out.append((float(r.obj), int(r.status), int(r.stats.iterations)))
    dt = time.perf_counter() - t0
    obj, status, iters = (np.array(v) for v in zip(*out))
    return dt / len(xs), obj, status, iters


def _ipm(lp, xs):
    P, q, A, l, u = (np.asarray(a, float) for a in lp)
    st = init(IPM(), jnp.asarray(P), jnp.asarray(A))
    L, U = set_initial_state(l, u, xs)
    Q = jnp.broadcast_to(jnp.asarray(q), (len(xs), q.size))
    f = jax.jit(lambda s, Q, L, U: solve_batch(s, Q, L, U))
    jax.block_until_ready(f(st, Q, L, U).x)
    t0 = time.perf_counter()
    r = f(st, Q, L, U)
    jax.block_until_ready(r.x)
    dt = time.perf_counter() - t0
    return dt / len(xs), np.asarray(r.obj), np.asarray(r.status), np.asarray(
        r.stats.iterations)


def _mpax(lp, xs, eps):
    import mpax

    P, q, A, l, u = (np.asarray(a, float) for a in lp)
    n = xs.shape[1]
    eq = l == u
    lo, hi = ~eq & (l > -INF / 2), ~eq & (u < INF / 2)
    Aeq, beq = jnp.asarray(A[eq]), np.asarray(u[eq])
    if not np.all(np.nonzero(eq)[0][:n] == np.arange(n)):
        raise ValueError("ch6_lp_solvers: the first n rows must be the x0 equalities")
    G, h = jnp.asarray(np.vstack([A[lo], -A[hi]])), jnp.asarray(np.concatenate([l[lo], -u[hi]]))
    solver = mpax.r2HPDHG(eps_abs=eps, eps_rel=eps, iteration_limit=200000)
    free = jnp.full(q.shape, jnp.inf)

    def one(x):
        prob = mpax.create_lp(jnp.asarray(q), Aeq, jnp.asarray(beq).at[:n].set(x), G, h,
                              -free, free, use_sparse_matrix=False)
        r = solver.optimize(prob)
        return r.primal_objective, r.iteration_count, r.termination_status

    f = jax.jit(jax.vmap(one))
    jax.block_until_ready(f(jnp.asarray(xs)))
    t0 = time.perf_counter()
    obj, it, st = f(jnp.asarray(xs))
    jax.block_until_ready(obj)
    dt = time.perf_counter() - t0
    return dt / len(xs), np.asarray(obj), np.asarray(st), np.asarray(it)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lp_arguments(p, iteration=10)
    p.add_argument("--states", type=int, default=16)
    p.add_argument("--out", type=Path, default=Path("results/bench/ch6_lp_solvers.json"))
    args = p.parse_args(argv)
    prob = _robust.problem(args)
    box = ([-_robust.W_BOUND] * 2, [_robust.W_BOUND] * 2)
    lifted = load_lifted(args, prob, box)
    terminal, red = reduced_terminal(lifted, args.envelope_rtol)
    lp = prob.ctrl.lp(terminal)
    pts = np.asarray(lifted[-1][0])
    xs = pts[np.random.default_rng(args.seed).choice(len(pts), args.states, replace=False)]
    out = {"benchmark": "ch6_lp_solvers", "machine": machine(),
           "lp_rows": int(lp.A.shape[0]), "lp_vars": int(lp.A.shape[1]),
           "states": args.states, "iteration": args.iteration}
    _, ref, ref_st, _ = _host("clarabel", lp, xs)
    runs = {"daqp_then_clarabel": lambda: _host(default_solver(), lp, xs),
            "clarabel": lambda: _host("clarabel", lp, xs),
            "jax_ipm_batched": lambda: _ipm(lp, xs)}
    try:
        import mpax  # noqa: F401

        runs["mpax_r2hpdhg_eps1e-4"] = lambda: _mpax(lp, xs, 1e-4)
        runs["mpax_r2hpdhg_eps1e-6"] = lambda: _mpax(lp, xs, 1e-6)
    except ImportError:
        out["mpax"] = "not installed"
    for name, fn in runs.items():
        per, obj, st, it = fn()
        ok = np.isfinite(obj) & (ref_st == int(Status.SOLVED))
        err = np.abs(obj[ok] - ref[ok]) / np.maximum(1.0, np.abs(ref[ok]))
        out[name] = {"per_lp_s": per, "iterations_median": float(np.median(it)),
                     "iterations_max": int(np.max(it)),
                     "statuses": {str(k): int(c) for k, c in zip(*np.unique(st,
                                                                         return_counts=True))},
                     "max_rel_value_diff_vs_clarabel": float(err.max()) if err.size else None}
        print(f"{name}: {per * 1e3:.2f} ms/LP, iterations {np.median(it):.0f} (max "
              f"{np.max(it)}), max rel diff {out[name]['max_rel_value_diff_vs_clarabel']}",
              flush=True)
    write_json(args.out, out)


if __name__ == "__main__":
    main()
