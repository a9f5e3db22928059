"""Section 6.6.4: performance improvement. Stage cost 0.1 |x|_O + |u|_KO, the same initial
state at every iteration, iteration 0 from a suboptimal robust controller (a slow LQR gain
whose exact robust tube satisfies the constraints), then 10 robust LMPC iterations with R
roll-outs each. The worst-case realised cost (6.27) per iteration must not increase and
converges (thesis: within 0.7%). Figure 6.7.

Initial state: the thesis writes x0 = -[0, 9.9]; from velocity -9.9 no input |u| <= 1 keeps
the position inside |x1| <= 10 (x1 reaches -9.9 - 8.9 ... after one step), so that state is
infeasible for every controller. We use x0 = [-9.9, 0] (position -9.9 at rest), the state
Table 6.1 converges to, and take the thesis' vector to be transposed.
"""

from __future__ import annotations

import jax
import numpy as np

from experiments import _progress, _robust
from experiments._args import finite_float, positive_int
from experiments._checkpoint import Checkpoint
from experiments._compare import AtMost, Equal, row
from experiments._output import integer_ticks, log_scale, save_figure
from jlmpc.robust.iteration import (
    learn_robust,
    linear_iteration,
    realised_costs,
    robust_linear_gain,
)
from rollouts.disturbances import box_uniform
from rollouts.monte_carlo import bootstrap_interval, exceedance_bound, summary

DESCRIPTION = "Sec. 6.6.4: worst-case realised cost (6.27) over iterations from one x0 (Fig. 6.7)"

THESIS = {"x0_written": [0.0, -9.9], "converged_within": 0.007, "iterations": 10,
          "w_x": 0.1, "w_u": 1.0}


def add_arguments(parser):
    _robust.add_common_arguments(parser, R=1000, iterations=10)
    parser.add_argument("--x0", type=finite_float, nargs=2, default=[-9.9, 0.0])
    parser.add_argument("--T0", type=positive_int, default=120,
                        help="closed-loop steps of the iteration-0 controller")


def _entry(prob, r) -> dict:
    """One iteration's entry of results.json; its realised costs under '_J'."""
    if r.result is None:
        return {"iteration": r.iteration, "x0_status": r.x0_status.name}
    res = r.result
    J = realised_costs(prob, res)
    ok = np.isfinite(J)
    return {"iteration": r.iteration, "lmpc_bound": r.lmpc_value,
            "completed": int(ok.sum()), "failed": int(res.failed.sum()),
            "backup_steps": int(res.backup.sum()),
            "worst_case_cost": float(np.nanmax(J)) if ok.any() else None,
            **_intervals(J),
            "mean_cost": float(np.nanmean(J)) if ok.any() else None,
            "steps_to_O_max": int(res.arrival[ok].max()) if ok.any() else None,
            "lp_rows": r.lp_rows, "lp_vars": r.lp_vars, **_robust.reduction_entry(r),
            "time_closed_loops_s": r.seconds[1], "_J": J}


def _intervals(J) -> dict:
    """(6.27)'s 95% bootstrap interval, the distribution-free exceedance bound of the sampled
    worst case, and the mean's t-interval (rollouts.monte_carlo)."""
    J = np.asarray(J, float)
    J = J[np.isfinite(J)]
    if J.size < 2:
        return {}
    m = summary(J)
    return {"worst_case_ci95": list(bootstrap_interval(J)),
            "worst_case_exceedance_p95": exceedance_bound(J.size),
            "mean_cost_ci95": [m.low, m.high]}


def _overlap(its, increases, ci0) -> str:
    """A note when every increase of (6.27) keeps its 95% bootstrap interval overlapping the
    one of the iteration before (ci0: iteration 0's)."""
    ci = {0: ci0, **{it["iteration"]: it.get("worst_case_ci95") for it in its}}
    inside = [j for j in increases if ci.get(j - 1) and ci.get(j)
              and ci[j][0] <= ci[j - 1][1]]
    if increases and len(inside) == len(increases):
        return "; every increase keeps the two 95% bootstrap intervals overlapping"
    return ""


def _learn(prob, args, x0, key, lifted0, start, save):
    """`learn_robust` from x0 after iteration 0, a line and a bar tick per iteration."""
    box_ = ([-_robust.W_BOUND] * 2, [_robust.W_BOUND] * 2)
    done = 0 if start is None else len(start.iterations)
    with _progress.bar(args, args.iterations, f"ch6-improvement (R={args.R} each)",
                       initial=done) as bar:
        def record(r):
            bar.update()
            if r.result is not None:
                J = realised_costs(prob, r.result)
                _progress.log(f"iteration {r.iteration}: worst {np.nanmax(J):.4f}, mean "
                              f"{np.nanmean(J):.4f}, {r.result.failed.sum()} failed, "
                              f"{r.seconds[1]:.1f} s")

        return learn_robust(prob, args.iterations, key,
                            lambda k: box_uniform(k, *box_, (args.R, args.T)), x0=x0,
                            lifted=[lifted0], executor=args.executor, backend=args.backend,
                            workers=args.workers, callback=record, start=start,
                            checkpoint=save, envelope_rtol=args.envelope_rtol)


def run(args) -> dict:
    ckpt = Checkpoint.open(args, "ch6-improvement")
    if args.quick:
        args.R, args.iterations = min(args.R, 50), min(args.iterations, 3)
    prob = _robust.problem(args, w_x=THESIS["w_x"], w_u=THESIS["w_u"])
    x0 = np.asarray(args.x0, dtype=float)
    K, r_lqr = robust_linear_gain(prob, x0, args.T0)
    key = jax.random.PRNGKey(args.seed)
    box_ = ([-_robust.W_BOUND] * 2, [_robust.W_BOUND] * 2)
    key, k = jax.random.split(key)
    _progress.note(args, f"ch6-improvement: iteration 0 (linear controller), then "
                         f"{args.iterations} iterations of {args.R} closed loops each")
    lifted0, J0, arr0 = ckpt.stage("iteration0", lambda start, save: linear_iteration(
        prob, K, x0, box_uniform(k, *box_, (args.R, args.T0))))
    out = ckpt.stage("learning", lambda start, save: _learn(prob, args, x0, key, lifted0,
                                                            start, save))
    its = [_entry(prob, r) for r in out.iterations]
    worst = [float(J0.max())] + [it["worst_case_cost"] for it in its
                                 if it.get("worst_case_cost") is not None]
    mean = [float(J0.mean())] + [it["mean_cost"] for it in its
                                 if it.get("mean_cost") is not None]
    bounds = [it["lmpc_bound"] for it in its if "lmpc_bound" in it]
    # Theorem 15: J^LMPC(x0) of iteration j bounds every realised cost of iteration j (exact
    # for the true Q^{j-1}; Q~ is a sampled under-estimate, so this can fail)
    above = [it["iteration"] for it in its if it.get("worst_case_cost") is not None
             and it["worst_case_cost"] > it["lmpc_bound"] * (1 + 1e-9)]
    bound_up = [int(j) + 2 for j in np.nonzero(np.diff(bounds) > 1e-9 * np.abs(bounds[:-1]))[0]]
    # with the reduced terminal (--envelope-rtol) the decrease holds up to the certified gap of
    # the terminal iteration j used (built at the end of j - 1; docs/ROBUST.md)
    gap = {it["iteration"] + 1: it.get("envelope_gap", 0.0) for it in its}
    bound_beyond = [j for j in bound_up
                    if bounds[j - 1] - bounds[j - 2] > gap.get(j, 0.0) + 1e-9 * bounds[j - 2]]
    bound_change = float(abs(bounds[-1] - bounds[-2]) / bounds[-1]) if len(bounds) > 1 else None
    w = np.array(worst)
    increases = [int(j) for j in np.nonzero(np.diff(w) > 1e-9 * w[:-1])[0] + 1]
    last_change = float(abs(w[-1] - w[-2]) / w[-1]) if len(w) > 1 else None
    full = args.R == 1000 and len(w) - 1 >= THESIS["iterations"]
    scale = "" if full else (f"; this run: R = {args.R}, {len(w) - 1} iterations (thesis: "
                             f"R = 1000, {THESIS['iterations']})")
    rows = [
        row("worst-case realised cost (6.27), iteration 0 -> last",
            f"{w[0]:.3f} -> {w[-1]:.3f}", note="thesis: decreasing, then converged"),
        row("iterations where (6.27) increased", increases or "none", "none", Equal(),
            "(6.27) here is the sampled worst case of R fresh roll-outs, an estimate with its "
            "own noise, not the exact max over W"
            + _overlap(its, increases, _intervals(J0).get("worst_case_ci95")) + scale),
        row("iterations where J^LMPC(x0) of (6.12) increased by more than the terminal's "
            "certified gap", bound_beyond or "none", "none", Equal(),
            "Theorem 15's bound: " + " -> ".join(f"{b:.4f}" for b in bounds)
            + (f"; increases within the gap (<= {max(gap.values()):.4f}) at {bound_up}"
               if bound_up else "")),
        row("relative change of J^LMPC(x0) at the last iteration", bound_change,
            THESIS["converged_within"], AtMost(), "Theorem 15's quantity" + scale),
        row("iterations where (6.27) exceeded that iteration's J^LMPC(x0)", above or "none",
            "none", Equal(), "Theorem 15: the LMPC value bounds the realised cost; our Q~ "
            "is sampled (an under-estimate of Q), so this is a check, not a guarantee"),
        row("relative change of (6.27) at the last iteration", last_change,
            THESIS["converged_within"], AtMost(),
            "" if last_change is not None and last_change <= THESIS["converged_within"]
            else "not converged to the thesis' 0.7%" + scale),
        row("x0", list(x0), THESIS["x0_written"], Equal(),
            "the thesis' -[0, 9.9] is infeasible for every controller (velocity -9.9 leaves "
            "|x_1| <= 10 in one step); we use [-9.9, 0] (module docstring)"),
    ]
    plot(J0, its, worst, args.out)
    return {"x0": x0, "iteration0_gain": K, "iteration0_lqr_r": r_lqr,
            "worst_case_cost": worst, "mean_cost": mean, "non_increasing": not increases,
            "lmpc_value": bounds, "lmpc_value_non_increasing": not bound_up,
            "lmpc_value_non_increasing_within_gap": not bound_beyond,
            "worst_case_above_lmpc_value": above,
            "iteration0_worst_case_ci95": _intervals(J0).get("worst_case_ci95"),
            "iterations": [{k: v for k, v in it.items() if not k.startswith("_")}
                           for it in its],
            "thesis": THESIS, "comparison": rows}


def plot(J0, its, worst, out):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(np.zeros(len(J0)), J0, ".", color="tab:gray", ms=2, label="realised, per roll-out")
    shown = [np.asarray(J0, float), np.asarray(worst, float)]
    for it in its:
        if "_J" in it:
            J = it["_J"][np.isfinite(it["_J"])]
            shown.append(J)
            ax.plot(np.full(len(J), it["iteration"]), J, ".", color="tab:gray", ms=2)
    ax.plot(range(len(worst)), worst, "o-", color="tab:red", label="worst-case realised (6.27)")
    ci = [(it["iteration"], it["worst_case_cost"], *it["worst_case_ci95"]) for it in its
          if "worst_case_ci95" in it]
    if ci:
        j, w, lo, hi = (np.array(c) for c in zip(*ci))
        ax.errorbar(j, w, yerr=[w - lo, hi - w], fmt="none", color="tab:red", capsize=3,
                    label="(6.27) 95% bootstrap interval")
    bound = [(it["iteration"], it["lmpc_bound"]) for it in its if "lmpc_bound" in it]
    if bound:
        ax.plot(*zip(*bound), "s--", color="tab:blue", ms=4,
                label=r"$J^{\mathrm{LMPC}}(x_0)$ (Theorem 15's bound)")
    ax.set(xlabel="iteration $j$", ylabel="realised cost (6.21)",
           title="Fig. 6.7 analogue: realised cost per iteration")
    v = np.concatenate(shown)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size and v.max() > 10 * v.min():  # a log scale only over more than a decade
        log_scale(ax, "y")
    integer_ticks(ax, "x")
    ax.legend(loc="best")
    save_figure(fig, out, "fig6_7_cost")
