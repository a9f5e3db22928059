"""Section 6.6.2: the sample-based convex safe set CS~^1 (6.19) and Q-function Q~^1 (6.24)
from R = 100 and R = 1000 roll-outs of the first robust LMPC policy, and Monte Carlo
estimates of eps (6.20: a state of CS~^1 leaves it) and gamma (6.25: Q~^1 does not decrease)
with Wilson confidence intervals. Figures 6.2-6.4."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from experiments import _progress, _robust
from experiments._args import nonneg_float, positive_int
from experiments._checkpoint import Checkpoint
from experiments._compare import Close, Equal, InInterval, row
from experiments._output import save_figure
from jlmpc.examples import double_integrator
from jlmpc.polytopes import from_vertices
from jlmpc.robust.host_loops import host_closed_loops
from jlmpc.robust.iteration import next_terminal, run_robust_iteration
from jlmpc.robust.sample_based import RolloutData, sample_based_sets
from jlmpc.terminals import polyhedral_terminal
from rollouts.disturbances import box_uniform
from rollouts.monte_carlo import proportion

DESCRIPTION = "Sec. 6.6.2: CS~1 and Q~1 from R = 100 / 1000 roll-outs; eps and gamma by Monte Carlo"

THESIS = {"R": [100, 1000], "eps": [0.036, 0.003], "gamma": [0.101, 0.043],
          "monte_carlo": 1000}


def add_arguments(parser):
    _robust.add_common_arguments(parser, R=1000)
    parser.add_argument("--Rs", type=positive_int, nargs="+", default=[100, 1000],
                        help="roll-out counts compared (nested: the first R of one stream)")
    parser.add_argument("--monte-carlo", type=positive_int, default=1000,
                        help="fresh closed loops for the eps / gamma estimates")
    parser.add_argument("--explore-margin", type=nonneg_float, default=1e-6)


def _subset(data: RolloutData, R: int) -> RolloutData:
    return RolloutData(data.x[:R], data.u[:R], data.valid[:R])


def _outer_reachable(x0, u0, steps):
    """Outer bounds of R_t (6.5): R_1 = A x0 + B u0 + W exactly (one input), then
    R_{t+1} in A R_t + B U + W (any admissible input), by vertex propagation."""
    from scipy.spatial import ConvexHull

    sys = double_integrator()
    A, B = np.asarray(sys.A), np.asarray(sys.B)
    w, ub = _robust.W_BOUND, _robust.U_BOUND
    VW = np.array([[a, b] for a in (-w, w) for b in (-w, w)])
    VU = np.array([[-ub], [ub]])
    R = [(A @ x0 + B @ u0)[None] + VW]
    for _ in range(steps - 1):
        pts = (R[-1] @ A.T)[:, None, None] + (VU @ B.T)[None, :, None] + VW[None, None]
        pts = pts.reshape(-1, 2)
        R.append(pts[ConvexHull(pts).vertices])
    return R


def _transitions(hl):
    """(x_t, u_t, x_{t+1}) of every step taken before arrival in O."""
    u_ok = np.isfinite(hl.u).all(-1)
    x_next_ok = np.isfinite(hl.x[:, 1:]).all(-1)
    m = u_ok & x_next_ok
    return hl.x[:, :-1][m], hl.u[m], hl.x[:, 1:][m]


def run(args) -> dict:
    ckpt = Checkpoint.open(args, "ch6-approximation")
    if args.quick:
        args.Rs = [min(r, 100) for r in args.Rs]
        args.Rs = sorted(set([max(10, args.Rs[0] // 5)] + args.Rs[-1:]))
        args.monte_carlo = min(args.monte_carlo, 200)
    Rs = sorted(args.Rs)
    prob = _robust.problem(args)
    lp = prob.ctrl.lp(polyhedral_terminal(prob.O))       # pi^1: CS~^0 = O, Q~^0 = 0
    x0, status = prob.ctrl.explore(lp, [-1.0, 0.0], args.explore_margin)
    k_data, k_mc = jax.random.split(jax.random.PRNGKey(args.seed))
    box = ([-_robust.W_BOUND] * 2, [_robust.W_BOUND] * 2)
    ws = box_uniform(k_data, *box, (Rs[-1], args.T))
    _progress.note(args, f"ch6-approximation: {Rs[-1]} closed loops of pi^1, then "
                         f"{args.monte_carlo} Monte Carlo loops")
    res = ckpt.stage("data", lambda start, save: run_robust_iteration(
        prob, polyhedral_terminal(prob.O), x0, ws, args.executor, args.backend, args.workers))
    terminals, lifted = {}, {}
    for R in Rs:
        pts, vals, _ = sample_based_sets(prob.stage_cost, _subset(res.data, R), prob.O_vertices)
        lifted[R] = (pts, vals)
        terminals[R] = next_terminal([lifted[R]])
    # nested stream: CS~(R_large) contains CS~(R_small)
    big = terminals[Rs[-1]]
    nested = all(bool(jnp.all(big.contains(jnp.asarray(lifted[R][0]), 1e-9))) for R in Rs)
    # inner approximation: sampled states at t inside outer bounds of the reachable sets
    u0 = res.u[0, 0]
    steps = int(res.arrival.max())
    outer = _outer_reachable(x0, u0, steps)
    inner_ok = True
    for t in range(1, steps + 1):
        H = from_vertices(outer[t - 1])
        xt = res.x[:, t][np.asarray(res.data.valid)[:, t]]
        inner_ok &= bool(np.all(np.asarray(H.contains(jnp.asarray(xt), 1e-7))))
    # Monte Carlo of the same closed loop with fresh disturbances
    ws_mc = box_uniform(k_mc, *box, (args.monte_carlo, args.T))
    _progress.note(args, f"ch6-approximation: {args.monte_carlo} Monte Carlo closed loops")
    hl = ckpt.stage("monte_carlo", lambda start, save: host_closed_loops(
        prob.ctrl, lp, prob.O, x0, ws_mc, args.workers))
    xt, ut, xn = _transitions(hl)
    stats = {}
    h = np.asarray(jax.vmap(prob.stage_cost)(jnp.asarray(xt), jnp.asarray(ut)))
    for R in Rs:
        T_ = terminals[R]
        in_t = np.asarray(T_.contains(jnp.asarray(xt), 1e-9))
        in_n = np.asarray(T_.contains(jnp.asarray(xn), 1e-9))
        eps = proportion(~in_n[in_t])
        Qt, Qn = np.asarray(T_.value(jnp.asarray(xt))), np.asarray(T_.value(jnp.asarray(xn)))
        both = in_t & in_n
        tol = 1e-9 * max(1.0, float(np.max(np.abs(Qt[in_t]))))
        increase = Qn[both] + h[both] - Qt[both] > tol
        gamma = proportion(increase)
        gamma_with_exits = proportion(np.concatenate([increase, np.ones((~in_n[in_t]).sum(),
                                                                        bool)]))
        stats[R] = {"eps": eps._asdict(), "gamma": gamma._asdict(),
                    "gamma_counting_exits": gamma_with_exits._asdict(),
                    "cs_vertices": int(np.asarray(T_.h_mask).sum()),
                    "q_pieces": int(np.asarray(T_.g_mask).sum()),
                    "points": int(len(lifted[R][0]))}
    rows = []
    for R in Rs:
        th_i = THESIS["R"].index(R) if R in THESIS["R"] else None
        e, g = stats[R]["eps"], stats[R]["gamma"]
        for key, est in (("eps", e), ("gamma", g)):
            th = THESIS[key][th_i] if th_i is not None else None
            inside = th is not None and est["low"] <= th <= est["high"]
            rows.append(row(f"{key}, R={R}", round(est["estimate"], 4), th,
                            InInterval(est["low"], est["high"], "our 95% Wilson CI"),
                            f"{est['total']} {'states' if key == 'eps' else 'steps'}"
                            + ("" if th is None or inside else
                               "; the thesis' value lies outside our interval; cause not "
                               "isolated (definition of (6.20)/(6.25) as we read it: "
                               "docs/ROBUST.md)")))
    rows += [row("x0^1 (position)", round(float(x0[0]), 4), -2.00, Close(atol=0.01),
                 "Table 6.1 gives two decimals; O is an outer eps-approximation of the mRPI "
                 "set (epsilon 1e-3)"),
             row(f"CS~(R={Rs[-1]}) contains CS~(R={Rs[0]})", nested, True, Equal(),
                 "" if nested else "more roll-outs must give a larger sampled safe set"),
             row("sampled R~_t inside outer bounds of R_t", inner_ok, True, Equal(),
                 "R_1 exact, R_t>1 outer (any admissible input)")]
    plot(prob, res, Rs, terminals, outer, args.out)
    return {"x0": x0, "explore_status": status.name, "R": Rs, "statistics": stats,
            "nested": nested, "inner_approximation": inner_ok,
            "monte_carlo": args.monte_carlo, "thesis": THESIS, "comparison": rows}


def plot(prob, res, Rs, terminals, outer, out):
    import matplotlib.pyplot as plt

    valid = np.asarray(res.data.valid)
    fig, ax = plt.subplots(figsize=(6, 4))
    _robust.plot_polygon(ax, prob.O_vertices, color="k", label=r"$\mathcal{O}$")
    for t in range(1, len(outer) + 1):
        pts = res.x[:, t][valid[:, t]]
        if len(pts) > 2:
            _robust.plot_polygon(ax, pts, color="tab:blue", lw=1,
                                 label=rf"$\tilde{{\mathcal{{R}}}}_t$ (R={Rs[-1]})"
                                 if t == 1 else None)
        _robust.plot_polygon(ax, outer[t - 1], color="tab:red", ls="--", lw=0.8,
                             label=r"$\mathcal{R}_t$ (exact $t$=1, outer $t$>1)"
                             if t == 1 else None)
    ax.legend(fontsize=7, loc="best")
    ax.set(xlabel="$x_1$", ylabel="$x_2$", title="Fig. 6.2: approximated reachable sets")
    save_figure(fig, out, "fig6_2_reachable_sets")
    fig, ax = plt.subplots(figsize=(6, 4))
    for R, c in zip(Rs, ["tab:orange", "tab:green", "tab:purple"]):
        for t in range(1, valid.shape[1]):
            pts = res.x[:R, t][valid[:R, t]]
            if len(pts) > 2:
                _robust.plot_polygon(ax, pts, color=c, lw=0.8,
                                     label=rf"$\tilde{{\mathcal{{R}}}}_t$, R={R}"
                                     if t == 1 else None)
    _robust.plot_polygon(ax, prob.O_vertices, color="k", label=r"$\mathcal{O}$")
    ax.legend(fontsize=7, loc="best")
    ax.set(xlabel="$x_1$", ylabel="$x_2$",
           title=r"Fig. 6.3: $\tilde{\mathcal{R}}_t$ for " + f"{len(Rs)} values of R")
    save_figure(fig, out, "fig6_3_safe_sets")
    fig, axes = plt.subplots(1, len(Rs), figsize=(5 * len(Rs), 4), squeeze=False,
                             layout="constrained")
    for ax, R in zip(axes[0], Rs):
        X1, X2, V = _robust.terminal_value_grid(terminals[R], (2.5, 1.5), 151)
        cs = ax.contourf(X1, X2, V, levels=20)
        fig.colorbar(cs, ax=ax, label=r"$\tilde{Q}^1(x)$")
        ax.set(title=rf"$\tilde{{Q}}^1$ on $\tilde{{\mathcal{{C}}}}\mathcal{{S}}^1$, R={R}",
               xlabel="$x_1$", ylabel="$x_2$")
    fig.suptitle("Fig. 6.4 analogue: approximated value function")
    save_figure(fig, out, "fig6_4_value_function")
