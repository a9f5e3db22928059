"""Section 5.6.1: minimum-time obstacle avoidance with the mixed-integer time-varying LMPC
(5.12)-(5.14), N = 6, P in {8, 10, 40}, i in {1, 2, 3} (Figures 5.5-5.8). Every terminal
candidate of SS_{t+N,P}^{j-1,l} and every arrival step is one problem of ONE vmapped batch
(`jlmpc.timevarying.reach`); the policy is the argmin of their exact costs."""

from __future__ import annotations

import argparse

import numpy as np

from experiments._args import nonneg_float, positive_int
from experiments._ch5 import common_rows, run_configs, summary
from experiments._ch5_figures import obstacle_jobs as obstacle_figure_jobs
from experiments._checkpoint import Checkpoint
from experiments._compare import Equal, Holds, row
from experiments._figworker import FigureWorker
from jlmpc.examples import dubins_obstacle
from jlmpc.examples import tv_dubins_first_trajectory as dubins_first_trajectory

DESCRIPTION = ("Ch. 5.6.1: Dubins obstacle avoidance, mixed-integer time-varying LMPC "
               "(Fig. 5.5-5.8)")
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)
CONFIGS = [(8, 1), (10, 2), (40, 3)]
#: Default tie-breaker, as ch4-dubins' (docs/NLP.md, docs/TIME_VARYING.md).
PROGRESS = 1e-2
THESIS = {"converged_steps": 16, "first_steps": 39, "steps_before_braking": 8}
FIGURE_WORKER = True   # the jlmpc command starts the figure worker before importing this
#: What the figures need of each run (`experiments._ch5_figures.obstacle`).
FIGURE_KEYS = ("P", "i", "steps", "median_step_ms")


def _config(text: str) -> tuple[int, int]:
    """'P,i' -> (P, i), both positive ints (argparse type of --configs)."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected P,i (two positive integers), got {text!r}")
    P, i = (positive_int(v) for v in parts)
    return P, i


def add_arguments(parser):
    parser.add_argument("--quick", action="store_true", help="2 configurations, 5 iterations")
    parser.add_argument("--iterations", type=positive_int, default=8)
    parser.add_argument("--configs", type=_config, nargs="+", default=None, metavar="P,i",
                        help="the (P, i) policies to run (default: the thesis' "
                             + " ".join(f"{P},{i}" for P, i in CONFIGS)
                             + "; e.g. --configs 40,3 --iterations 6 is the work of the "
                               "authors' Dubins main.py)")
    parser.add_argument("--progress", type=nonneg_float, default=PROGRESS,
                        help="progress * sum_k |x_k - x_F|^2: a lexicographic tie-breaker "
                             "among the chosen candidate's feasible plans (re-solved by the SQP "
                             "after the exact argmin; kept only if it passes the LM "
                             f"certificate); default {PROGRESS:g}: the thesis' 16 steps; 0: the "
                             "plain FTOCP, 17 (docs/TIME_VARYING.md)")


def run(args) -> dict:
    figures = FigureWorker.shared()   # imports matplotlib while the policies learn
    ckpt = Checkpoint.open(args, "ch5-obstacle")
    problem = dubins_obstacle()
    x0, u0 = dubins_first_trajectory(problem)
    configs = [CONFIGS[0], CONFIGS[2]] if args.quick else CONFIGS
    if getattr(args, "configs", None):
        configs = list(dict.fromkeys(args.configs))
    iterations = min(args.iterations, 5) if args.quick else args.iterations
    progress = float(getattr(args, "progress", 0.0))
    if not (np.isfinite(progress) and progress >= 0):
        raise ValueError(f"ch5-obstacle: argument '--progress' must be a number >= 0, got "
                         f"{progress!r}")
    runs = run_configs(problem, x0, u0, configs, 6, False, iterations, progress=progress,
                       ckpt=ckpt, args=args)
    plain = [{k: r[k] for k in FIGURE_KEYS} for r in runs]
    plain[0].update({k: runs[0][k] for k in ("iterations_x", "x_final", "u_final")})
    for job in obstacle_figure_jobs(str(args.out), THESIS, plain, x0):
        figures.submit(*job)                      # one job per figure: drawn in parallel
    rows = common_rows(runs, THESIS["converged_steps"], "Figure 5.5")
    for conf_row in rows[:len(runs)]:
        if progress > 0:
            conf_row["note"] += (f"; progress tie-breaker {progress:g} (re-solve of the chosen "
                                 "candidate, docs/TIME_VARYING.md)")
        elif conf_row["verdict"] == "differs":
            conf_row["note"] += ("; the 17-step closed loop is a fixed point: no stored state "
                                 "one step further along is reachable in N = 6 steps (checked "
                                 "also with IPOPT); the default --progress 1e-2 reaches 16")
    r = runs[0]
    ua = np.asarray(r["u_final"])[:, 1]
    first_brake = int(np.argmax(ua < 0)) if np.any(ua < 0) else len(ua)
    ratios = [round(q["median_step_ms"][-1] / q["median_step_ms"][0], 2) for q in runs]
    # the candidates of a step: the N arrivals and the unmasked candidates of
    # SS_{t+N,P}^{j-1,l}, at most N + P i + the goal vertices whatever j; the count settles
    # once the last i stored iterations have the converged length (the FTOCPs solved are
    # fewer: the reachability bound of (4.26b) leaves the unreachable ones unsolved)
    tail = min(3, iterations)
    steady = all(len(set(q["candidates_per_step"][-tail:])) == 1 for q in runs)
    rows += [
        row("first feasible trajectory (steps)", len(x0) - 1, THESIS["first_steps"], Equal(),
            "a = 1 for 3 steps, heading +-pi/3, a = -1 for the last 3"),
        row(f"steps before braking at convergence, P={r['P']} i={r['i']}", first_brake,
            THESIS["steps_before_braking"], Equal(), "Figure 5.8"),
        row("median time per closed-loop step, last iteration (ms)",
            [q["median_step_ms"][-1] for q in runs],
            note="per configuration (Figure 5.6: grows with P, flat in j); "
                 + ", ".join(f"{q['candidates_per_step'][-1]:.0f}" for q in runs)
                 + " candidates per step, of which "
                 + ", ".join(f"{q['problems_per_step'][-1]:.1f}" for q in runs)
                 + " solved (mean, last iteration), one vmapped LM call"),
        row("candidates per step steady in the iteration index", steady,
            "converges to a steady value",
            Holds(steady, f"the number of candidates per step (the size of (5.12): the N "
                          f"arrivals and the unmasked terminal candidates) is the same in the "
                          f"last {tail} iterations, per configuration"),
            "mean candidates / FTOCPs solved per step by iteration (candidates are solved "
            "cheapest first until one is feasible; the reachability bound rules out "
            "others): "
            + "; ".join(f"P={q['P']} i={q['i']}: "
                        + ", ".join(f"{c:.1f}/{v:.1f}" for c, v in
                                    zip(q["candidates_per_step"], q["problems_per_step"]))
                        for q in runs)
            + f"; median step time last / first iteration: {ratios} (wall time, "
              "load-dependent)"),
    ]
    figures.close()
    return {"comparison": rows, "runs": summary(runs), "progress": progress,
            "thesis": THESIS,
            "config": {"N": 6, "configs": configs, "iterations": iterations,
                       "progress": progress}}
