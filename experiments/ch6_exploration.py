"""Section 6.6.3: iterative policy update. Robust LMPC (6.12) on the double integrator (6.26)
for 10 iterations with R = 1000 roll-outs each; every iteration starts from the furthest
feasible state along a = [-1, 0] (6.16); CS~ and Q~ are rebuilt from all roll-outs so far
(6.19), (6.24). Table 6.1 and Figures 6.5-6.6."""

from __future__ import annotations

import jax
import numpy as np

from experiments import _progress, _robust
from experiments._args import nonneg_float, nonneg_int
from experiments._checkpoint import Checkpoint
from experiments._compare import Close, Equal, row
from experiments._output import integer_ticks, save_figure
from jlmpc.robust.batched_loops import batched_closed_loops
from jlmpc.robust.host_loops import host_closed_loops
from jlmpc.robust.iteration import learn_robust, realised_costs, resolve_executor
from jlmpc.solvers import Status
from rollouts.disturbances import box_uniform
from rollouts.monte_carlo import proportion

DESCRIPTION = "Sec. 6.6.3: robust LMPC exploration along a = [-1, 0] (Table 6.1, Figs 6.5-6.6)"

THESIS = {"x0": [-2.00, -5.46, -6.86, -9.35, -9.90, -9.90, -9.90, -9.90, -9.90, -9.90],
          "R": 1000, "iterations": 10, "direction": [-1.0, 0.0]}


def add_arguments(parser):
    _robust.add_common_arguments(parser, R=1000, iterations=10)
    parser.add_argument("--explore-margin", type=nonneg_float, default=1e-6,
                        help="back-off of x0 from the boundary of the domain (6.15)")
    parser.add_argument("--mc-loops", type=nonneg_int, default=10000,
                        help="fresh closed loops at the last iteration (its x0 and LP) for "
                             "the Monte Carlo check of Theorem 14 (0: none)")


def _entry(prob, r, lifted) -> dict:
    """One iteration's entry of results.json (`lifted`: the points stored up to it); the
    arrays for the figures under keys starting with '_'."""
    if r.result is None:
        return {"iteration": r.iteration, "explore_status": r.x0_status.name}
    res = r.result
    J = realised_costs(prob, res)
    completed = (res.arrival >= 0) & ~res.failed
    x, u = res.x, res.u
    fin = np.isfinite(x).all(-1)
    in_X = bool(np.all(np.abs(x[fin]) <= _robust.X_BOUND + 1e-7))
    uf = u[np.isfinite(u).all(-1)]
    in_U = bool(np.all(np.abs(uf) <= _robust.U_BOUND + 1e-7))
    t_x0, t_loops, t_sets = r.seconds
    return {
        "iteration": r.iteration, "x0": r.x0, "explore_status": r.x0_status.name,
        "completed": proportion(completed)._asdict(), "failed": int(res.failed.sum()),
        "backup_steps": int(res.backup.sum()),
        "lp_not_solved": {Status(int(k)).name: int(c) for k, c in
                          zip(*np.unique(res.status[res.backup], return_counts=True))},
        "steps_to_O": {"min": int(res.arrival[completed].min()) if completed.any() else None,
                       "max": int(res.arrival[completed].max()) if completed.any() else None},
        "states_in_X": in_X, "inputs_in_U": in_U,
        "realised_cost": {"max": float(np.nanmax(J)) if completed.any() else None,
                          "mean": float(np.nanmean(J)) if completed.any() else None},
        "steps": int(np.isfinite(u).all(-1).sum()),
        "lp_rows": r.lp_rows, "lp_vars": r.lp_vars, **_robust.reduction_entry(r),
        "stored_points": int(sum(len(v) for _, v in lifted)),
        # the leftmost stored state: from (p, 0), N = 3 steps with |u| <= 1 reach at most
        # p + 3 (nominal), so the next x0 cannot lie left of this minus 3 (plus noise)
        "stored_min_position": float(min(np.min(pts[:, 0]) for pts, _ in lifted))
        if lifted else None,
        "terminal_facets": int(np.asarray(r.updated.h_mask).sum()),
        "q_pieces": int(np.asarray(r.updated.g_mask).sum()),
        "time_explore_s": t_x0, "time_closed_loops_s": t_loops,
        "time_build_sets_s": t_sets,
        "_x": x, "_terminal": r.updated,
    }


def _learn(prob, args, start, save):
    """`learn_robust` along THESIS["direction"], a line and a bar tick per iteration."""
    W = _robust.W_BOUND
    done = 0 if start is None else len(start.iterations)
    with _progress.bar(args, args.iterations, f"ch6-exploration (R={args.R} each)",
                       initial=done) as bar:
        def record(r):
            bar.update()
            if r.result is None:
                return
            completed = (r.result.arrival >= 0) & ~r.result.failed
            _progress.log(f"iteration {r.iteration}: x0 = {r.x0[0]:.3f}, {completed.sum()}/"
                          f"{args.R} completed, closed loops {r.seconds[1]:.1f} s, sets "
                          f"{r.seconds[2]:.2f} s")

        return learn_robust(prob, args.iterations, jax.random.PRNGKey(args.seed),
                            lambda k: box_uniform(k, [-W] * 2, [W] * 2, (args.R, args.T)),
                            direction=THESIS["direction"], margin=args.explore_margin,
                            executor=args.executor, backend=args.backend,
                            workers=args.workers, callback=record, start=start,
                            checkpoint=save, envelope_rtol=args.envelope_rtol)


MC_CHUNK = 1000


def _monte_carlo(prob, args, record, start, save) -> dict:
    """Theorem 14 as a Monte Carlo figure: `--mc-loops` fresh closed loops from the last
    iteration's x0 with its LP (CS~^{j-1}, Q~^{j-1}), in chunks of MC_CHUNK (each one a
    checkpoint), counting violations of X and U, arrivals in O and backup-tree steps."""
    W = _robust.W_BOUND
    total = args.mc_loops
    acc = start or {"done": 0, "x_violations": 0, "u_violations": 0, "arrived": 0,
                    "failed": 0, "backup_steps": 0, "steps": 0, "max_steps_to_O": 0,
                    "not_solved": 0}
    lp = prob.ctrl.lp(record.terminal)
    key = jax.random.fold_in(jax.random.PRNGKey(args.seed), 10_000 + record.iteration)
    with _progress.bar(args, total, "ch6-exploration: Monte Carlo loops", initial=acc["done"],
                       unit="loop") as bar:
        while acc["done"] < total:
            R = min(MC_CHUNK, total - acc["done"])
            ws = box_uniform(jax.random.fold_in(key, acc["done"]), [-W] * 2, [W] * 2,
                             (R, args.T))
            if resolve_executor(args.executor) == "jax":
                hl, _ = batched_closed_loops(prob.ctrl, lp, prob.O, record.x0, ws)
            else:
                hl = host_closed_loops(prob.ctrl, lp, prob.O, record.x0, ws, args.workers)
            arrival = np.where(hl.done.any(1), np.argmax(hl.done, 1), -1)
            fin = np.isfinite(hl.x).all(-1)
            uf = np.isfinite(hl.u).all(-1)
            acc = {**acc, "done": acc["done"] + R,
                   "x_violations": acc["x_violations"] + int(
                       np.sum(np.any(np.abs(hl.x[fin]) > _robust.X_BOUND + 1e-7, axis=-1))),
                   "u_violations": acc["u_violations"] + int(
                       np.sum(np.any(np.abs(hl.u[uf]) > _robust.U_BOUND + 1e-7, axis=-1))),
                   "arrived": acc["arrived"] + int(np.sum(arrival >= 0)),
                   "failed": acc["failed"] + int(np.sum(arrival < 0)),
                   "backup_steps": acc["backup_steps"] + int(hl.backup.sum()),
                   "steps": acc["steps"] + int(uf.sum()),
                   "not_solved": acc["not_solved"] + int(np.sum(
                       (hl.status != int(Status.SOLVED)) & (hl.status != int(Status.NOT_RUN)))),
                   "max_steps_to_O": max(acc["max_steps_to_O"], int(arrival.max()))}
            save(acc)
            bar.update(R)
    return acc


def run(args) -> dict:
    ckpt = Checkpoint.open(args, "ch6-exploration")
    if args.quick:
        args.R, args.iterations = min(args.R, 100), min(args.iterations, 3)
        args.mc_loops = min(args.mc_loops, 200)
    prob = _robust.problem(args)
    _progress.note(args, f"ch6-exploration: {args.iterations} iterations of {args.R} closed "
                         "loops each")
    out = ckpt.stage("learning", lambda start, save: _learn(prob, args, start, save))
    last = next((r for r in reversed(out.iterations) if r.result is not None), None)
    mc = None
    if args.mc_loops and last is not None:
        mc = ckpt.stage("montecarlo", lambda start, save: _monte_carlo(prob, args, last,
                                                                         start, save))
    its, lifted = [], []
    for r in out.iterations:
        if r.result is not None and r.result.lifted is not None:
            lifted.append(r.result.lifted)
        its.append(_entry(prob, r, lifted))
    rows = []
    x0s = [it["x0"] for it in its if "x0" in it]
    for j, x0 in enumerate(x0s, start=1):
        thesis = THESIS["x0"][j - 1] if j <= len(THESIS["x0"]) else None
        note = f"R={args.R}" + ("" if args.R == THESIS["R"] else " (thesis 1000)")
        if j == 2 and thesis is not None and abs(float(x0[0]) - thesis) > 0.02:
            note += ("; CS~^1 (loops from x0^1 moving right) holds no state left of about "
                     "-2.1, so with |u| <= 1 and N = 3 no x0 left of about -5.1 is feasible; "
                     "the thesis' -5.46 needs a larger CS~^1 (docs/ROBUST.md)")
        elif thesis is not None and abs(float(x0[0]) - thesis) > 0.02:
            note += "; x0^j follows from CS~^{j-1}, so an earlier difference carries on"
        rows.append(row(f"x0^{j} (position)", round(float(x0[0]), 3), thesis,
                        Close(atol=0.02), note))
    in_xu = all(it.get("states_in_X", False) and it.get("inputs_in_U", False) for it in its)
    rows.append(row("every sampled closed loop in X and U", in_xu, True, Equal(),
                    "" if in_xu else "a sampled closed loop left X or U"))
    rows.append(row("closed loops stopped (LP not solved, no backup input)",
                    sum(it.get("failed", 0) for it in its),
                    note="CS~ is an inner approximation, not invariant (6.20)"))
    rows.append(row("steps on the shifted-tree backup (LP not SOLVED)",
                    sum(it.get("backup_steps", 0) for it in its),
                    note=f"of {sum(it.get('steps', 0) for it in its)} steps"))
    if mc is not None:
        mc = {**mc, "iteration": last.iteration, "x0": last.x0}
        rows.append(row(f"Monte Carlo at iteration {last.iteration}: violations of X / U in "
                        f"{mc['done']} fresh loops", (mc["x_violations"], mc["u_violations"]),
                        (0, 0), Equal(), "Theorem 14 (robust constraint satisfaction)"))
        rows.append(row("Monte Carlo: loops that reached O", mc["arrived"], mc["done"], Equal(),
                        f"{mc['backup_steps']} backup-tree steps, {mc['not_solved']} LPs not "
                        f"SOLVED of {mc['steps']} steps; at most {mc['max_steps_to_O']} steps"))
    plot(its, args.out)
    clean = [{k: v for k, v in it.items() if not k.startswith("_")} for it in its]
    return {"x0": x0s, "iterations": clean, "monte_carlo": mc, "thesis": THESIS,
            "comparison": rows,
            "config": {"R": args.R, "iterations": args.iterations,
                       "envelope_rtol": args.envelope_rtol, "mc_loops": args.mc_loops}}


def plot(its, out):
    import matplotlib.pyplot as plt

    done = [it for it in its if "_x" in it]
    if not done:
        return
    pick = [it for it in done if it["iteration"] in (2, 4, 8)] or done[-1:]
    fig, axes = plt.subplots(1, len(pick), figsize=(5 * len(pick), 4), squeeze=False,
                             layout="constrained")
    for ax, it in zip(axes[0], pick):
        x = it["_x"]
        for r in range(min(len(x), 1000)):
            ok = np.isfinite(x[r]).all(-1)
            ax.plot(x[r, ok, 0], x[r, ok, 1], lw=0.3, color="tab:blue", alpha=0.3,
                    label="closed loops" if r == 0 else None)
        ax.plot(*it["x0"], "ko", label=f"$x_0^{{{it['iteration']}}}$")
        ax.set(title=f"iteration $j$ = {it['iteration']}", xlabel="$x_1$", ylabel="$x_2$",
               xlim=(-10.5, 1), ylim=(-1, 4))
        ax.legend(loc="upper left", fontsize=8)
    fig.suptitle("Fig. 6.5 analogue: closed loops from $x_0^j$")
    save_figure(fig, out, "fig6_5_closed_loops")
    fig, axes = plt.subplots(1, len(pick), figsize=(5 * len(pick), 4), squeeze=False,
                             layout="constrained")
    for ax, it in zip(axes[0], pick):
        X1, X2, V = _robust.terminal_value_grid(it["_terminal"], (10.0, 4.0))
        cs = ax.contourf(X1, X2, V, levels=20)
        fig.colorbar(cs, ax=ax, label=r"$\tilde{Q}^j(x)$")
        ax.set(title=rf"$\tilde{{Q}}^j$ after iteration $j$ = {it['iteration']}",
               xlabel="$x_1$", ylabel="$x_2$")
    fig.suptitle("Fig. 6.6 analogue: approximated value function")
    save_figure(fig, out, "fig6_6_value_function")
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(range(1, len(done) + 1), [it["x0"][0] for it in done], "o-", label="ours")
    ax.plot(range(1, len(THESIS["x0"]) + 1), THESIS["x0"], "s--", label="thesis Table 6.1")
    ax.set(xlabel="iteration $j$", ylabel="position $x_1$ of $x_0^j$",
           title="Table 6.1: initial states (6.16)")
    integer_ticks(ax, "x")
    ax.legend(loc="best")
    save_figure(fig, out, "table6_1_initial_states")
