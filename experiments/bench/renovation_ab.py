"""Before/after of the solver-layer renovation (issue 13) in ONE process: the old library
(`jlmpc_old`, a copy of commit 5046a25 with its imports renamed) and the new one alternate,
rep by rep, on the workloads of the three benchmarks the issue names, so machine noise hits
both alike. Reported per workload: the best time of each side and new/old.

    # build the old copy once (any commit before the renovation):
    git worktree add /tmp/base 5046a25 && mkdir -p /tmp/oldpkg && cp -r /tmp/base/jlmpc \\
        /tmp/oldpkg/jlmpc_old && grep -rl jlmpc /tmp/oldpkg/jlmpc_old | xargs sed -i -E \\
        's/\\bjlmpc\\./jlmpc_old./g; s/from jlmpc import/from jlmpc_old import/g'
    PYTHONPATH=/tmp/oldpkg:. python experiments/bench/renovation_ab.py [--reps 7] [--out F]
    # low-noise variant (one core, single-threaded XLA and BLAS), as recorded in
    # docs/BENCHMARKS.md:
    OPENBLAS_NUM_THREADS=1 XLA_FLAGS="--xla_cpu_multi_thread_eigen=false \
        intra_op_parallelism_threads=1" PYTHONPATH=/tmp/oldpkg:. taskset -c 1 \
        python experiments/bench/renovation_ab.py

Workloads: `qp_batch` (the double-integrator MPC QP, N = 10, ADMM f64/f32, solve only with
the set-up reused and with the set-up inside the jitted call, B = 100, 1000, 10000),
`closed_loop_batch` (ch4-clqr (4.19) closed loops, the hull in facet form, the reduced
interior point, B = 1000, 50 steps; set-up and run), `racing_step` (the racing LMPC's QP on
OSQP, the same recorded steps replayed: old direct OSQP driver vs the solver layer's
fixed-pattern path), and the host solvers' per-QP cost (OSQP, Clarabel sessions).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # the script, not the library, chooses float64

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from experiments._output import write_json  # noqa: E402
from experiments.bench._machine import machine  # noqa: E402


def best(fn, reps):
    t = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        t.append(time.perf_counter() - t0)
    return min(t)


def ab(name, old, new, reps, rounds, out, scale=1.0, unit="s"):
    """Alternates old() and new() `rounds` times (each the best of `reps`)."""
    old(), new()                                   # compile both first
    to, tn = [], []
    for _ in range(rounds):
        to.append(best(old, reps))
        tn.append(best(new, reps))
    o, n = min(to) * scale, min(tn) * scale
    out.append({"workload": name, "old": o, "new": n, "ratio": n / o, "unit": unit})
    print(f"{name:58s} old {o:10.3f} {unit}  new {n:10.3f} {unit}  new/old {n / o:6.3f}",
          flush=True)


def qp_batch(out, reps, rounds):
    import jlmpc_old.solvers._jax_backend as jb

    from experiments.bench.qp_batch import bounds_for, initial_states, mpc_qp
    from jlmpc.solvers import JaxQPSettings, init, qp_structure, solve_batch

    P, q, A, l, u = mpc_qp()
    X0 = initial_states(10000)
    L_all, U_all = bounds_for(l, u, X0)
    def case(dtype, eps, B):
        so = jb.JaxQPSettings(eps_abs=eps, eps_rel=eps, polish=False)
        sn = JaxQPSettings(eps_abs=eps, eps_rel=eps, polish=False)
        Pj, qj, Aj = (np.asarray(a, dtype) for a in (P, q, A))
        st_o = jb.qp_structure(P, A, L_all[0], U_all[0])
        st_n = qp_structure(P, A, L_all[0], U_all[0])
        Lj, Uj = jnp.asarray(L_all[:B], dtype), jnp.asarray(U_all[:B], dtype)
        k = min(8, B)

        def setup_old(L, U):
            return jb.factorize(Pj, Aj, L[:k], U[:k], so, st_o, q=qj)

        def setup_new(L, U):
            return init("jax", Pj, Aj, L[:k], U[:k], qj, settings=sn, structure=st_n)

        whole_o = jax.jit(lambda L, U: jb.solve_batch(setup_old(L, U), qj, L, U))
        whole_n = jax.jit(lambda L, U: solve_batch(setup_new(L, U), qj, L, U))
        fo, fn = jax.jit(setup_old)(Lj, Uj), jax.jit(setup_new)(Lj, Uj)
        only_o = jax.jit(lambda f, L, U: jb.solve_batch(f, qj, L, U))
        only_n = jax.jit(lambda f, L, U: solve_batch(f, qj, L, U))
        name = np.dtype(dtype).name
        r = max(1, reps if B <= 1000 else reps // 2)
        ab(f"qp_batch {name} B={B} solve only (us/QP)", lambda: only_o(fo, Lj, Uj),
           lambda: only_n(fn, Lj, Uj), r, rounds, out, 1e6 / B, "us")
        ab(f"qp_batch {name} B={B} with set-up (us/QP)", lambda: whole_o(Lj, Uj),
           lambda: whole_n(Lj, Uj), r, rounds, out, 1e6 / B, "us")

    for dtype, eps in ((np.float64, 1e-7), (np.float32, 1e-4)):
        for B in (100, 1000, 10000):
            case(dtype, eps, B)


def host_solvers(out, reps, rounds):
    import jlmpc_old.solvers as old

    from experiments.bench.qp_batch import bounds_for, initial_states, mpc_qp
    from jlmpc.solvers import ClarabelSettings, OSQPSettings, init, solve

    P, q, A, l, u = mpc_qp()
    L, U = bounds_for(l, u, initial_states(300))
    for name, so, sn in (("osqp eps 1e-7 unpolished",
                          old.OSQPSettings(eps_abs=1e-7, eps_rel=1e-7, polishing=False,
                                           refine_eps=None),
                          OSQPSettings(eps_abs=1e-7, eps_rel=1e-7, polishing=False,
                                       refine_eps=None)),
                         ("clarabel", old.ClarabelSettings(), ClarabelSettings())):
        backend = name.split()[0]

        def run_old(so=so, backend=backend):
            s = old.make_solver(backend, so)
            return [s.solve(P, q, A, L[b], U[b]).obj for b in range(len(L))]

        def run_new(sn=sn, backend=backend):
            st = init(backend, P, A, settings=sn)
            return [solve(st, q, L[b], U[b]).obj for b in range(len(L))]

        ab(f"host {name} (us/QP)", run_old, run_new, max(1, reps // 3), rounds, out,
           1e6 / len(L), "us")


def closed_loop_batch(out, reps, rounds):
    import jlmpc_old.closed_loop as clo
    import jlmpc_old.policies as po

    from jlmpc import closed_loop as cln
    from jlmpc.examples import CLQR_START, clqr_first_trajectory, clqr_problem
    from jlmpc.learning import learn
    from jlmpc.memory import add_iteration, empty_memory
    from jlmpc.policies import ConvexLMPC
    from jlmpc.terminals import terminal_epigraph, terminal_hull

    problem = clqr_problem()
    traj0 = clqr_first_trajectory(problem, CLQR_START)
    res = learn(problem, CLQR_START, traj0, 3, 2, max_steps=traj0.x.shape[0])
    steps = max(t.x.shape[0] for t in res.trajectories)
    mem = empty_memory(len(res.trajectories), steps, 2, 1)
    for t in res.trajectories:
        mem = add_iteration(mem, problem.cost, t.x, t.u, problem.cost.u_ref)
    epi = terminal_epigraph(terminal_hull(mem, problem.goal, prune=False))
    args = (problem.system, problem.cost, problem.state_set, problem.input_set, 3)
    pts, _, mask = (np.asarray(a) for a in mem.flat())
    pts = pts[mask]
    rng = np.random.default_rng(0)
    X0 = jnp.asarray(np.einsum("bk,bkn->bn", rng.dirichlet(np.ones(3), 1000),
                               pts[rng.integers(0, len(pts), (1000, 3))]))
    goal = cln.goal_test(problem.goal, 1e-8)

    import jlmpc_old.costs as oc
    import jlmpc_old.ftocp as of
    import jlmpc_old.sets as os_
    import jlmpc_old.systems as osy

    sys_o = osy.linear_system(np.asarray(problem.system.A), np.asarray(problem.system.B))
    args_o = (sys_o, oc.quadratic_cost(np.eye(2), np.eye(1)), os_.box(-15.0, 15.0, dim=2),
              os_.box(-5.0, 5.0, dim=1), 3)
    epi_o = of.TerminalEpigraph(*epi)

    def setup_old():
        pol, _ = clo.lmpc_policy(po.ConvexLMPC(*args_o), epi_o, backend="jax-ipm")
        return clo.batched_closed_loop(sys_o, pol, 50, goal)

    def setup_new():
        pol, _ = cln.lmpc_policy(ConvexLMPC(*args), epi, backend="jax-ipm")
        return cln.batched_closed_loop(problem.system, pol, 50, goal)

    ab("closed_loop_batch set-up (s)", setup_old, setup_new, 1, rounds, out)
    run_o, run_n = setup_old(), setup_new()
    ab("closed_loop_batch B=1000 run (s)", lambda: run_o(X0), lambda: run_n(X0),
       max(1, reps // 3), rounds, out)


def racing_step(out, reps, rounds):
    import jlmpc_old.racing as ro

    from experiments.bench.racing_step import record_steps
    from jlmpc.racing import RacingConfig, RacingLMPC
    from rollouts.envs import track as trk

    track = trk.get_track("oval")
    cfg = RacingConfig(lateral_accel_max=0.9 * 0.8 * 9.81)
    rec, _ = record_steps(track, cfg, 2)
    old_c = ro.LocalLMPC(cfg, track, backend="osqp", clarabel_fallback=False)
    new_c = RacingLMPC(cfg, track, backend="osqp", clarabel_fallback=False)
    old_c.solve(rec[0]), new_c.solve(rec[0])

    def replay(c, part):
        def run():
            tot = 0.0
            for d in rec:
                sol, _ = c.solve(d)
                tot += sol.time_solve if part == "solve" else sol.time_build + sol.time_solve
            return tot / len(rec)
        return run

    for part in ("solve", "build + solve"):
        to, tn = [], []
        for _ in range(rounds):
            to.append(min(replay(old_c, part)() for _ in range(max(1, reps // 3))))
            tn.append(min(replay(new_c, part)() for _ in range(max(1, reps // 3))))
        o, n = min(to) * 1e3, min(tn) * 1e3
        out.append({"workload": f"racing_step OSQP {part} (ms/step)", "old": o, "new": n,
                    "ratio": n / o, "unit": "ms"})
        print(f"{'racing_step OSQP ' + part + ' (ms/step, mean of ' + str(len(rec)) + ')':58s}"
              f" old {o:10.3f} ms  new {n:10.3f} ms  new/old {n / o:6.3f}", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--only", nargs="*", default=["qp_batch", "host", "closed_loop", "racing"])
    ap.add_argument("--out", default="results/bench/renovation_ab.json")
    args = ap.parse_args(argv)
    try:
        import jlmpc_old  # noqa: F401
    except ImportError:
        sys.exit("renovation_ab: the old library `jlmpc_old` is not importable (module "
                 "docstring: how to build it)")
    out = []
    for key, fn in (("qp_batch", qp_batch), ("host", host_solvers),
                    ("closed_loop", closed_loop_batch), ("racing", racing_step)):
        if key in args.only:
            fn(out, args.reps, args.rounds)
    import os

    env = {k: os.environ.get(k) for k in ("XLA_FLAGS", "OPENBLAS_NUM_THREADS")}
    write_json(Path(args.out), {"benchmark": "renovation_ab", "machine": machine(),
                                "environment": env, "affinity": sorted(os.sched_getaffinity(0)),
                                "reps": args.reps, "rounds": args.rounds, "results": out})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
