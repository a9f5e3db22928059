"""Section 4.6.1: the convex LMPC (4.19) on the constrained LQR (4.25), N = 3, 20 iterations,
from a suboptimal first feasible trajectory; compared with the CLQR optimum."""

from __future__ import annotations

import time

import numpy as np

from experiments import _progress
from experiments._args import positive_float, positive_int
from experiments._checkpoint import Checkpoint
from experiments._compare import AtMost, Equal, row
from experiments._figworker import FigureWorker
from jlmpc.examples import clqr_first_trajectory, clqr_optimum, clqr_problem
from jlmpc.learning import learn

DESCRIPTION = "Sec. 4.6.1: convex LMPC on the constrained LQR (4.25), N=3, 20 iterations"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)
FIGURE_WORKER = True   # the jlmpc command starts the figure worker before importing this

THESIS = {
    "x0_text": [-15.0, 1.0],
    "x0_public_code": [-15.0, 0.0],
    "N": 3,
    "iterations": 20,
    "converged_relative_gap": 1e-10,  # "within a 1e-8 % tolerance"
    "iteration_cost_non_increasing": True,
}


_SOLVED = {   # how the QPs are solved, in the note of the final gap
    "active-set": " and the QPs are solved exactly (to rounding: the active-set backend)",
    "clarabel": " and the QPs are solved to Clarabel's default tolerances (1e-8), which bound "
                "the attainable gap",
    "osqp": " and the QPs are solved to OSQP's tolerances, which bound the attainable gap",
}


def add_arguments(parser):
    parser.add_argument("--N", type=positive_int, default=3, help="LMPC horizon (thesis: 3)")
    parser.add_argument("--iterations", type=positive_int, default=20)
    parser.add_argument("--backend", default="active-set",
                        choices=["active-set", "clarabel", "osqp"],
                        help="QP backend of the learning loop: active-set = (4.19) in facet "
                             "form, DAQP polished to the exact KKT point (jlmpc/policies/"
                             "_facets.py); see docs/ARCHITECTURE.md")
    parser.add_argument("--goal-tol", type=positive_float, default=1e-8,
                        help="task complete when |x|^2 <= goal-tol (thesis: 1e-8)")
    parser.add_argument("--first-N", type=positive_int, default=10,
                        help="horizon of the MPC that makes the first feasible trajectory")
    parser.add_argument("--first-q-scale", type=positive_float, default=0.01,
                        help="that MPC's state weight is first-q-scale * Q (suboptimal)")
    parser.add_argument("--optimal-N", type=positive_int, default=100,
                        help="horizon of the long QP that computes the CLQR optimum")


def _learn(problem, x0, args, start=None, save=None, desc="learning"):
    """`learn` from x0 (from `start` if given; `save` per iteration), with a bar; returns
    (result, seconds of this call)."""
    traj0 = clqr_first_trajectory(problem, x0, args.first_N, args.first_q_scale,
                                  args.goal_tol)
    done = 0 if start is None else len(start.trajectories) - 1
    with _progress.bar(args, args.iterations, desc, initial=done) as bar:
        def tick(state):
            if save is not None:
                save(state)
            bar.update()

        t0 = time.perf_counter()
        res = learn(problem, x0, traj0, args.N, args.iterations, backend=args.backend,
                    goal_tol=args.goal_tol, start=start, checkpoint=tick)
        return res, time.perf_counter() - t0


def run_one(problem, x0, args, ckpt: Checkpoint, name: str) -> dict:
    _progress.note(args, f"ch4-clqr: x0 = {list(map(float, x0))}: {args.iterations} LMPC "
                         f"iterations (N = {args.N}), then the CLQR optimum")
    res, wall = ckpt.stage(name, lambda start, save: _learn(problem, x0, args, start, save,
                                                            f"x0={list(map(float, x0))}"))
    opt = clqr_optimum(problem, x0, args.optimal_N)
    J = res.iteration_cost
    steps = [len(s.step_time) for s in res.stats]
    solve = np.concatenate([s.solve_time for s in res.stats]) if res.stats else np.zeros(0)
    step = np.concatenate([s.step_time for s in res.stats]) if res.stats else np.zeros(0)
    diffs = np.diff(J)
    return {
        "x0": list(map(float, x0)),
        "ok": res.ok,
        "failure": res.failure,
        "iteration_cost": J.tolist(),
        "optimal_cost": opt["dare_terminal"],
        "optimal_cost_checks": {k: v for k, v in opt.items() if k != "x"},
        "relative_gap": ((J - opt["dare_terminal"]) / opt["dare_terminal"]).tolist(),
        "non_increasing": bool(np.all(diffs <= 1e-9 * np.abs(J[:-1]))),
        "max_increase": float(diffs.max()) if diffs.size else 0.0,
        "steps_per_iteration": steps,
        "learning_wall_time_s": wall,
        "setup_time_s": float(sum(s.setup_time for s in res.stats)),
        "closed_loop_step_time_s": {"mean": float(step.mean()), "median": float(np.median(step)),
                                    "max": float(step.max())} if step.size else None,
        "qp_solve_time_s": {"mean": float(solve.mean()), "median": float(np.median(solve)),
                            "total": float(solve.sum())} if solve.size else None,
        "_trajectories": res.trajectories,
        "_x_opt": np.asarray(opt["x"]),
        "_memory": res.memory,
    }


FIGURES = "experiments._clqr_figures"


def fig4_5_job(run: dict, k: int, out_dir):
    """(function, arguments) of run k's Fig. 4.5 analogue (`experiments._clqr_figures`)."""
    return (f"{FIGURES}:fig4_5", str(out_dir), k, run["x0"],
            [t.x for t in run["_trajectories"]], run["_x_opt"])


def fig4_6_job(runs, out_dir):
    """(function, arguments) of the Fig. 4.6 analogue."""
    keys = ("x0", "iteration_cost", "optimal_cost", "relative_gap")
    return (f"{FIGURES}:fig4_6", str(out_dir), [{k: r[k] for k in keys} for r in runs],
            THESIS["converged_relative_gap"])


def plot(runs, out_dir):
    """Figs. 4.5 and 4.6 analogues, drawn in this process (`run` draws them in a
    `FigureWorker` while it computes)."""
    from experiments._figworker import _call
    from experiments._output import to_jsonable

    for fn, *a in [fig4_5_job(r, k, out_dir) for k, r in enumerate(runs)] + [
            fig4_6_job(runs, out_dir)]:
        _call({"fn": fn, "args": to_jsonable(a)})


def run(args) -> dict:
    figures = FigureWorker.shared()   # draws each figure while the next run computes
    ckpt = Checkpoint.open(args, "ch4-clqr")
    problem = clqr_problem()
    runs = []
    for k, x0 in enumerate((THESIS["x0_text"], THESIS["x0_public_code"])):
        runs.append(run_one(problem, np.array(x0), args, ckpt, f"run{k}"))
        figures.submit(*fig4_5_job(runs[-1], k, args.out))
    figures.submit(*fig4_6_job(runs, args.out))
    figures.close()                   # before the timing: the child would share the CPU
    # The first run pays JAX compilation of the builders; time the thesis' case again, warm
    # (a timing: redone whole on a resume unless it had finished).
    _progress.note(args, "ch4-clqr: the thesis' case again, timed after compilation")
    warm = ckpt.stage("warm", lambda start, save: _learn(
        problem, np.array(THESIS["x0_text"]), args, desc="timed again")[1])
    main = runs[0]
    comparison = []
    for r in runs:
        gap = r["relative_gap"][-1]
        comparison += [
            row(f"x0={r['x0']}: final relative gap to CLQR optimum", gap,
                THESIS["converged_relative_gap"], AtMost(),
                "" if gap <= THESIS["converged_relative_gap"] else
                f"absolute gap {r['iteration_cost'][-1] - r['optimal_cost']:.2g}: the loop "
                f"stops at |x|^2 <= {args.goal_tol:g}" + _SOLVED[args.backend]),
            row(f"x0={r['x0']}: iteration cost non-increasing", r["non_increasing"], True,
                Equal(), f"largest increase {r['max_increase']:.2g}"),
            row(f"x0={r['x0']}: J^0 -> J^final (optimum)",
                f"{r['iteration_cost'][0]:.4f} -> {r['iteration_cost'][-1]:.6f} "
                f"({r['optimal_cost']:.6f})"),
        ]
    comparison.append(row(f"learning loop, {args.iterations} iterations (s, warm)", warm,
                          note=f"first run incl. JAX compilation: "
                               f"{main['learning_wall_time_s']:.2f} s; the authors' code is "
                               "timed side by side in experiments/bench (docs/BENCHMARKS.md)"))
    clean = [{k: v for k, v in r.items() if not k.startswith("_")} for r in runs]
    return {
        "iteration_cost": main["iteration_cost"],
        "optimal_cost": main["optimal_cost"],
        "relative_gap": main["relative_gap"],
        "runs": clean,
        "learning_wall_time_warm_s": warm,
        "thesis": THESIS,
        "comparison": comparison,
    }
