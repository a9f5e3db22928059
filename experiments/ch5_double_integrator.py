"""Section 5.6.2: the nonlinear double integrator (5.25) with the relaxed time-varying LMPC
(5.15)-(5.17), N = 4, P in {12, 25, 50, 200}, i in {1, 3, 4, 10}; Figures 5.9-5.11; and
the numerical check of Assumption 4 (Appendix 5.7.1).

v_max and dt are not given in the thesis; we use v_max = 4, dt = 0.5, the values of the
authors' code (NonlinearLMPC/NonlinearDoubleIntegrator_ConvexSafeSet/FTOCP.py), which with
the thesis' x_S = [-10, 0] give the thesis' converged 14 steps (6 accelerating, 8 braking).
"""

from __future__ import annotations

import numpy as np

from experiments import _progress
from experiments._args import positive_float, positive_int
from experiments._ch5 import common_rows, run_configs, summary
from experiments._ch5_figures import bound_lines, plot_step_time, plot_steps
from experiments._checkpoint import Checkpoint
from experiments._compare import Close, Equal, row
from experiments._output import integer_ticks, save_figure
from jlmpc.examples import min_time_double_integrator as double_integrator
from jlmpc.examples import (
    min_time_double_integrator_first_trajectory as double_integrator_first_trajectory,
)
from jlmpc.timevarying.assumptions import check_assumption4_double_integrator

DESCRIPTION = "Ch. 5.6.2: nonlinear double integrator, relaxed time-varying LMPC (Fig. 5.9-5.11)"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)
CONFIGS = [(12, 1), (25, 3), (50, 4), (200, 10)]
THESIS = {"converged_steps": 14, "steps_accelerating_braking": [6, 8]}


def add_arguments(parser):
    parser.add_argument("--quick", action="store_true", help="2 configurations, 8 iterations")
    parser.add_argument("--iterations", type=positive_int, default=10)
    parser.add_argument("--v-max", type=positive_float, default=4.0)
    parser.add_argument("--dt", type=positive_float, default=0.5)


def _plots(runs, first, out):
    import matplotlib.pyplot as plt

    plot_steps(runs, out, "fig5_9_iteration_steps",
               "Fig. 5.9 analogue: nonlinear double integrator",
               thesis_steps=THESIS["converged_steps"], thesis_figure="Fig. 5.9")
    plot_step_time(runs, out, "time_per_step", "Relaxed LMPC, time per step")
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(first[0][:, 0], first[0][:, 1], "k.-", label="first feasible")
    for r in runs:
        x = np.asarray(r["x_final"])
        ax.plot(x[:, 0], x[:, 1], "o-", ms=3, label=f"P={r['P']}, i={r['i']}")
    ax.set_xlabel("position $x$")
    ax.set_ylabel("velocity $v$")
    ax.set_title("Fig. 5.10 analogue: trajectories at convergence")
    ax.legend(loc="best")
    save_figure(fig, out, "fig5_10_trajectories")
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for r in runs:
        ax.step(range(len(r["u_final"])), np.asarray(r["u_final"])[:, 0], where="post",
                label=f"P={r['P']}, i={r['i']}")
    bound_lines(ax, 1.0, "a")
    ax.axvline(THESIS["steps_accelerating_braking"][0], ls="--", color="k", lw=1,
               label=f"thesis: braking from $t$ = {THESIS['steps_accelerating_braking'][0]}")
    ax.set_xlabel("time step $t$")
    ax.set_ylabel("acceleration $a$")
    ax.set_title("Fig. 5.11 analogue: inputs at convergence")
    integer_ticks(ax, "x")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    save_figure(fig, out, "fig5_11_inputs")


def run(args) -> dict:
    ckpt = Checkpoint.open(args, "ch5-double-integrator")
    problem = double_integrator(args.v_max, args.dt)
    x0, u0 = double_integrator_first_trajectory(problem, args.dt, args.v_max)
    configs = [CONFIGS[0], CONFIGS[-1]] if args.quick else CONFIGS
    iterations = min(args.iterations, 8) if args.quick else args.iterations
    runs = run_configs(problem, x0, u0, configs, 4, True, iterations,
                       ckpt=ckpt, args=args)
    _progress.note(args, "ch5-double-integrator: sampling check of Assumption 4")
    a4 = check_assumption4_double_integrator(args.v_max, args.dt,
                                            samples=20_000 if args.quick else 100_000)
    _plots(runs, (x0, u0), args.out)
    rows = common_rows(runs, THESIS["converged_steps"], "Figure 5.9")
    best = runs[-1]
    ua = np.asarray(best["u_final"])[:, 0]
    steps_ab = [int(np.sum(ua > 0)), int(np.sum(ua < 0))]
    rows += [
        row("first feasible trajectory (steps)", len(x0) - 1,
            note="handcrafted: a = 0.5 once, coast at 0.25 m/s, brake exactly at x = 0"),
        row(f"steps accelerating / braking at convergence (P={best['P']})", steps_ab,
            THESIS["steps_accelerating_braking"], Equal(), "Section 5.6.2; Figure 5.11"),
        row("Assumption 4: max |f(xbar, a*) - sum lam f(x_k, a_k)|", a4.max_dynamics_error,
            0.0, Close(atol=1e-12),
            f"{a4.samples} random samples of P=5 states/inputs, Appendix 5.7.1; rounding"),
        row("Assumption 4: fraction with a* in U", a4.fraction_in_U, 1.0, Equal(),
            "what Theorem 10 needs"),
        row("Assumption 4: fraction with min a_k <= a* <= max a_k", a4.fraction_in_conv_u,
            1.0, Equal(),
            "the appendix's stated bound fails when all a_k share a sign (a* shrinks "
            "toward 0); a* in conv({a_k} u {0}) holds in "
            f"{a4.fraction_in_conv_u_and_0:.0%}: Assumption 4 as stated (u in Conv(u_k)) "
            "fails on these samples, but a* in U, all the proof of Theorem 10 uses"),
        row("median time per closed-loop step, last iteration (ms)",
            [r["median_step_ms"][-1] for r in runs],
            note="per configuration; N batched arrival problems (vmap) + hull SQP (Clarabel)"),
    ]
    return {"comparison": rows, "runs": summary(runs), "assumption4": a4._asdict(),
            "thesis": THESIS,
            "config": {"N": 4, "v_max": args.v_max, "dt": args.dt, "configs": configs,
                       "iterations": iterations}}
