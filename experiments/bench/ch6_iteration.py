"""One ch6-exploration learning iteration at a given iteration's data: R closed loops of the
robust LMPC (6.12) and the rebuild of CS~ (6.19) / Q~ (6.24), on the double integrator (6.26).

The data before the measured iteration (the lifted points of iterations 1..j-1) come from
`--data FILE.npz` (written by `--save-data`), from a ch6-exploration run's checkpoint
(`--from-checkpoint results/ch6-exploration`), or are made here by running the iterations.
Measured in one process, on the same LP, x0 and disturbances:

- `jax`: the batched engine (`batched_closed_loops`: one interior-point solve per step over
  the unfinished loops; the host re-solves what the device does not), first call (with
  compilation) and warm;
- `host`: `host_closed_loops` over `--host-workers` CPU processes (DAQP, then Clarabel);
- `osqp_serial` / `daqp_serial`: one closed loop at a time, one solve per step (persistent
  solver), on `--baseline-loops` loops, per loop and extrapolated to R (stated as such);
- `rebuild`: CS~/Q~ from all stored points plus this iteration's (hyperplane fits (6.22),
  qhull, the reduction of jlmpc/robust/reduction.py).

Ratios: host / jax (warm), OSQP extrapolated / jax, and the same for the whole iteration
(closed loops + rebuild).

    python -m experiments.bench.ch6_iteration --from-checkpoint results/ch6-exploration \\
        --iteration 10 --save-data .gpu-data/ch6_lifted.npz --out results/bench/ch6_it10.json
    python -m experiments.bench.ch6_iteration --data .gpu-data/ch6_lifted.npz --iteration 10
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from experiments import _robust  # noqa: E402
from experiments._output import write_json  # noqa: E402
from experiments.bench._machine import machine  # noqa: E402
from jlmpc.robust.batched_loops import LOOP_IPM, batched_closed_loops  # noqa: E402
from jlmpc.robust.host_loops import host_closed_loops  # noqa: E402
from jlmpc.robust.iteration import (  # noqa: E402
    learn_robust,
    reduced_terminal,
)
from jlmpc.robust.sample_based import RolloutData, sample_based_sets  # noqa: E402
from jlmpc.solvers import DAQP, DAQPSettings, Status, init, solve  # noqa: E402
from rollouts.disturbances import box_uniform  # noqa: E402


def serial_loops(backend, ctrl, lp, O, x0, ws):
    """One closed loop at a time, one persistent solver: (seconds, statuses seen)."""
    from jlmpc.polytopes import as_h

    H, h = as_h(O)
    P, q, A, l, u = (np.array(a, dtype=float) for a in lp)
    state = init(backend, P, A)
    n = ctrl.n
    seen = {}
    t0 = time.perf_counter()
    for w in np.asarray(ws):
        x = np.asarray(x0, float).copy()
        for wt in w:
            if np.all(H @ x <= h + 1e-9):
                break
            l[:n], u[:n] = x, x
            res = solve(state, q, l, u)
            name = Status(int(res.status)).name
            seen[name] = seen.get(name, 0) + 1
            if res.status not in (Status.SOLVED, Status.SOLVED_INACCURATE):
                break
            x = ctrl.A @ x + ctrl.B @ np.asarray(res.x[n:n + ctrl.m]) + wt
    return time.perf_counter() - t0, seen


def add_lp_arguments(p, iteration: int) -> None:
    """The arguments of the measured LP (this bench, `ch6_lp_solvers.py`, `ipm_forms.py`): the
    problem's (`_robust`), the iteration j and where its stored points come from (--data from
    --save-data, --from-checkpoint, else a learning run)."""
    _robust.add_common_arguments(p, R=1000)
    p.add_argument("--iteration", type=int, default=iteration, help="the measured iteration j")
    p.add_argument("--data", type=Path, default=None)
    p.add_argument("--from-checkpoint", type=Path, default=None)


def load_lifted(args, prob, box):
    """The lifted points of iterations 1..iteration-1 (see the module doc)."""
    j = args.iteration - 1
    if args.data is not None:
        with np.load(args.data) as z:
            k = len([f for f in z.files if f.startswith("p")])
            lifted = [(z[f"p{i}"], z[f"v{i}"]) for i in range(k)]
    elif args.from_checkpoint is not None:
        from experiments._checkpoint import load_stage

        got = load_stage(Path(args.from_checkpoint) / "checkpoint", "learning")
        if got is None:
            raise SystemExit(f"ch6_iteration: no learning stage in {args.from_checkpoint}")
        lifted = [(np.asarray(p), np.asarray(v)) for p, v in got[0].lifted]
    else:
        out = learn_robust(prob, j, jax.random.PRNGKey(args.seed),
                           lambda k: box_uniform(k, *box, (args.R, args.T)),
                           direction=[-1.0, 0.0], margin=1e-6,
                           workers=getattr(args, "host_workers", None),
                           envelope_rtol=args.envelope_rtol)
        lifted = list(out.lifted)
    if len(lifted) < j:
        raise SystemExit(f"ch6_iteration: {len(lifted)} stored iterations, {j} needed for "
                         f"--iteration {args.iteration}")
    return lifted[:j]


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


#: the batched engine's settings that --engine-variants measures beside LOOP_IPM's
VARIANTS = {"blocked": {"blocked_factor": True}, "inverse": {"inverse_factor": True},
            "refine2": {"refine_iters": 2}, "refine0": {"refine_iters": 0}}


def _arrival(done):
    return np.where(done.any(1), np.argmax(done, 1), -1)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lp_arguments(p, iteration=1)
    p.add_argument("--save-data", type=Path, default=None)
    p.add_argument("--host-workers", type=int, default=os.cpu_count())
    p.add_argument("--baseline-loops", type=int, default=20)
    p.add_argument("--skip-baselines", action="store_true")
    p.add_argument("--no-host", action="store_true", help="skip the host executor")
    p.add_argument("--no-jax", action="store_true", help="skip the batched engine")
    p.add_argument("--ipm-compact", action="store_true",
                   help="the batched engine's interior point with compaction (IPMSettings)")
    p.add_argument("--ipm-refine", type=int, default=LOOP_IPM.refine_iters,
                   help="its refinement steps per Newton solve")
    p.add_argument("--ipm-inverse", action="store_true",
                   help="its Newton solves by the inverted Cholesky factor "
                        "(IPMSettings(inverse_factor=True))")
    p.add_argument("--ipm-blocked", action="store_true",
                   help="its factor inverse by 8 x 8 blocks (IPMSettings(blocked_factor=True))")
    p.add_argument("--engine-variants", nargs="*", default=[], choices=sorted(VARIANTS),
                   help="more batched-engine settings measured in the same process, each "
                        "against the same host run")
    p.add_argument("--out", type=Path, default=Path("results/bench/ch6_iteration.json"))
    args = p.parse_args(argv)
    prob = _robust.problem(args)
    box = ([-_robust.W_BOUND] * 2, [_robust.W_BOUND] * 2)
    lifted = load_lifted(args, prob, box) if args.iteration > 1 else []
    if args.save_data is not None:
        args.save_data.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.save_data, **{f"{c}{i}": a for i, pv in enumerate(lifted)
                                               for c, a in zip("pv", pv)})
    from jlmpc.terminals import polyhedral_terminal

    terminal, red = reduced_terminal(lifted, args.envelope_rtol) if lifted else (
        polyhedral_terminal(prob.O), None)
    lp = prob.ctrl.lp(terminal)
    x0, _ = prob.ctrl.explore(lp, [-1.0, 0.0], 1e-6)
    key = jax.random.fold_in(jax.random.PRNGKey(args.seed), 1000 + args.iteration)
    ws = np.asarray(box_uniform(key, *box, (args.R, args.T)))
    out = {"benchmark": "ch6_iteration", "machine": machine(),
           "config": {"R": args.R, "iteration": args.iteration, "N": args.N,
                      "host_workers": args.host_workers, "envelope_rtol": args.envelope_rtol,
                      "lp_rows": int(lp.A.shape[0]), "lp_variables": int(lp.A.shape[1]),
                      "stored_points": int(sum(len(v) for _, v in lifted)),
                      "envelope_gap": None if red is None else red.gap},
           "x0": x0}
    ref = None
    if not args.no_jax:
        settings = dataclasses.replace(LOOP_IPM, compact=args.ipm_compact,
                                       refine_iters=args.ipm_refine,
                                       inverse_factor=args.ipm_inverse,
                                       blocked_factor=args.ipm_blocked)
        (jl, js), first = _timed(lambda: batched_closed_loops(prob.ctrl, lp, prob.O, x0, ws,
                                                              settings=settings))
        (jl, js), warm = _timed(lambda: batched_closed_loops(prob.ctrl, lp, prob.O, x0, ws,
                                                             settings=settings))
        ref = jl
        out["jax"] = {"settings": repr(settings), "first_call_s": first, "warm_s": warm,
                      "lps": js.lps,
                      "batched_solves": js.batched_solves, "solve_s": js.solve_seconds,
                      "fallbacks": js.fallbacks, "device_failures": js.device_failures,
                      "max_ipm_iterations": js.max_iterations,
                      "statuses": _counts(jl.status), "backup_steps": int(jl.backup.sum()),
                      "arrived": int(np.sum(_arrival(jl.done) >= 0))}
        print(f"jax: first {first:.2f} s, warm {warm:.2f} s, {js.lps} LPs in "
              f"{js.batched_solves} batched solves, {js.fallbacks} host fallbacks", flush=True)
        out["jax_variants"] = {}
        for name in args.engine_variants:
            s_ = dataclasses.replace(settings, **VARIANTS[name])
            run_ = functools.partial(batched_closed_loops, prob.ctrl, lp, prob.O, x0, ws,
                                     settings=s_)
            (vl, vs), vfirst = _timed(run_)
            (vl, vs), vwarm = _timed(run_)
            out["jax_variants"][name] = {
                "settings": repr(s_), "first_call_s": vfirst, "warm_s": vwarm, "lps": vs.lps,
                "solve_s": vs.solve_seconds, "fallbacks": vs.fallbacks,
                "max_ipm_iterations": vs.max_iterations,
                "statuses": _counts(vl.status), "backup_steps": int(vl.backup.sum()),
                "same_arrival_as_jax": int(np.sum(_arrival(vl.done) == _arrival(jl.done)))}
            print(f"jax {name}: first {vfirst:.2f} s, warm {vwarm:.2f} s, {vs.lps} LPs",
                  flush=True)
    if not args.no_host:
        hl, ht = _timed(lambda: host_closed_loops(prob.ctrl, lp, prob.O, x0, ws,
                                                  args.host_workers))
        out["host"] = {"closed_loops_s": ht, "statuses": _counts(hl.status),
                       "backup_steps": int(hl.backup.sum()),
                       "arrived": int(np.sum(_arrival(hl.done) >= 0))}
        print(f"host ({args.host_workers} processes): {ht:.2f} s", flush=True)
        if ref is not None:
            a, b = _arrival(ref.done), _arrival(hl.done)
            out["agreement"] = {"same_arrival": int(np.sum(a == b)), "loops": args.R,
                                "first_lp_value_max_rel_diff": float(np.nanmax(
                                    np.abs(ref.obj[:, 0] - hl.obj[:, 0])
                                    / np.maximum(1.0, np.abs(hl.obj[:, 0]))))}
            out["speedup_jax_vs_host"] = ht / out["jax"]["warm_s"]
            for v in out.get("jax_variants", {}).values():
                v["speedup_vs_host"] = ht / v["warm_s"]
        ref = ref if ref is not None else hl
    if ref is None:                          # --no-jax --no-host: the data alone (--save-data)
        write_json(args.out, out)
        return
    # the rebuild of CS~/Q~ with this iteration's loops (what closes the iteration)
    arr = _arrival(ref.done)
    ok = arr >= 0
    valid = (np.arange(ref.done.shape[1])[None] <= arr[:, None]) & ok[:, None]
    data = RolloutData(np.where(valid[..., None], ref.x, 0.0),
                       np.where(np.isfinite(ref.u), ref.u, 0.0), valid)

    def rebuild():
        pts, vals, _ = sample_based_sets(prob.stage_cost, data, prob.O_vertices)
        return reduced_terminal([*lifted, (pts, vals)], args.envelope_rtol)

    rebuild()                                               # compiles the hyperplane fit
    (new_terminal, _), rt = _timed(rebuild)
    out["rebuild_s"] = rt
    out["cs_facets"] = int(np.asarray(new_terminal.h_mask).sum())
    out["q_pieces"] = int(np.asarray(new_terminal.g_mask).sum())
    if "jax" in out:
        out["jax"]["iteration_s"] = out["jax"]["warm_s"] + rt
    if "host" in out:
        out["host"]["iteration_s"] = out["host"]["closed_loops_s"] + rt
    if not args.skip_baselines:
        nb = min(args.baseline_loops, args.R)
        for name, backend in (("osqp_serial", "osqp"),
                              ("daqp_serial", DAQP(DAQPSettings(iter_limit=2000)))):
            s, seen = serial_loops(backend, prob.ctrl, lp, prob.O, x0, ws[:nb])
            out[name] = {"loops": nb, "per_loop_s": s / nb,
                         "extrapolated_R_s": s / nb * args.R, "statuses": seen}
        base = out["osqp_serial"]["extrapolated_R_s"]
        for eng in ("jax", "host"):
            if eng in out:
                key_ = "warm_s" if eng == "jax" else "closed_loops_s"
                out[f"speedup_{eng}_vs_osqp_serial"] = base / out[eng][key_]
    write_json(args.out, out)
    for k_, v in out.items():
        if k_ != "machine":
            print(f"{k_}: {v}")


def _counts(status):
    s = np.asarray(status)
    s = s[s != int(Status.NOT_RUN)]
    return {Status(int(k)).name: int(c) for k, c in zip(*np.unique(s, return_counts=True))}


if __name__ == "__main__":
    main()
