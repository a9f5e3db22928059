"""Section 6.6.5: the parking problem (Bertsekas 2018, Sec. 3) with expected cost. Iteration 0
drives to the garage (cost C); R roll-outs per iteration; the sample-based Q~ of Section 6.5
with the empirical mean in (6.22); the horizon-1 LMPC with expectation over availability.
Compares the converged LMPC policy with the DP-optimal one (Figure 6.8) and records the data
points processed and kept (Figure 6.9). See docs/PARKING.md."""

from __future__ import annotations

import time

import jax
import numpy as np

from experiments import _progress
from experiments._args import nonneg_int, positive_float, positive_int, probability
from experiments._checkpoint import Checkpoint
from experiments._compare import Equal, Holds, row
from experiments._output import integer_ticks, save_figure
from jlmpc.robust.parking import (
    UNIONS,
    ParkingProblem,
    converged_iteration,
    decision_margins,
    evaluate_policy,
    optimal_policy,
    run_lmpc,
    threshold_of,
)

DESCRIPTION = "Sec. 6.6.5: LMPC on Bertsekas' parking problem vs DP (Figs 6.8-6.9)"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)

THESIS = {"R": 1000, "C": 100.0, "lmpc_equals_optimal": True}


def add_arguments(parser):
    parser.add_argument("--n", type=positive_int, default=199,
                        help="spaces s = 1..n+1 (default 199: 200 spaces), garage s = 0")
    parser.add_argument("--p", type=probability, default=0.05, help="probability a space is free")
    parser.add_argument("--C", type=positive_float, default=100.0, help="garage fee")
    parser.add_argument("--R", type=positive_int, default=1000, help="roll-outs per iteration")
    parser.add_argument("--iterations", type=positive_int, default=20,
                        help="LMPC iterations after 0")
    parser.add_argument("--union", choices=UNIONS, default="min",
                        help="min: (6.24)'s union over iterations; current: on-policy Q~")
    parser.add_argument("--seed", type=nonneg_int, default=0)
    parser.add_argument("--seeds", type=positive_int, default=20,
                        help="seeds of the robustness study (seed, seed+1, ...); 0: none")
    parser.add_argument("--quick", action="store_true", help="10 iterations, 5 study seeds")


def _summary(prob, recs, opt_park):
    last = recs[-1]
    same = [bool(np.array_equal(r.park[1:], opt_park[1:])) for r in recs]
    first = next((r.iteration for r, s in zip(recs, same) if s), None)
    return {"thresholds": [r.threshold for r in recs], "equals_dp": same[-1],
            "first_dp_iteration": first, "converged_iteration": converged_iteration(recs),
            "final_threshold": last.threshold, "exact_cost": last.exact_cost,
            "q_start": last.q_start, "mean_cost_last": last.mean_cost}


def run(args) -> dict:
    ckpt = Checkpoint.open(args, "ch6-parking")
    if args.quick:
        args.iterations, args.seeds = min(args.iterations, 10), min(args.seeds, 5)
    prob = ParkingProblem(args.n, args.p, args.C)
    opt_park, opt = optimal_policy(prob)
    s_star = threshold_of(opt_park)
    margins = decision_margins(prob, opt)
    n_runs = len(UNIONS) * max(1, args.seeds)
    _progress.note(args, f"ch6-parking: {n_runs} LMPC runs of {args.iterations + 1} iterations "
                         f"({args.R} drivers each)")
    bar = _progress.bar(args, n_runs, "ch6-parking", unit="run")

    def lmpc(k, u):
        """run_lmpc for seed args.seed + k, union u: one checkpoint stage."""
        recs = ckpt.stage(f"seed{k}-{u}", lambda start, save: run_lmpc(
            prob, jax.random.PRNGKey(args.seed + k), args.R, args.iterations, u, start=start,
            checkpoint=save))
        bar.update()
        return recs

    t0 = time.perf_counter()
    runs = {u: lmpc(0, u) for u in UNIONS}
    t1 = time.perf_counter()
    main = runs[args.union]
    last = main[-1]
    summ = {u: _summary(prob, r, opt_park) for u, r in runs.items()}
    study = {u: [summ[u]] if args.seeds else [] for u in UNIONS}
    for k in range(1, args.seeds):
        for u in UNIONS:
            study[u].append(_summary(prob, lmpc(k, u), opt_park))
    bar.close()
    t2 = time.perf_counter()
    # the noise at the threshold: SE of the realised cost-to-go from arrival at s* under pi*
    se_last = last.std_cost / np.sqrt(args.R)
    near = {int(s): float(margins[s]) for s in (s_star, s_star + 1) if 1 <= s <= prob.n + 1}
    why = ("" if last.threshold == s_star else
           f"final threshold {last.threshold} vs s*={s_star}: DP margins A(s-1)-s at s*, s*+1 = "
           f"{', '.join(f'{v:+.3f}' for v in near.values())} vs SE ~{se_last:.2f} per 1000 "
           "drivers: the sampled Q~ cannot resolve the optimum's margin")
    few = last.q_points <= 0.01 * last.processed_total
    rows = [
        row("DP-optimal threshold s* (park at first free s <= s*)", s_star,
            note=f"n+1={prob.n + 1} spaces, p={prob.p}, C={prob.C}"),
        row("DP optimal expected cost", float(opt.arrive[-1])),
        row(f"LMPC ({args.union}) policy after {args.iterations} it. equals DP",
            summ[args.union]["equals_dp"], THESIS["lmpc_equals_optimal"], Equal(),
            f"seed {args.seed}, R={args.R}" + (f"; {why}" if why else "")),
        row("LMPC final threshold", last.threshold, note=why),
        row("first iteration whose policy equals DP", summ[args.union]["first_dp_iteration"]),
        row("iteration from which the policy no longer changes",
            summ[args.union]["converged_iteration"]),
        row("exact expected cost of the final LMPC policy", last.exact_cost,
            note=f"gap to DP {last.exact_cost - float(opt.arrive[-1]):.4f}"),
        row("LMPC estimate Q~ at the start", last.q_start,
            note="union=min biases low (min of noisy means)" if args.union == "min" else ""),
        row("realised mean cost, last iteration", last.mean_cost,
            note=f"+- {1.96 * se_last:.2f} (95%)"),
        row("data points processed (all iterations)", last.processed_total),
        row("data points defining Q~ / statistics stored",
            [last.q_points, last.stored_statistics], "significantly lower",
            Holds(few, "points defining Q~ <= 1% of the data points processed"),
            "" if few else "Q~ keeps more than 1% of the data"),
    ]
    other = [u for u in UNIONS if u != args.union][0]
    rows.append(row(f"same seed, union={other}: equals DP / final threshold",
                    [summ[other]["equals_dp"], summ[other]["final_threshold"]],
                    note=f"Q~ start {summ[other]['q_start']:.3f}"))
    if args.seeds:
        for u in UNIONS:
            ok = sum(s["equals_dp"] for s in study[u])
            gaps = [s["exact_cost"] - float(opt.arrive[-1]) for s in study[u]]
            rows.append(row(f"seeds {args.seed}..{args.seed + args.seeds - 1}, union={u}: "
                            "final policy = DP", f"{ok}/{len(study[u])}",
                            note=f"max cost gap {max(gaps):.4f}; mean Q~ start "
                                 f"{np.mean([s['q_start'] for s in study[u]]):.3f}"))
    plot(prob, main, opt_park, opt, args.out)
    its = [{"iteration": r.iteration, "threshold": r.threshold, "mean_cost": r.mean_cost,
            "std_cost": r.std_cost, "exact_cost": r.exact_cost, "processed": r.processed,
            "processed_total": r.processed_total, "stored_statistics": r.stored_statistics,
            "q_points": r.q_points, "q_start": r.q_start} for r in main]
    return {"comparison": rows, "iterations": its, "dp": {
                "threshold": s_star, "cost": float(opt.arrive[-1]),
                "value_free": opt.free, "value_occupied": opt.occupied,
                "margin_at_threshold": near},
            "lmpc": {"Q_free": last.Q[:, 1], "Q_occupied": last.Q[:, 0],
                     "park": last.park, **summ[args.union]},
            "unions_same_seed": summ, "seed_study": study, "thesis": THESIS,
            "time_s": {"lmpc_runs": t1 - t0, "seed_study": t2 - t1},
            "config": {"n": prob.n, "p": prob.p, "C": prob.C, "R": args.R,
                       "iterations": args.iterations}}


def plot(prob, recs, opt_park, opt, out):
    import matplotlib.pyplot as plt

    s = np.arange(prob.S1)
    last = recs[-1]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
    a1.step(s[1:], opt_park[1:].astype(int), where="mid", lw=3, alpha=0.5, label="DP optimal")
    a1.step(s[1:], last.park[1:].astype(int), where="mid", ls="--", color="k",
            label=f"LMPC, iteration {last.iteration}")
    a1.set(xlabel="space $s$", ylabel="park if free (1) / go on (0)", title="policy")
    a1.set(yticks=[0, 1], ylim=(-0.1, 1.1))
    a1.legend(loc="best")
    ev = evaluate_policy(prob, last.park)
    a2.plot(s[1:], opt.free[1:], lw=3, alpha=0.5, label=r"DP $V^*(s, \mathrm{free})$")
    a2.plot(s[1:], opt.occupied[1:], lw=3, alpha=0.5, label=r"DP $V^*(s, \mathrm{occupied})$")
    a2.plot(s[1:], last.Q[1:, 1], "k.", ms=3, label=r"LMPC $\tilde{Q}(s, \mathrm{free})$")
    a2.plot(s[1:], last.Q[1:, 0], "r.", ms=3, label=r"LMPC $\tilde{Q}(s, \mathrm{occupied})$")
    a2.plot(s[1:], ev.occupied[1:], "r:", lw=1, label="exact value of LMPC policy (occ.)")
    a2.axhline(prob.C, color="0.5", lw=0.8, ls="--", label=f"garage fee $C$ = {prob.C:g}")
    a2.set(xlabel="space $s$", ylabel="expected cost-to-go", title="value", ylim=(0, prob.C + 5))
    a2.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    for ax in (a1, a2):
        integer_ticks(ax, "x")  # spaces are numbered
    fig.suptitle("Fig. 6.8 analogue: LMPC and DP-optimal parking policies")
    save_figure(fig, out, "fig6_8_policy_value")
    fig, ax = plt.subplots(figsize=(6, 4))
    j = [r.iteration for r in recs]
    ax.semilogy(j, [r.processed_total for r in recs], "o-", label="data points processed")
    ax.semilogy(j, [r.stored_statistics for r in recs], "s-",
                label="statistics stored (cell, policy class)")
    ax.semilogy(j, [r.q_points for r in recs], "^-", label=r"values defining $\tilde{Q}$")
    ax.set(xlabel="iteration $j$", ylabel="count",
           title="Fig. 6.9 analogue: data points per iteration")
    integer_ticks(ax, "x")
    ax.legend(loc="best")
    save_figure(fig, out, "fig6_9_data_points")
