"""Section 8.4: the certainty equivalent (tube) LMPC (8.14)-(8.16) with Algorithm 2 on the
disturbed double integrator, N = 3; iteration cost against the optimum of (8.19); 1000 Monte
Carlo closed loops batched on the JAX interior point (Figures 8.1-8.3)."""

from __future__ import annotations

import time

import jax
import numpy as np

from experiments import _progress
from experiments._args import positive_float, positive_int
from experiments._compare import AtMost, Equal, Holds, row
from experiments._output import integer_ticks, save_figure
from jlmpc.costs import quadratic_cost
from jlmpc.examples import double_integrator
from jlmpc.learning import LinearProblem
from jlmpc.sets import box
from jlmpc.solvers import IPMSettings, usable
from jlmpc.tube import (
    TubeLMPC,
    batched_tube_loop,
    first_nominal_trajectory,
    learn_tube,
    nominal_terminal,
    robust_optimum,
    rpi_margin,
    tube_sets,
)
from rollouts.disturbances import box_uniform

X0_DEFAULT = (-14.0, 2.0)   # x_S: not printed in the thesis; ours (inside X - E)

DESCRIPTION = "Sec. 8.4: certainty equivalent tube LMPC, N=3, |w|<=0.1; MC of 1000 loops"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)

THESIS = {
    "N": 3,
    "state_bound": 15.0,
    "input_bound": 5.0,
    "disturbance_bound": 0.1,
    "K_weights": {"Q": "I", "R": 10},
    "monte_carlo_loops": 1000,
    "monte_carlo_violations": 0,
    "iteration_cost_non_increasing": True,
    "converges_to_optimal_cost": True,
    "figure_8_2_iterations": [2, 3, 5, 15],
}


def add_arguments(parser):
    parser.add_argument("--quick", action="store_true",
                        help="6 iterations and 100 Monte Carlo loops")
    parser.add_argument("--N", type=positive_int, default=3, help="LMPC horizon (thesis: 3)")
    parser.add_argument("--iterations", type=positive_int, default=20)
    parser.add_argument("--x0", type=float, nargs=2, default=list(X0_DEFAULT),
                        help="x_S (not printed in the thesis; must lie in X - E)")
    parser.add_argument("--stage-R", type=positive_float, default=10.0,
                        help="input weight of the stage cost (8.19) (thesis: Q = I, R = 10)")
    parser.add_argument("--epsilon", type=positive_float, default=1e-4,
                        help="accuracy of the outer mRPI approximation E")
    parser.add_argument("--goal-tol", type=positive_float, default=1e-8,
                        help="an iteration ends when |xbar_t|^2 <= goal-tol")
    parser.add_argument("--steps", type=positive_int, default=60,
                        help="longest learning closed loop")
    parser.add_argument("--mc", type=positive_int, default=1000, help="Monte Carlo loops")
    parser.add_argument("--mc-steps", type=positive_int, default=30)
    parser.add_argument("--mc-chunk", type=positive_int, default=200,
                        help="Monte Carlo loops per batched call")
    parser.add_argument("--host-check", type=positive_int, default=3,
                        help="Monte Carlo members re-run by the host loop (Clarabel)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--optimal-N", type=positive_int, default=100)


def problem_and_sets(stage_R: float = 10.0, epsilon: float = 1e-4):
    """Section 8.4's system, constraints, cost and tube sets."""
    problem = LinearProblem(double_integrator(), quadratic_cost(np.eye(2), stage_R * np.eye(1)),
                            box(-15.0, 15.0, dim=2), box(-5.0, 5.0, dim=1))
    W = box(-0.1, 0.1, dim=2)
    sets = tube_sets(problem.system, problem.state_set, problem.input_set, W, np.eye(2),
                     10.0 * np.eye(1), epsilon=epsilon)
    return problem, sets


def _samples(key, shape):
    return np.asarray(box_uniform(key, -0.1 * np.ones(2), 0.1 * np.ones(2), shape))


def monte_carlo(problem, sets, lmpc, memory, x0, args, key):
    """The batched closed loops of Figure 8.3 from x_S with the last CS^j, Q^j (facet form)."""
    term = nominal_terminal(memory, problem.goal, facets=True)
    run = batched_tube_loop(lmpc, term, IPMSettings())
    B, T = args.mc, args.mc_steps
    W = _samples(key, (B, T))
    parts, times = [], []
    for s in range(0, B, args.mc_chunk):
        X0 = np.tile(x0, (min(args.mc_chunk, B - s), 1))
        Wc = W[s: s + args.mc_chunk]
        if Wc.shape[0] < args.mc_chunk and s > 0:   # pad the last chunk: one compiled shape
            pad = args.mc_chunk - Wc.shape[0]
            Xp = np.vstack([X0, np.tile(x0, (pad, 1))])
            Wp = np.concatenate([Wc, W[:pad]])
        else:
            Xp, Wp = X0, Wc
        t0 = time.perf_counter()
        r = jax.block_until_ready(run(Xp, Wp))
        times.append(time.perf_counter() - t0)
        parts.append(jax.tree_util.tree_map(lambda a, k=Wc.shape[0]: np.asarray(a)[:k], r))
    r = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts)
    return r, W, term, times


def run(args) -> dict:
    if args.quick:
        args.iterations = min(args.iterations, 6)
        args.mc = min(args.mc, 100)
        args.mc_chunk = min(args.mc_chunk, 100)
    x0 = np.asarray(args.x0, dtype=float)
    key = jax.random.PRNGKey(args.seed)
    k_learn, k_mc = jax.random.split(key)
    t0 = time.perf_counter()
    problem, sets = problem_and_sets(args.stage_R, args.epsilon)
    t_sets = time.perf_counter() - t0
    margin = rpi_margin(sets.A_cl, sets.E, sets.W)
    _progress.note(args, f"ch8-tube: E has {len(np.asarray(sets.E.h))} facets (mRPI s = "
                         f"{sets.mrpi_s}); {args.iterations} iterations from x_S = {list(x0)}")
    first = first_nominal_trajectory(problem, sets, x0, goal_tol=args.goal_tol)
    dist = _samples(k_learn, (args.iterations, args.steps))
    lmpc = TubeLMPC(problem.system, problem.cost, sets, args.N)
    with _progress.bar(args, args.iterations, "tube LMPC") as bar:
        t0 = time.perf_counter()
        res = learn_tube(problem, sets, x0, first, args.N, args.iterations, dist,
                         goal_tol=args.goal_tol, callback=lambda j, loop: bar.update())
        t_learn = time.perf_counter() - t0
    opt = robust_optimum(problem, sets, x0, args.optimal_N)
    J = np.asarray(res.iteration_cost)
    Jopt = opt["dare_terminal"]
    gap = (J - Jopt) / Jopt
    diffs = np.diff(J)
    non_inc = bool(np.all(diffs <= 1e-9 * np.abs(J[:-1])))
    # the learning loops' real trajectories satisfy X and U
    lx = np.concatenate([lp.x for lp in res.loops]) if res.loops else np.zeros((0, 2))
    lu = np.concatenate([lp.u for lp in res.loops]) if res.loops else np.zeros((0, 1))
    learn_viol = int(np.sum(~np.asarray(problem.state_set.contains(lx, 1e-9)))
                     + np.sum(~np.asarray(problem.input_set.contains(lu, 1e-9))))

    _progress.note(args, f"ch8-tube: {args.mc} Monte Carlo closed loops (batched, JAX IPM)")
    mc, Wmc, term, mc_times = monte_carlo(problem, sets, lmpc, res.memory, x0, args, k_mc)
    ok = np.asarray(usable(mc.status))
    x_in = np.asarray(problem.state_set.contains(mc.x, 1e-9))
    u_in = np.asarray(problem.input_set.contains(mc.u, 1e-9))
    e_in = np.asarray(sets.E.contains(mc.x - mc.xbar, 1e-7))
    loops_bad = ~(ok.all(1) & x_in.all(1) & u_in.all(1))
    final_e = np.asarray(sets.E.contains(mc.x[:, -1], 1e-7))
    # the batched loops against the host loop (Clarabel) on a few members
    from jlmpc.tube import HostTube, host_tube_loop
    host = HostTube(lmpc, term)
    host_diff = []
    for b in range(min(args.host_check, args.mc)):
        lp = host_tube_loop(host, x0, Wmc[b], problem.goal, stop_at_goal=False)
        host_diff.append(float(np.abs(lp.x - mc.x[b]).max()) if lp.failure is None
                         else float("inf"))
    plot(res, opt, mc, sets, problem, args.out)
    steps_t = np.concatenate(res.step_time) if res.step_time else np.zeros(1)
    comparison = [
        row("iteration cost non-increasing (Theorem 21)", non_inc, True, Equal(),
            f"largest increase {diffs.max() if diffs.size else 0:.2g}"),
        row("final relative gap to the optimum of (8.19)", float(gap[-1]), None, None,
            f"J^0 = {J[0]:.4f} -> J^{len(J) - 1} = {J[-1]:.6f}; J* = {Jopt:.6f} (DARE tail, "
            f"N = {args.optimal_N}; 2N: {opt['dare_terminal_2N']:.6f}, xbar_N = 0: "
            f"{opt['zero_terminal']:.6f}); the thesis shows convergence in a figure only"),
        row("Monte Carlo closed loops with a violation of X or U or a failed QP",
            int(loops_bad.sum()), THESIS["monte_carlo_violations"], Equal(),
            f"{args.mc} loops x {args.mc_steps} steps"),
        row("Monte Carlo errors x_t - xbar_t in E (8.15e)", bool(e_in.all()), True, Equal()),
        row("Monte Carlo states in E at the last step", f"{int(final_e.sum())}/{args.mc}",
            note="Theorem 20: convergence to E"),
        row("learning closed loops: X, U violations", learn_viol, 0, Equal()),
        row("E robust positive invariant (vertex test margin)", margin, 0.0, AtMost(1e-9)),
        row("batched vs host closed loop, max |x| difference", max(host_diff, default=0.0),
            None, Holds(max(host_diff, default=0.0) < 1e-5,
                        "< 1e-5 (IPM relative tolerance near the goal, docs/TUBE.md)")),
    ]
    return {
        "iteration_cost": J.tolist(),
        "optimal_cost": Jopt,
        "relative_gap": gap.tolist(),
        "optimal_cost_checks": {k: v for k, v in opt.items() if k not in ("x", "u")},
        "non_increasing": non_inc,
        "failure": res.failure,
        "x0": x0.tolist(),
        "K": np.asarray(sets.K).tolist(),
        "E_facets": int(len(np.asarray(sets.E.h))),
        "E_vertices": np.asarray(sets.E_vertices).tolist(),
        "mrpi": {"s": sets.mrpi_s, "alpha": sets.mrpi_alpha, "epsilon": sets.mrpi_epsilon},
        "rpi_margin": margin,
        "X_bar_h": np.asarray(sets.X_bar.h).tolist(),
        "U_bar_h": np.asarray(sets.U_bar.h).tolist(),
        "steps_per_iteration": [len(lp.ubar) for lp in res.loops],
        "learning_violations": learn_viol,
        "monte_carlo": {
            "loops": args.mc, "steps": args.mc_steps,
            "loops_with_violation": int(loops_bad.sum()),
            "qp_failures": int((~ok).sum()),
            "errors_outside_E": int((~e_in).sum()),
            "final_state_in_E": int(final_e.sum()),
            "max_abs_x": float(np.abs(mc.x).max()), "max_abs_u": float(np.abs(mc.u).max()),
            "ipm_iterations_mean": float(np.mean(mc.iterations)),
            "chunk_seconds": mc_times,
            "host_check_max_abs_x_diff": host_diff,
        },
        "times_s": {"sets": t_sets, "learning": t_learn,
                    "host_step_median": float(np.median(steps_t))},
        "thesis": THESIS,
        "comparison": comparison,
    }


def plot(res, opt, mc, sets, problem, out_dir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    J = np.asarray(res.iteration_cost)
    Jopt = opt["dare_terminal"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    a1.plot(np.arange(len(J)), J, "o-", label="iteration cost $J^j_{0\\to\\infty}$")
    a1.axhline(Jopt, ls="--", color="k", lw=1, label="optimum of (8.19)")
    a1.set(xlabel="iteration $j$", ylabel="nominal iteration cost",
           title="Fig. 8.1 analogue: iteration cost")
    a2.semilogy(np.arange(len(J)), np.maximum((J - Jopt) / Jopt, 1e-16), "o-")
    a2.set(xlabel="iteration $j$", ylabel="$(J^j - J^*)/J^*$", title="relative gap")
    for ax in (a1, a2):
        integer_ticks(ax, "x")
    a1.legend(loc="best")
    save_figure(fig, out_dir, "fig8_1_iteration_cost")

    nom = res.nominal
    picks = [j for j in THESIS["figure_8_2_iterations"] if j < len(nom)] or [len(nom) - 1]
    fig, axes = plt.subplots(1, len(picks), figsize=(4 * len(picks), 3.8), sharey=True,
                             squeeze=False, layout="constrained")
    for ax, j in zip(axes[0], picks):
        ss = np.concatenate([t.x for t in nom[:j]])
        ax.plot(ss[:, 0], ss[:, 1], "o", ms=3, color="tab:red", alpha=0.6,
                label="sampled safe set $\\mathcal{SS}^{j-1}$")
        ax.plot(opt["x"][:, 0], opt["x"][:, 1], "-", color="k", lw=1, label="optimum (8.19)")
        ax.plot(nom[j].x[:, 0], nom[j].x[:, 1], "s-", ms=3, color="tab:blue",
                label=f"nominal closed loop, $j$ = {j}")
        ax.set_title(f"iteration $j$ = {j}")
        ax.set_xlabel("$x_1$")
        ax.legend(fontsize=7, loc="best")
    axes[0, 0].set_ylabel("$x_2$")
    fig.suptitle("Fig. 8.2 analogue: nominal trajectories and safe set")
    save_figure(fig, out_dir, "fig8_2_trajectories")

    fig, (b1, b2) = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
    X = np.asarray(mc.x)
    for b in range(min(X.shape[0], 1000)):
        b1.plot(X[b, :, 0], X[b, :, 1], "-", color="tab:blue", lw=0.3, alpha=0.3)
    VE = np.asarray(sets.E_vertices)
    ang = np.argsort(np.arctan2(VE[:, 1], VE[:, 0]))
    for ax in (b1, b2):
        ax.fill(VE[ang, 0], VE[ang, 1], color="tab:green", alpha=0.3, label="$\\mathcal{E}$")
    b1.plot([-15, 15, 15, -15, -15], [-15, -15, 15, 15, -15], "k--", lw=1,
            label="$\\mathcal{X}$")
    b1.set(xlabel="$x_1$", ylabel="$x_2$", title=f"{X.shape[0]} Monte Carlo closed loops")
    b1.legend(loc="best", fontsize=8)
    for b in range(min(X.shape[0], 1000)):
        b2.plot(X[b, -10:, 0], X[b, -10:, 1], ".", color="tab:blue", ms=1, alpha=0.3)
    b2.set(xlabel="$x_1$", ylabel="$x_2$", title="the last 10 steps and $\\mathcal{E}$")
    fig.suptitle("Fig. 8.3 analogue")
    save_figure(fig, out_dir, "fig8_3_monte_carlo")
