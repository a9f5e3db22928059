"""Time per QP against batch size for the JAX ADMM backend, beside OSQP and Clarabel solving
the same QPs one by one on the CPU.

The problem: the double-integrator MPC QP with N = 10 (A = [[1, 1], [0, 1]], B = [0; 1],
Q = I, R = 1, |x| <= 5, |u| <= 1), one random initial state per problem: P, A shared, only
l, u (the initial-state rows) differ. The JAX backend: `init("jax", P, A, L[:8], U[:8])`
(equality elimination, scaling, rho calibration on the first 8 problems, explicit shared
x-update), then `solve_batch` (batch-last shared phase with compaction; `--engine vmap` for
`vmap(solve)`). Two timings per batch: the whole call (init + solve, one jit) and the
solve alone with the factor reused (the MPC case: one factor for every step of every closed
loop). Default accuracy mode: ADMM to 1e-7 (float64) / 1e-4 (float32) without polishing.
Accuracy: max relative objective error against Clarabel (tight) on a subsample.
OSQP runs twice: eps 1e-6 with polishing (its most accurate) and eps 1e-7 without (the JAX
settings); it updates q, l, u and warm-starts between problems (its best case for MPC).
DAQP (through the solver layer, a persistent session: working-set warm start; and its own
`daqp.Model` with nothing around it, "daqp-raw"), PIQP (its
dense solver, updated per problem) and qpax (vmap of its JAX interior point, one jitted
call) beside them when installed (`time_piqp`, `time_qpax`).

    python experiments/bench/qp_batch.py                      # full, CPU baselines included
    python experiments/bench/qp_batch.py --quick
    python experiments/bench/qp_batch.py --no-cpu-baselines   # GPU machine without osqp
    python experiments/bench/qp_batch.py --vs-daqp 5 --polish --eps64 1e-4 \
        --polish-refine-iter 1 --batch-sizes 1000,10000 --cpu-loop-max 2000   # issue 19's ratio
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)  # the script, not the library, chooses float64

from experiments.bench._machine import machine  # noqa: E402
from jlmpc.solvers import (  # noqa: E402
    ADMM,
    EqualityEliminated,
    JaxQPSettings,
    as_solver,
    init,
    qp_structure,
    solve,
    solve_batch,
)

N_HORIZON = 10


def mpc_qp():
    """(P, q, A, l, u) float64 numpy for the double-integrator MPC, via jlmpc.ftocp."""
    from jlmpc.costs import quadratic_cost
    from jlmpc.ftocp import build_ftocp, to_numpy
    from jlmpc.sets import box

    dyn = (np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]]))
    qp, _ = build_ftocp(dyn, quadratic_cost(np.eye(2), np.eye(1)), box([-5.0, -5.0], [5.0, 5.0]),
                        box([-1.0], [1.0]), N_HORIZON, np.zeros(2))
    return tuple(to_numpy(qp))


def initial_states(B, seed=0):
    return np.random.default_rng(seed).uniform([-4.0, -2.0], [4.0, 2.0], (B, 2))


def bounds_for(l, u, X0):
    L = np.tile(l, (X0.shape[0], 1))
    U = np.tile(u, (X0.shape[0], 1))
    L[:, :2] = X0
    U[:, :2] = X0
    return L, U


def flops_per_iteration(P, A, l, u, settings):
    """Flops (2 x multiply-adds) of one shared-phase ADMM iteration of the solver that
    backend "jax" builds for these settings (reduced or structured), and the structure."""
    st = qp_structure(P, A, l, u)
    solver = as_solver("jax", settings, st)
    if isinstance(solver, EqualityEliminated):
        return 2 * solver.iteration_cost(st), st
    return 2 * ADMM(settings).iteration_cost(st), st


def gemm_flops(dtype, n=1024, reps=5):
    a = jnp.ones((n, n), dtype)
    f = jax.jit(lambda a: a @ a)
    f(a).block_until_ready()
    t = time.perf_counter()
    for _ in range(reps):
        f(a).block_until_ready()
    return 2 * n ** 3 * reps / (time.perf_counter() - t)


def time_jax(P, q, A, L, U, dtype, settings, repeats, engine="batch"):
    """(result, seconds with set-up, seconds solve only, first-call seconds)."""
    Pj, qj, Aj = (np.asarray(a, dtype) for a in (P, q, A))
    structure = qp_structure(P, A, L[0], U[0])
    k = min(8, L.shape[0])

    def run(f, L, U):
        if engine == "vmap":
            return jax.vmap(solve, in_axes=(None, None, 0, 0))(f, qj, L, U)
        return solve_batch(f, qj, L, U)

    def setup(L, U):
        return init("jax", Pj, Aj, L[:k], U[:k], qj, settings=settings, structure=structure)

    @jax.jit
    def whole(L, U):
        return run(setup(L, U), L, U)

    only = jax.jit(run)

    def best_of(fn, *a):
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = fn(*a)
            jax.block_until_ready(out)
            best = min(best, time.perf_counter() - t0)
        return out, best

    Lj, Uj = jnp.asarray(L, dtype), jnp.asarray(U, dtype)
    t0 = time.perf_counter()
    jax.block_until_ready(whole(Lj, Uj))
    compile_s = time.perf_counter() - t0
    res, t_whole = best_of(whole, Lj, Uj)
    f = jax.jit(setup)(Lj, Uj)
    jax.block_until_ready(only(f, Lj, Uj))
    _, t_only = best_of(only, f, Lj, Uj)
    return res, t_whole, t_only, compile_s


def time_cpu_loop(backend, settings, P, q, A, L, U):
    state = init(backend, P, A, settings=settings)
    out = []
    t0 = time.perf_counter()
    for b in range(L.shape[0]):
        out.append(solve(state, q, L[b], U[b]))
    return out, (time.perf_counter() - t0) / L.shape[0]


def split_rows(l, u):
    """Row masks of the shared structure: equalities (l = u in every problem), and the
    finite upper / lower sides of the others (the peers' own forms)."""
    from jlmpc.solvers import INF

    eq = np.all(l == u, axis=0) & np.all(np.abs(u) < INF, axis=0)
    up = ~eq & np.all(u < INF, axis=0)
    lo = ~eq & np.all(l > -INF, axis=0)
    return eq, up, lo


def _objectives(P, q, xs):
    """1/2 x'Px + q'x [B] of the solutions xs (a list of [nz])."""
    X = np.asarray(xs, np.float64)
    return 0.5 * np.einsum("bi,ij,bj->b", X, P, X) + X @ q


def time_piqp(P, q, A, L, U):
    """PIQP's dense solver (`piqp.DenseSolver`: eq. rows A z = b, two-sided h_l <= G z <= h_u),
    set up once and updated with each problem's b, h_l, h_u (its best case for MPC); None if
    piqp is not installed. Returns (objectives, statuses, seconds per QP)."""
    try:
        import piqp
    except ImportError:
        return None
    from jlmpc.solvers import INF

    eq, _, _ = split_rows(L, U)
    G = A[~eq]
    big = 1e30
    hl = np.where(L[:, ~eq] <= -INF, -big, L[:, ~eq])
    hu = np.where(U[:, ~eq] >= INF, big, U[:, ~eq])
    solver = piqp.DenseSolver()
    solver.settings.verbose = False
    solver.setup(P, q, A[eq], L[0, eq], G, hl[0], hu[0])
    xs, status = [], []
    t0 = time.perf_counter()
    for b in range(L.shape[0]):
        if b:
            solver.update(b=L[b, eq], h_l=hl[b], h_u=hu[b])
        st = solver.solve()
        status.append(0 if st == piqp.PIQP_SOLVED else int(st.value) if hasattr(st, "value")
                      else 1)
        xs.append(np.array(solver.result.x))
    seconds = (time.perf_counter() - t0) / L.shape[0]   # the objectives outside the clock
    return _objectives(P, q, xs), status, seconds


def time_daqp_raw(P, q, A, L, U):
    """DAQP's own Python interface (`daqp.Model`, no solver layer around it): set up once,
    then per problem `update(blower=, bupper=)` and `solve()` from the previous working set;
    None if daqp is not installed. Returns (objectives, statuses, seconds per QP)."""
    try:
        import daqp
    except ImportError:
        return None
    from jlmpc.solvers import INF

    eq, _, _ = split_rows(L, U)
    sense = np.where(eq, 5, 0).astype(np.intc)
    bl = np.clip(np.where(L <= -INF, -1e30, L), -1e30, 1e30)
    bu = np.clip(np.where(U >= INF, 1e30, U), -1e30, 1e30)
    H, f, Ad = (np.ascontiguousarray(a, np.float64) for a in (P, q, A))
    m = daqp.Model()
    m.setup(H, f.copy(), Ad, bu[0].copy(), bl[0].copy(), sense)
    xs, status = [], []
    t0 = time.perf_counter()
    for b in range(L.shape[0]):
        if b:
            m.update(blower=bl[b], bupper=bu[b])
        x, _, flag, _ = m.solve()
        status.append(0 if flag == 1 else int(flag))
        xs.append(x)
    seconds = (time.perf_counter() - t0) / L.shape[0]   # the objectives outside the clock
    return _objectives(P, q, xs), status, seconds


def time_qpax(P, q, A, L, U, tol=1e-8, repeats=3, reg=1e-9):
    """qpax (JAX primal-dual interior point; eq. rows A z = b, G z <= h; its retraction-manifold
    backend "i", which converges here where the default "e" stops at its iteration limit)
    batched by `vmap`, one jitted call after a compile; None if qpax is not installed. qpax
    needs a positive definite cost: it gets P + reg I (this P is singular, x_N has no cost;
    with reg = 0 it returns NaN), the objective is evaluated with P. Returns (objectives,
    converged flags, seconds per QP)."""
    try:
        import qpax
    except ImportError:
        return None
    eq, up, lo = split_rows(L, U)
    G = np.concatenate([A[up], -A[lo]])
    H = np.concatenate([U[:, up], -L[:, lo]], axis=1)
    Aeq, Beq = A[eq], L[:, eq]
    Preg = P + reg * np.eye(P.shape[0])

    @jax.jit
    def run(Beq, H):
        def one(b, h):
            return qpax.solve_qp(Preg, q, Aeq, b, G, h, solver_tol=tol, backend="i")
        x, _, _, _, conv, _ = jax.vmap(one)(Beq, H)
        return x, conv

    jax.block_until_ready(run(Beq, H))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        x, conv = jax.block_until_ready(run(Beq, H))
        best = min(best, time.perf_counter() - t0)
    x = np.asarray(x, np.float64)
    obj = 0.5 * np.einsum("bi,ij,bj->b", x, P, x) + x @ q
    return obj, np.asarray(conv), best / L.shape[0]


def versus_daqp(P, q, A, L, U, settings, rounds: int, loop_max: int) -> dict:
    """Issue 19's head-to-head: the JAX ADMM's solve-only `solve_batch` on the B problems of
    L, U [B, nc] (float64, one factor) against DAQP's own loop (`time_daqp_raw`) on the first
    min(B, loop_max), timed alternately `rounds` times in this process (best of each: the
    machine's speed drifts); equal accuracy checked against DAQP itself on every problem it
    solved: the objectives' largest relative difference, the largest bound violation of the
    JAX x, and the problems on which the two disagree about solvability."""
    B = L.shape[0]
    n = min(B, loop_max)
    structure = qp_structure(P, A, L[0], U[0])
    state = init("jax", P, A, L[:8], U[:8], q, settings=settings, structure=structure)
    only = jax.jit(solve_batch)
    qj, Lj, Uj = jnp.asarray(q), jnp.asarray(L), jnp.asarray(U)
    res = jax.block_until_ready(only(state, qj, Lj, Uj))
    t_jax, t_daqp = np.inf, np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        jax.block_until_ready(only(state, qj, Lj, Uj))
        t_jax = min(t_jax, (time.perf_counter() - t0) / B)
        d_obj, d_flag, per = time_daqp_raw(P, q, A, L[:n], U[:n])
        t_daqp = min(t_daqp, per)
    obj, x = np.asarray(res.obj)[:n], np.asarray(res.x)[:n]
    solved_d = np.asarray(d_flag) == 0
    solved_j = np.asarray(res.status)[:n] == 0
    both = solved_d & solved_j
    Ax = x[both] @ A.T
    viol = np.maximum(np.maximum(Ax - U[:n][both], L[:n][both] - Ax), 0.0)
    return {"batch": B, "problems_compared": n, "rounds": rounds,
            "jax_seconds_per_qp": t_jax, "daqp_raw_seconds_per_qp": t_daqp,
            "ratio_jax_over_daqp": t_jax / t_daqp,
            "max_rel_obj_difference_vs_daqp": float(np.max(
                np.abs(obj[both] - d_obj[both]) / np.maximum(1.0, np.abs(d_obj[both])))),
            "max_bound_violation": float(viol.max()) if viol.size else 0.0,
            "solvability_disagreements": int(np.sum(solved_d != solved_j)),
            "iterations_mean": float(np.asarray(res.iterations).mean())}


def jax_settings(args, eps: float) -> JaxQPSettings:
    """The JAX ADMM's settings of the command line, at tolerance eps (abs = rel)."""
    return JaxQPSettings(eps_abs=eps, eps_rel=eps, rho_rule=args.rho_rule, polish=args.polish,
                         max_iter=args.max_iter, polish_refine_iter=args.polish_refine_iter,
                         fixed_iter=args.fixed_iter, calibrate_batch=args.calibrate_batch)


def status_counts(statuses):
    vals, cnt = np.unique(np.asarray(statuses), return_counts=True)
    return {int(v): int(c) for v, c in zip(vals, cnt)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-sizes", default="1,100,1000,10000,100000")
    ap.add_argument("--dtypes", default="float64,float32")
    ap.add_argument("--out", default="results/bench/qp_batch.json")
    ap.add_argument("--quick", action="store_true", help="batch sizes 1,100,1000; small loops")
    ap.add_argument("--no-cpu-baselines", action="store_true",
                    help="skip OSQP/Clarabel (absent on the GPU machines)")
    ap.add_argument("--cpu-loop-max", type=int, default=2000,
                    help="CPU solvers time at most this many problems per batch size")
    ap.add_argument("--accuracy-sample", type=int, default=200)
    ap.add_argument("--rho-rule", default="calibrated",
                    choices=["calibrated", "adaptive", "fixed"])
    ap.add_argument("--eps64", type=float, default=1e-7, help="ADMM eps_abs = eps_rel, f64")
    ap.add_argument("--eps32", type=float, default=1e-4, help="ADMM eps_abs = eps_rel, f32")
    ap.add_argument("--polish", action="store_true", help="polish (slower under vmap)")
    ap.add_argument("--polish-refine-iter", type=int,
                    default=JaxQPSettings().polish_refine_iter,
                    help="iterative-refinement steps of the polish (default: JaxQPSettings')")
    ap.add_argument("--max-iter", type=int, default=4000)
    ap.add_argument("--calibrate-batch", type=int, default=None,
                    help="ladder rhos tried at once in the calibration (default: all on an "
                         "accelerator, 1 on the CPU)")
    ap.add_argument("--engine", default="batch", choices=["batch", "vmap"],
                    help="solve_batch (compaction) or vmap(solve)")
    ap.add_argument("--vs-daqp", type=int, default=0, metavar="ROUNDS",
                    help="only issue 19's head-to-head (float64): the JAX solve alternated "
                         "ROUNDS times with DAQP's loop, accuracy checked against DAQP")
    ap.add_argument("--fixed-iter", action="store_true",
                    help="run exactly --max-iter iterations, no early exit (GPU mode)")
    args = ap.parse_args(argv)
    sizes = [1, 100, 1000] if args.quick else [int(float(s)) for s in args.batch_sizes.split(",")]
    dtypes = [getattr(np, d) for d in args.dtypes.split(",")]
    loop_max = 200 if args.quick else args.cpu_loop_max
    sample = min(args.accuracy_sample, 50 if args.quick else args.accuracy_sample)

    P, q, A, l, u = mpc_qp()
    X0 = initial_states(max(sizes))
    L_all, U_all = bounds_for(l, u, X0)
    f_iter, st = flops_per_iteration(P, A, L_all[0], U_all[0], JaxQPSettings())
    if args.vs_daqp:
        settings = jax_settings(args, args.eps64)
        rows = []
        for B in sizes:
            r = versus_daqp(P, q, A, L_all[:B], U_all[:B], settings, args.vs_daqp, loop_max)
            rows.append(r)
            print(f"B={B:>6d}: jax {r['jax_seconds_per_qp'] * 1e6:8.2f} us/QP, daqp-raw "
                  f"{r['daqp_raw_seconds_per_qp'] * 1e6:8.2f} us/QP "
                  f"(n={r['problems_compared']}), ratio {r['ratio_jax_over_daqp']:.3f}; "
                  f"vs DAQP: obj {r['max_rel_obj_difference_vs_daqp']:.1e}, violation "
                  f"{r['max_bound_violation']:.1e}, solvability disagreements "
                  f"{r['solvability_disagreements']}; iters {r['iterations_mean']:.1f}",
                  flush=True)
        from experiments._output import write_json

        write_json(Path(args.out), {"benchmark": "qp_batch --vs-daqp", "machine": machine(),
                                    "settings": {"eps64": args.eps64, "polish": args.polish,
                                                 "polish_refine_iter": args.polish_refine_iter,
                                                 "rho_rule": args.rho_rule},
                                    "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
                                    "command": " ".join(sys.argv), "rows": rows})
        print(f"wrote {args.out}")
        return
    have_cpu = not args.no_cpu_baselines
    ref_obj = ref_status = None
    if have_cpu:
        try:
            from jlmpc.solvers import ClarabelSettings, OSQPSettings
        except ImportError as e:  # pragma: no cover - GPU machine
            print(f"CPU baselines unavailable ({e}); skipping", file=sys.stderr)
            have_cpu = False
    if have_cpu:
        ref, _ = time_cpu_loop("clarabel", ClarabelSettings(), P, q, A, L_all[:sample],
                               U_all[:sample])
        ref_obj = np.array([r.obj for r in ref])
        ref_status = np.array([r.status for r in ref])

    dev = jax.devices()[0]
    payload = {
        "benchmark": "qp_batch",
        "problem": {"system": "double integrator", "N": N_HORIZON, "nz": int(q.size),
                    "nc": int(l.size), "structure": {"n_kept": st.n1, "n_eliminated": st.n2,
                                                     "general_rows": st.mg,
                                                     "bound_rows": st.mb}},
        "machine": {**machine(), "device_kind": dev.device_kind,
                    "backend": jax.default_backend()},
        "settings": {"rho_rule": args.rho_rule, "quick": args.quick, "polish": args.polish,
                     "polish_refine_iter": args.polish_refine_iter,
                     "eps64": args.eps64, "eps32": args.eps32, "max_iter": args.max_iter,
                     "fixed_iter": args.fixed_iter, "engine": args.engine,
                     "calibrate_batch": args.calibrate_batch,
                     "eliminate_equalities": isinstance(as_solver("jax", JaxQPSettings(), st),
                                                        EqualityEliminated)},
        "flops_per_admm_iteration": f_iter,
        "jax": [], "cpu": [],
    }
    for dtype in dtypes:
        eps = args.eps64 if dtype == np.float64 else args.eps32
        settings = jax_settings(args, eps)
        peak = gemm_flops(dtype)
        for B in sizes:
            res, t, t_only, comp = time_jax(P, q, A, L_all[:B], U_all[:B], dtype, settings,
                                            repeats=3 if B <= 10000 else 2, engine=args.engine)
            it = np.asarray(res.iterations)
            row = {"dtype": np.dtype(dtype).name, "batch": B, "eps": eps,
                   "seconds_per_qp": t / B, "qps_per_second": B / t, "compile_seconds": comp,
                   "seconds_per_qp_solve_only": t_only / B,
                   "qps_per_second_solve_only": B / t_only,
                   "iterations_mean": float(it.mean()), "iterations_max": int(it.max()),
                   "statuses": status_counts(res.status),
                   "gemm_flops_per_second": peak,
                   # the floor: every problem's own iterations at the device's GEMM rate
                   # (solve_batch approaches it); vmap runs max(iterations) for every problem
                   "floor_qps_per_second_mean_iters": peak / (f_iter * max(it.mean(), 1)),
                   "floor_qps_per_second_max_iters": peak / (f_iter * max(it.max(), 1))}
            if ref_obj is not None:
                k = min(B, sample)
                obj = np.asarray(res.obj, np.float64)[:k]
                ok = ref_status[:k] == 0
                err = np.abs(obj[ok] - ref_obj[:k][ok]) / np.maximum(1.0, np.abs(ref_obj[:k][ok]))
                row["max_rel_obj_error_vs_clarabel"] = float(err.max()) if err.size else None
                row["status_agreement"] = float(np.mean(
                    np.asarray(res.status)[:k] == ref_status[:k]))
            payload["jax"].append(row)
            print(f"jax {row['dtype']:8s} B={B:>6d}: {t / B * 1e6:9.2f} us/QP with set-up "
                  f"({B / t:.3g} QP/s), solve only {t_only / B * 1e6:9.2f} us/QP "
                  f"({B / t_only:.3g} QP/s), iters mean {it.mean():.0f} max {it.max()}, "
                  f"err {row.get('max_rel_obj_error_vs_clarabel')}", flush=True)
    if have_cpu:
        cpu_sizes = sorted({min(B, loop_max) for B in sizes})
        from jlmpc.solvers import DAQPSettings

        for name, sett in (("osqp", OSQPSettings(eps_abs=1e-6, eps_rel=1e-6)),
                           ("osqp", OSQPSettings(eps_abs=1e-7, eps_rel=1e-7, polishing=False,
                                                 refine_eps=None)),
                           ("clarabel", ClarabelSettings()),
                           ("daqp", DAQPSettings())):
            for n in cpu_sizes:
                out, per = time_cpu_loop(name, sett, P, q, A, L_all[:n], U_all[:n])
                k = min(n, sample)
                obj = np.array([r.obj for r in out[:k]])
                ok = ref_status[:k] == 0
                err = np.abs(obj[ok] - ref_obj[:k][ok]) / np.maximum(1.0, np.abs(ref_obj[:k][ok]))
                payload["cpu"].append({"solver": name, "problems_timed": n,
                                       "settings": {k: v for k, v in sett.__dict__.items()
                                                    if k.startswith(("eps_a", "polish", "refine"))},
                                       "seconds_per_qp": per, "qps_per_second": 1 / per,
                                       "statuses": status_counts([r.status for r in out]),
                                       "max_rel_obj_error_vs_clarabel": float(err.max())})
                eps_s = getattr(sett, "eps_abs", "-")
                print(f"{name:8s} loop n={n:>5d} eps {eps_s}: {per * 1e6:9.2f} us/QP, "
                      f"err {err.max():.2e}",
                      flush=True)
        for n in cpu_sizes:            # peers outside the solver layer (if installed)
            for name, fn in (("daqp-raw", time_daqp_raw), ("piqp", time_piqp),
                             ("qpax", time_qpax)):
                r = fn(P, q, A, L_all[:n], U_all[:n])
                if r is None:
                    print(f"{name}: not installed; skipped", flush=True)
                    continue
                if name != "qpax":   # best of 3 passes, as the JAX side (qpax: its own)
                    r = min([r] + [fn(P, q, A, L_all[:n], U_all[:n]) for _ in range(2)],
                            key=lambda t: t[2])
                obj, flags, per = r
                k = min(n, sample)
                ok = ref_status[:k] == 0
                err = np.abs(obj[:k][ok] - ref_obj[:k][ok]) / np.maximum(
                    1.0, np.abs(ref_obj[:k][ok]))
                payload["cpu"].append({"solver": name, "problems_timed": n,
                                       "seconds_per_qp": per, "qps_per_second": 1 / per,
                                       "statuses_or_converged": status_counts(flags),
                                       "max_rel_obj_error_vs_clarabel": float(err.max())})
                print(f"{name:8s} {'vmap' if name == 'qpax' else 'loop'} n={n:>5d}: "
                      f"{per * 1e6:9.2f} us/QP, err {err.max():.2e}", flush=True)
    from experiments._output import write_json

    write_json(Path(args.out), payload)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
