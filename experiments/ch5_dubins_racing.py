"""Section 5.6.3: minimum-time Dubins car racing (5.26)-(5.27) on a curve of radius 10,
dt = 0.5, e_max = 2, N = 4, with the relaxed time-varying LMPC, P in {15, 25, 50, 200},
i in {1, 3, 4, 10} (Figures 5.12-5.14), and the sampling check of Assumption 6 on the
stored closed loops of iterations 3, 5 and 10 of the P = 15 run (Figures 5.15-5.17)."""

from __future__ import annotations

import numpy as np

from experiments import _progress
from experiments._args import positive_int
from experiments._ch5 import common_rows, run_configs, summary
from experiments._ch5_figures import bound_lines, plot_step_time, plot_steps
from experiments._checkpoint import Checkpoint
from experiments._compare import Close, Equal, row
from experiments._output import integer_ticks, save_figure
from jlmpc.examples import RACING_R, dubins_racing, racing_first_trajectory
from jlmpc.timevarying import goal_vertices
from jlmpc.timevarying.assumptions import sample_assumption6

DESCRIPTION = ("Ch. 5.6.3: Dubins car racing, relaxed time-varying LMPC + Assumption 6 "
               "(Fig. 5.12-5.17)")
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)
CONFIGS = [(15, 1), (25, 3), (50, 4), (200, 10)]
CHECK_ITERATIONS = (3, 5, 10)
THESIS = {"converged_steps": 16, "first_s_end": 18.19, "e_max": 2.0,
          "assumption6_fraction": 1.0}


def add_arguments(parser):
    parser.add_argument("--quick", action="store_true",
                        help="2 configurations, 10^4 samples per Assumption 6 check")
    parser.add_argument("--iterations", type=positive_int, default=10)
    parser.add_argument("--samples", type=positive_int, default=100_000)


def to_xy(x, R=RACING_R):
    """(s, e) on the curve of radius R (centre (0, R), start at the origin heading +x;
    e > 0 towards the centre) to the plane."""
    s, e = np.asarray(x)[:, 0], np.asarray(x)[:, 1]
    a = s / R
    return np.stack([(R - e) * np.sin(a), R - (R - e) * np.cos(a)], axis=1)


FINISH_S = (18.19, 18.69)  # (5.27): the finish line's s interval
E_MAX = 2.0  # lane half width


def _plots(runs, first, checks, out):
    import matplotlib.pyplot as plt

    plot_steps(runs, out, "fig5_12_iteration_steps", "Fig. 5.12 analogue: Dubins car racing",
               thesis_steps=THESIS["converged_steps"], thesis_figure="Fig. 5.12")
    plot_step_time(runs, out, "time_per_step", "Relaxed LMPC, time per step")
    fig, ax = plt.subplots(figsize=(5, 5))
    th = np.linspace(0, 2.2, 200)
    for e in (-E_MAX, E_MAX):
        xy = to_xy(np.stack([th * RACING_R, np.full_like(th, e)], 1))
        ax.plot(xy[:, 0], xy[:, 1], "k-", lw=1, label="road boundary $|e| = 2$" if e > 0 else None)
    fin = to_xy(np.array([[FINISH_S[0], -E_MAX], [FINISH_S[0], E_MAX]]))
    ax.plot(fin[:, 0], fin[:, 1], "--", color="tab:green", lw=1.5,
            label=f"finish line $s$ = {FINISH_S[0]} (5.27)")
    xy = to_xy(first[0])
    ax.plot(xy[:, 0], xy[:, 1], "k.", ms=3, label="first feasible")
    for r in runs:
        xy = to_xy(r["x_final"])
        ax.plot(xy[:, 0], xy[:, 1], "o-", ms=3, label=f"P={r['P']}, i={r['i']}")
    ax.set_aspect("equal")
    ax.set_xlabel("global $X$")
    ax.set_ylabel("global $Y$")
    ax.set_title("Fig. 5.13 analogue: trajectories at convergence")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    save_figure(fig, out, "fig5_13_trajectories")
    fig, axs = plt.subplots(2, 1, figsize=(5, 5), sharex=True)
    for r in runs:
        u = np.asarray(r["u_final"])
        axs[0].step(range(len(u)), u[:, 1], where="post", label=f"P={r['P']}, i={r['i']}")
        axs[1].step(range(len(u)), u[:, 0], where="post")
    bound_lines(axs[0], 1.0, "a")
    bound_lines(axs[1], 2.0, r"\theta")
    axs[0].set_ylabel("acceleration $a$")
    axs[1].set_ylabel(r"heading $\theta$ [rad]")
    axs[1].set_xlabel("time step $t$")
    integer_ticks(axs[1], "x")
    axs[0].set_title("Fig. 5.14 analogue: inputs at convergence")
    axs[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    axs[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    save_figure(fig, out, "fig5_14_inputs")
    for fig_no, (j, (x, res)) in zip((15, 16, 17), checks.items()):
        fig, ax = plt.subplots(figsize=(5, 3.5))
        pts = res.samples[:5000]
        ok = res.holds[:5000]
        ax.plot(pts[ok, 0], pts[ok, 1], "x", color="tab:red", ms=2, label="tested, holds")
        if np.any(~res.holds):
            bad = res.samples[~res.holds]
            ax.plot(bad[:, 0], bad[:, 1], "s", color="k", ms=4, label="no witness found")
        ax.plot(x[:, 0], x[:, 1], "o", color="tab:blue", ms=4, label="stored states")
        ax.set_xlabel("$s$ (distance along the centreline)")
        ax.set_ylabel("$e$ (lateral distance)")
        ax.set_title(f"Fig. 5.{fig_no} analogue: Assumption 6, iteration {j}: "
                     f"{res.fraction:.5f} hold", fontsize=10)
        ax.legend(loc="best")
        save_figure(fig, out, f"fig5_{fig_no}_assumption6_iteration{j}")


def run(args) -> dict:
    ckpt = Checkpoint.open(args, "ch5-dubins-racing")
    problem = dubins_racing()
    x0, u0 = racing_first_trajectory(problem)
    configs = [CONFIGS[0], CONFIGS[2]] if args.quick else CONFIGS
    samples = min(args.samples, 10_000) if args.quick else args.samples
    runs = run_configs(problem, x0, u0, configs, 4, True, args.iterations,
                       ckpt=ckpt, args=args)
    verts = goal_vertices(problem.goal)
    base = runs[0]                                   # the P = 15 run, as the authors' script
    checks = {}
    _progress.note(args, f"ch5-dubins-racing: sampling checks of Assumption 6 ({samples} samples "
                         f"each)")
    for j in CHECK_ITERATIONS:
        if j <= len(base["iterations_x"]):
            x, u = base["iterations_x"][j - 1], base["iterations_u"][j - 1]
            checks[j] = (x, sample_assumption6(problem, x, u, samples, seed=j,
                                               goal_vertices=verts))
    first_check = sample_assumption6(problem, x0, u0, samples, seed=0, goal_vertices=verts)
    _plots(runs, (x0, u0), checks, args.out)
    rows = common_rows(runs, THESIS["converged_steps"], "Figure 5.12")
    miss = "a miss may be a false negative of the local solver that searches the multipliers"
    rows.append(row("Assumption 6 holds, iteration 0 (fraction)", first_check.fraction, 1.0,
                    Equal(), f"{samples} samples; theta = gamma(s) makes the system linear"))
    for j, (_, res) in checks.items():
        rows.append(row(f"Assumption 6 holds, iteration {j} (fraction)", res.fraction, 1.0,
                        Equal(), f"{samples} samples, P={base['P']} run; "
                                 f"Figure 5.{15 + CHECK_ITERATIONS.index(j)}; worst residual "
                                 f"{float(np.max(res.residual)):.2g} ({miss})"))
    best = runs[-1]
    ua = np.asarray(best["u_final"])
    xe = np.asarray(best["x_final"])
    rows += [
        row("first feasible trajectory (steps)", len(x0) - 1,
            note="theta = gamma(s), a = +-0.25 for 3 steps"),
        row("first feasible trajectory: final s", float(x0[-1, 0]), THESIS["first_s_end"],
            Close(atol=0.005), "the thesis gives two decimals"),
        row(f"max |e| at convergence, P={best['P']} (lane half width 2)",
            float(np.max(np.abs(xe[:, 1]))), THESIS["e_max"], Close(atol=1e-6),
            "the LMPC cuts the curve along the road boundary (Figure 5.13)"),
        row(f"|a| = 1 steps at convergence, P={best['P']}",
            int(np.sum(np.abs(ua[:, 1]) > 1 - 1e-6)),
            note="acceleration and braking saturate (Figure 5.14)"),
        row("median time per closed-loop step, last iteration (ms)",
            [r["median_step_ms"][-1] for r in runs],
            note="per configuration; the authors' CasADi/IPOPT code: "
                 "experiments/bench/dubins_racing_step.py"),
    ]
    return {"comparison": rows, "runs": summary(runs), "thesis": THESIS,
            "assumption6": {str(j): {"fraction": res.fraction, "samples": samples,
                                     "failed": int(np.sum(~res.holds)),
                                     "max_residual": float(np.max(res.residual))}
                            for j, (_, res) in checks.items()} | {
                "0": {"fraction": first_check.fraction, "samples": samples}},
            "config": {"N": 4, "dt": 0.5, "e_max": 2.0, "R": RACING_R, "configs": configs,
                       "iterations": args.iterations, "goal_vertices": verts}}
