"""Section 4.6.2: the local LMPC (4.21)-(4.23) on the minimum-time Dubins car (4.26) with an
elliptic obstacle, N = 6, K = 10 nearest neighbours from the last 2 iterations, 10 iterations,
from a hand-made first feasible trajectory of 39 steps; compared with Table 4.1."""

from __future__ import annotations

import time

import numpy as np

from experiments import _progress
from experiments._args import nonneg_float, positive_float, positive_int
from experiments._checkpoint import Checkpoint
from experiments._compare import AtMost, Equal, Holds, row
from experiments._dubins_figures import jobs as dubins_figure_jobs
from experiments._figworker import FigureWorker
from jlmpc.examples import dubins_first_trajectory, dubins_task
from jlmpc.nlp import SQPSettings
from jlmpc.policies.local_lmpc import LocalLMPC, learn_local

#: Default tie-breaker (docs/NLP.md, "Why 17, and the `--progress` option"): the chosen
#: candidate's plan is re-solved with progress * sum_k |x_k - x_F|^2, kept only if feasible.
PROGRESS = 1e-2

#: SQPSettings.elastic_limit of the candidates' SQPs (docs/NLP.md, "Speed, issue 19"): the
#: infeasible candidates stop after 4 elastic iterations in a row instead of crawling to
#: max_iter; the same closed loop (trajectories equal to the last digit), half the SQP work.
ELASTIC_LIMIT = 4

FIGURE_WORKER = True   # the jlmpc command starts the figure worker before importing this

DESCRIPTION = ("Sec. 4.6.2: local LMPC (4.21) by SQP on the minimum-time Dubins car (4.26), "
               "N=6, K=10, last 2 iterations")
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)

THESIS = {
    "table_4_1_iteration_cost": [39, 19, 17, 16, 16, 16, 16, 16, 16, 16, 16],
    "authors_code_iteration_cost": [39, 18, 16],
    "converged_steps": 16,
    "N": 6,
    "K": 10,
    "num_iterations": 2,
    "goal": [54.0, 0.0, 0.0],
    "obstacle": [27.0, -1.0, 8.0, 6.0],
    "theta_max": float(np.pi / 2),
    "a_max": 1.0,
}


def add_arguments(parser):
    parser.add_argument("--iterations", type=positive_int, default=10,
                        help="LMPC iterations (thesis: 10)")
    parser.add_argument("--quick", action="store_true",
                        help="3 iterations (well under a minute after compilation)")
    parser.add_argument("--N", type=positive_int, default=6, help="horizon (thesis: 6)")
    parser.add_argument("--K", type=positive_int, default=10,
                        help="nearest neighbours per iteration")
    parser.add_argument("--num-iterations", type=positive_int, default=2,
                        help="iterations used by the local safe set (thesis: 2)")
    parser.add_argument("--first-steps", type=positive_int, default=39,
                        help="length of the hand-made first feasible trajectory (thesis: 39)")
    parser.add_argument("--batch-size", type=positive_int, default=1,
                        help="terminal candidates solved per batched SQP, cheapest first until "
                             "one is feasible (default 1, as LocalLMPC's: the first candidate "
                             "is feasible at almost every step, so a batch of 4 solved 4.0 "
                             "FTOCPs a step for the same plans; 0: all at once)")
    parser.add_argument("--backend", default="daqp", choices=["daqp", "clarabel", "osqp"],
                        help="QP backend of the SQP (daqp: DAQP for the normal QP, Clarabel "
                             "for the elastic one; docs/NLP.md)")
    parser.add_argument("--elastic-limit", type=int, default=ELASTIC_LIMIT,
                        help="a candidate's SQP is INFEASIBLE after this many elastic "
                             "(inconsistent) QPs in a row (default "
                             f"{ELASTIC_LIMIT}; 0: no limit, max_iter decides; docs/NLP.md)")
    parser.add_argument("--reg", type=nonneg_float, default=0.0,
                        help="reg * |u|^2 added to each FTOCP (thesis: none)")
    parser.add_argument("--progress", type=nonneg_float, default=PROGRESS,
                        help="progress * sum_k |x_k - x_F|^2: a lexicographic tie-breaker "
                             "among the chosen candidate's equal-cost feasible plans (default "
                             f"{PROGRESS:g}: the thesis' 16 steps with every QP backend; 0: the "
                             "plain FTOCP (4.21): 16 with --backend daqp, 17 with clarabel; "
                             "docs/NLP.md)")
    parser.add_argument("--norm", type=positive_float, default=2,
                        help="norm of the nearest-neighbour search (4.9) (thesis: 2)")
    parser.add_argument("--goal-tol", type=positive_float, default=1e-6,
                        help="x is at x_F when |x - x_F|_2 <= goal-tol")


def _learn(policy, x0_traj, u0_traj, iterations, args, start, save):
    """`learn_local` with a bar over iterations; (result, seconds of this call)."""
    done = 0 if start is None else len(start.trajectories) - 1
    with _progress.bar(args, iterations, "ch4-dubins", initial=done) as bar:
        def tick(j, it):
            bar.update()
            bar.set_postfix(steps=len(it.u))

        t0 = time.perf_counter()
        res = learn_local(policy, np.zeros(3), x0_traj, u0_traj, iterations,
                          max_steps=4 * args.first_steps, callback=tick, start=start,
                          checkpoint=save)
        return res, time.perf_counter() - t0


def run(args) -> dict:
    figures = FigureWorker.shared()   # imports matplotlib while the learning runs
    ckpt = Checkpoint.open(args, "ch4-dubins")
    iterations = 3 if args.quick else args.iterations
    task = dubins_task(args.goal_tol, args.reg, getattr(args, "progress", 0.0))
    x0_traj, u0_traj = dubins_first_trajectory(args.first_steps, step=task.step_host)
    limit = getattr(args, "elastic_limit", ELASTIC_LIMIT)
    settings = SQPSettings(max_iter=30, backend=args.backend, second_order_correction=True,
                           elastic_limit=limit if limit and limit > 0 else None)
    policy = LocalLMPC(task, args.N, args.K, args.num_iterations, settings=settings,
                       batch_size=None if args.batch_size == 0 else args.batch_size,
                       ord=int(args.norm) if float(args.norm).is_integer() else args.norm)
    _progress.note(args, f"ch4-dubins: {iterations} local LMPC iterations (SQP, N = {args.N})")
    res, learning_time = ckpt.stage("learning", lambda start, save: _learn(
        policy, x0_traj, u0_traj, iterations, args, start, save))
    trajs, costs, durations = res.trajectories, res.iteration_cost, res.durations
    failures, violations = list(res.failures), res.theorem8_violations
    step_times = [float(v) for it in res.iterations for v in it.step_time]
    solved = [int(v) for it in res.iterations for v in it.solved]
    sqp_its = [int(v) for it in res.iterations for v in it.sqp_iterations]
    non_increasing = res.non_increasing
    for job in dubins_figure_jobs(str(args.out), THESIS, trajs[0][0], trajs[-1][0],
                                  trajs[-1][1], costs):
        figures.submit(*job)                      # one job per figure: drawn in parallel

    st = np.array(step_times)
    thesis = THESIS["table_4_1_iteration_cost"]
    seventeen = ("17 is one of several feasible plans (16 is feasible for our model); which "
                 "one the FTOCPs pick depends on the solver's path; --progress 1e-2 (the "
                 "default; a "
                 "tie-breaker towards x_F) gives 16; docs/NLP.md")
    comparison = [
        row("iteration durations (steps), j = 0, 1, ...", durations,
            thesis[:len(durations)], Equal(),
            "" if durations == thesis[:len(durations)] else
            f"Table 4.1; authors' code: 39, 18, 16; {seventeen}"),
        row("converged duration (steps)", durations[-1], THESIS["converged_steps"], Equal(),
            f"after {len(durations) - 1} iterations"
            + ("" if durations[-1] == THESIS["converged_steps"] else f"; {seventeen}")),
        row("iteration cost non-increasing", non_increasing, True, Equal(),
            "" if non_increasing else "an iteration cost increased"),
        row("planned cost drops >= 1 per step (Theorem 8)", not violations, True, Equal(),
            "; ".join(violations[:3])),
        row("time per closed-loop step (s, median)",
            float(np.median(st)) if st.size else None,
            note=f"mean {st.mean():.3f} s incl. first-call compilation; batch "
                 f"{args.batch_size}, {args.backend}; the authors' CasADi/IPOPT code is "
                 "timed side by side in experiments/bench (docs/BENCHMARKS.md)"
            if st.size else "no step ran"),
        row("FTOCPs solved per step (mean)", float(np.mean(solved)) if solved else None,
            THESIS["K"] * THESIS["num_iterations"], AtMost(),
            "K = 10 candidates from each of the last 2 iterations; ours are solved cheapest "
            "first, those a reachability bound rules out are skipped, and the search stops "
            "at the first feasible one (docs/NLP.md)"),
    ]
    if failures:
        comparison.append(row("FAILURE", "; ".join(failures), True,
                              Holds(False, "every iteration completes"), "; ".join(failures)))
    figures.close()
    return {
        "iteration_cost": costs,
        "progress": task.progress,
        "iteration_durations": durations,
        "non_increasing": non_increasing,
        "ok": not failures and not violations,
        "failures": failures,
        "theorem8_violations": violations,
        "step_time_s": step_times,
        "step_time_median_s": float(np.median(st)) if st.size else None,
        "ftocps_per_step": solved,
        "sqp_iterations_per_step": sqp_its,
        "learning_wall_time_s": learning_time,
        "last_trajectory": {"x": trajs[-1][0], "u": trajs[-1][1]},
        "first_trajectory": {"x": trajs[0][0], "u": trajs[0][1]},
        "thesis": THESIS,
        "comparison": comparison,
        "config": {"iterations_run": iterations, "reg": task.reg, "progress": task.progress,
                   "sqp": {"max_iter": settings.max_iter, "tol_feas": settings.tol_feas,
                           "backend": settings.backend,
                           "elastic_limit": settings.elastic_limit}},
    }

