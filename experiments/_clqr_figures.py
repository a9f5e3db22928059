"""ch4-clqr's figures (Figs. 4.5 and 4.6 analogues) from plain data (lists or arrays), so
that `experiments._figworker` can draw them in a process without JAX. Margins are set by
hand, with no layout engine and no tight crop: each is a pass over every text of the figure
(about half of the plotting time)."""

from __future__ import annotations

import numpy as np

from experiments._output import integer_ticks, save_figure


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fig4_5(out_dir, k: int, x0, trajectories, x_opt) -> None:
    """Fig. 4.5 analogue of run k: the sampled safe set SS^{j-1}, the CLQR optimum and the
    LMPC's closed loop at iterations 1, 2, 4 and the last; trajectories: the states [L, n] of
    each stored iteration (0 first), x_opt [T, n]."""
    plt = _pyplot()
    trajs = [np.asarray(x, dtype=float) for x in trajectories]
    x_opt = np.asarray(x_opt, dtype=float)
    picks = sorted({j for j in (1, 2, 4, len(trajs) - 1) if 1 <= j < len(trajs)})
    fig, axes = plt.subplots(1, len(picks), figsize=(4 * len(picks), 3.8), sharey=True,
                             squeeze=False)
    fig.subplots_adjust(left=0.6 / fig.get_figwidth(), right=0.99, bottom=0.13, top=0.84,
                        wspace=0.08)
    for ax, j in zip(axes[0], picks):
        ss = np.concatenate(trajs[:j])
        ax.plot(ss[:, 0], ss[:, 1], "o", ms=3, color="tab:blue", alpha=0.5,
                label="sampled safe set $\\mathcal{SS}^{j-1}$")
        ax.plot(x_opt[:, 0], x_opt[:, 1], "-", color="k", lw=1, label="CLQR optimum")
        ax.plot(trajs[j][:, 0], trajs[j][:, 1], "s-", ms=3, color="tab:red",
                label=f"LMPC, iteration {j}")
        ax.set_title(f"iteration $j$ = {j}")
        ax.set_xlabel("$x_1$")
        ax.legend(fontsize=7, loc="best")
    axes[0, 0].set_ylabel("$x_2$")
    fig.suptitle(f"Fig. 4.5 analogue, $x_0$ = {list(x0)}")
    save_figure(fig, out_dir, f"fig4_5_trajectories_run{k}", tight=False)


def fig4_6(out_dir, runs, converged_gap: float) -> None:
    """Fig. 4.6 analogue: iteration cost and relative gap per iteration of each run (dicts
    with "x0", "iteration_cost", "optimal_cost", "relative_gap"); the thesis' gap as a line."""
    plt = _pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    fig.subplots_adjust(left=0.08, right=0.99, bottom=0.12, top=0.92, wspace=0.22)
    for n, run in enumerate(runs):
        J = np.asarray(run["iteration_cost"])
        line, = a1.plot(np.arange(len(J)), J, "o-", label=f"$x_0$ = {run['x0']}")
        a1.axhline(run["optimal_cost"], ls="--", color=line.get_color(), lw=1,
                   label="CLQR optimum" if n == 0 else None)
        gap = np.maximum(np.asarray(run["relative_gap"]), 1e-16)
        a2.semilogy(np.arange(len(J)), gap, "o-", label=f"$x_0$ = {run['x0']}")
    a1.set(xlabel="iteration $j$", ylabel="iteration cost $J^j_{0\\to\\infty}(x_0)$",
           title="Fig. 4.6 analogue: iteration cost")
    a2.set(xlabel="iteration $j$", ylabel="relative gap to the CLQR optimum",
           title="relative gap $(J^j - J^*) / J^*$")
    a2.axhline(converged_gap, ls=":", color="k", label="thesis: $10^{-10}$ (1e-8 %)")
    for ax in (a1, a2):
        integer_ticks(ax, "x")
        ax.legend(loc="best")
    save_figure(fig, out_dir, "fig4_6_iteration_cost", tight=False)
