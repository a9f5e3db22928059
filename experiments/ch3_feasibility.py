"""Section 3.3.1: MPC (3.2) without terminal constraint or cost on the double integrator,
Q = I, R = 10, |x|_inf <= 15, |u| <= 15: a short horizon loses feasibility, a longer one
completes the task suboptimally (Figure 3.1)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from experiments._args import finite_float, positive_float, positive_int
from experiments._compare import Close, Equal, Holds, row
from experiments._output import save_figure
from jlmpc.costs import quadratic_cost
from jlmpc.examples import double_integrator
from jlmpc.ftocp import NoTerminal, TerminalSet
from jlmpc.learning import LinearProblem, run_closed_loop
from jlmpc.policies import MPC
from jlmpc.sets import box
from jlmpc.solvers import Status, solve_qp

DESCRIPTION = "Sec. 3.3.1: loss of feasibility (N=3) and of optimality (N=4) without terminal set"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)

THESIS = {
    "N_infeasible": 3,
    "infeasible_state": [11.64, 11.64],
    "N_suboptimal": 4,
    "x0": None,  # not stated in the thesis
}


def add_arguments(parser):
    parser.add_argument("--x0", type=finite_float, nargs=2, default=[-15.0, 14.0],
                        help="initial state (the thesis does not state it)")
    parser.add_argument("--horizons", type=positive_int, nargs="+", default=[2, 3, 4],
                        help="horizons N of (3.2) to run (N inputs, states x_0..x_N)")
    parser.add_argument("--grid-step", type=positive_float, default=2.5,
                        help="spacing of the grid of initial states for the feasibility scan")
    parser.add_argument("--max-steps", type=positive_int, default=100)
    parser.add_argument("--goal-tol", type=positive_float, default=1e-8)


def problem() -> LinearProblem:
    return LinearProblem(double_integrator(), quadratic_cost(np.eye(2), 10.0 * np.eye(1)),
                         box(-15.0, 15.0, dim=2), box(-15.0, 15.0, dim=1))


def optimal_cost(prob: LinearProblem, x0, N: int = 100) -> float:
    """The infinite-horizon optimum, approximated by a horizon-N QP with x_N = 0 (Clarabel)."""
    mpc = MPC(prob.system, prob.cost, prob.state_set, prob.input_set, N,
              TerminalSet(box(0.0, 0.0, dim=2)))
    res = solve_qp(*mpc.qp(jnp.asarray(x0))[0], backend="clarabel")
    return float(res.obj) if res.status == Status.SOLVED else float("inf")


def closed_loop(prob, N, x0, args):
    ctrl = MPC(prob.system, prob.cost, prob.state_set, prob.input_set, N, NoTerminal())
    traj, _, failure = run_closed_loop(ctrl.host("clarabel").solve, prob, np.asarray(x0),
                                       args.goal_tol, args.max_steps)
    cost = float(sum(prob.cost(x, u) for x, u in zip(traj.x[:-1], traj.u))
                 + prob.cost.terminal(traj.x[-1]))
    return traj, failure, cost


CONVENTION = ("horizon convention: with (3.2) as written (x_N free) our N is the thesis' "
              "N - 1 (it counts the predicted states x_0..x_{N-1}); docs/ARCHITECTURE.md")


def _outcome(r, J_opt) -> str:
    if r["completed"]:
        return (f"completed, cost {r['cost']:.3f} ({100 * r['suboptimality']:.2f}% above "
                f"optimum {J_opt:.3f})")
    return (f"infeasible at step {r['steps']}, x = [{r['last_state'][0]:.2f}, "
            f"{r['last_state'][1]:.2f}]")


def run(args) -> dict:
    prob = problem()
    x0 = np.asarray(args.x0)
    J_opt = optimal_cost(prob, x0)
    runs, trajs = [], {}
    for N in args.horizons:
        traj, failure, cost = closed_loop(prob, N, x0, args)
        trajs[N] = traj
        runs.append({
            "N": N,
            "completed": failure is None,
            "failure": failure,
            "steps": int(traj.u.shape[0]),
            "last_state": traj.x[-1].tolist(),
            "cost": cost if failure is None else None,
            "suboptimality": (cost - J_opt) / J_opt if failure is None else None,
        })
    # how often each horizon loses feasibility over a grid of initial states
    g = np.arange(-15.0, 15.0 + 1e-9, args.grid_step)
    scan = {}
    for N in args.horizons:
        lost, start_infeasible = 0, 0
        for a in g:
            for b in g:
                traj, failure, _ = closed_loop(prob, N, [a, b], args)
                if failure and traj.u.shape[0] == 0:
                    start_infeasible += 1
                elif failure:
                    lost += 1
        scan[str(N)] = {"lost_feasibility": lost, "infeasible_at_start": start_infeasible,
                        "grid_points": int(g.size ** 2)}
    _plot(trajs, args.out, x0)
    by_n = {r["N"]: r for r in runs}
    comparison = []
    for N in args.horizons:
        r = by_n[N]
        note = (f"grid scan: lost feasibility from {scan[str(N)]['lost_feasibility']}"
                f"/{scan[str(N)]['grid_points']} initial states")
        if N == 3:
            comparison.append(row(f"N={N}: outcome from x0={x0.tolist()}", _outcome(r, J_opt),
                                  "infeasible at x = [11.64, 11.64]",
                                  Holds(not r["completed"], "loses feasibility"),
                                  note + f"; {CONVENTION}"))
        elif N == 4:
            comparison.append(row(f"N={N}: outcome from x0={x0.tolist()}", _outcome(r, J_opt),
                                  "completes, suboptimal",
                                  Holds(r["completed"] and r["suboptimality"] > 0,
                                        "completes with cost above the optimum"), note))
        else:
            comparison.append(row(f"N={N}: outcome from x0={x0.tolist()}", _outcome(r, J_opt),
                                  note=note))
    # the thesis' horizons under its convention (N counts x_0..x_{N-1}): ours N - 1
    if 2 in by_n:
        r = by_n[2]
        comparison.append(row("thesis' N=3 = our N=2: loses feasibility", not r["completed"],
                              True, Equal(), CONVENTION))
        if not r["completed"]:
            comparison.append(row("thesis' N=3 = our N=2: state where feasibility is lost",
                                  [round(v, 2) for v in r["last_state"]],
                                  THESIS["infeasible_state"], Close(atol=0.25),
                                  "the thesis gives no x0; ours is x0 = "
                                  f"{x0.tolist()}"))
    if 3 in by_n:
        r = by_n[3]
        comparison.append(row("thesis' N=4 = our N=3: completes suboptimally",
                              bool(r["completed"] and r["suboptimality"] > 0), True, Equal(),
                              CONVENTION))
    return {
        "runs": runs,
        "optimal_cost": J_opt,
        "feasibility_scan": scan,
        "thesis": THESIS,
        "comparison": comparison,
    }


def _plot(trajs, out_dir, x0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 5))
    ax.add_patch(plt.Rectangle((-15, -15), 30, 30, fill=False, ls="--", color="gray",
                               label="state constraints"))
    for N, t in trajs.items():
        ax.plot(t.x[:, 0], t.x[:, 1], "o-", ms=3, label=f"MPC, N = {N}")
    ax.plot(*x0, "k*", ms=10, label="$x_0$")
    ax.plot(11.64, 11.64, "rx", ms=10, label="thesis: infeasible at [11.64, 11.64]")
    ax.set(xlabel="$x_1$", ylabel="$x_2$", title="Fig. 3.1 analogue", xlim=(-17, 17),
           ylim=(-17, 17))
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    save_figure(fig, out_dir, "fig3_1_feasibility")
