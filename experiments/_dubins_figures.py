"""ch4-dubins' figures (Figs. 4.7-4.9 and Table 4.1 analogues) from plain data (lists or
arrays), so that `experiments._figworker` draws them in a process without JAX while the
command writes its results. Margins are set by hand (no tight crop: one draw per figure
less), as in `experiments._clqr_figures`."""

from __future__ import annotations

import numpy as np

from experiments._figworker import _call
from experiments._output import integer_ticks, save_figure


def figures(out, thesis: dict, x_first, x_last, u_last, costs) -> None:
    """The four figures of iteration j = len(costs) - 1: x_first [T0, 3] (the first feasible
    trajectory), x_last [T, 3] and u_last [T - 1, 2] (its closed loop), costs [j + 1];
    thesis: ch4_dubins.THESIS (obstacle, goal, bounds, Table 4.1). `jobs` gives them as four
    figure-worker jobs (drawn in parallel)."""
    for fn, *args in jobs(out, thesis, x_first, x_last, u_last, costs):
        _call({"fn": fn, "args": args})


def jobs(out, thesis: dict, x_first, x_last, u_last, costs) -> list[tuple]:
    """`figures` as (function, *arguments) jobs of `experiments._figworker`, one per figure."""
    j = len(costs) - 1
    here = __name__ + ":"
    return [(here + "fig4_7", out, thesis, x_first, x_last, j),
            (here + "fig4_8", out, thesis, u_last, j),
            (here + "fig4_9", out, x_last, j),
            (here + "table4_1", out, thesis, costs)]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fig4_7(out, thesis: dict, x_first, x_last, j: int) -> None:
    """Fig. 4.7: the first feasible trajectory and the closed loop of iteration j."""
    plt = _pyplot()
    x0, xl = np.asarray(x_first, dtype=float), np.asarray(x_last, dtype=float)
    zo, yo, ae, be = thesis["obstacle"]
    s = np.linspace(0, 2 * np.pi, 200)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.fill(zo + ae * np.cos(s), yo + be * np.sin(s), color="0.8", label="obstacle (4.26c)")
    ax.plot(x0[:, 0], x0[:, 1], "o-", ms=3, label=r"first feasible $\mathbf{x}^0$")
    ax.plot(xl[:, 0], xl[:, 1], "s-", ms=3, label=f"closed loop $\\mathbf{{x}}^{{{j}}}$")
    ax.plot(*thesis["goal"][:2], "k*", ms=10, label="$x_F$")
    ax.set_xlabel("$z$")
    ax.set_ylabel("$y$")
    ax.set_aspect("equal")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.set_title("Fig. 4.7: first feasible and last closed-loop trajectory")
    fig.subplots_adjust(left=0.08, right=0.64, bottom=0.12, top=0.92)
    save_figure(fig, out, "fig4_7_trajectories", tight=False)


def fig4_8(out, thesis: dict, u_last, j: int) -> None:
    """Fig. 4.8: the inputs of iteration j with their bounds."""
    plt = _pyplot()
    ul = np.asarray(u_last, dtype=float)
    fig, axs = plt.subplots(2, 1, figsize=(6, 4), sharex=True)
    for ax, col, bound, label, name in (
            (axs[0], 1, thesis["a_max"], rf"bounds $|a| \leq {thesis['a_max']:g}$",
             "acceleration $a$"),
            (axs[1], 0, thesis["theta_max"], r"bounds $|\theta| \leq \pi/2$",
             r"heading $\theta$ [rad]")):
        ax.step(np.arange(len(ul)), ul[:, col], where="post")
        ax.axhline(bound, ls=":", color="0.5", lw=1, label=label)
        ax.axhline(-bound, ls=":", color="0.5", lw=1)
        ax.set_ylabel(name)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    axs[1].set_xlabel("time step $t$")
    integer_ticks(axs[1], "x")
    axs[0].set_title(f"Fig. 4.8: inputs at iteration {j}")
    fig.subplots_adjust(left=0.13, right=0.66, bottom=0.12, top=0.92, hspace=0.12)
    save_figure(fig, out, "fig4_8_inputs", tight=False)


def fig4_9(out, x_last, j: int) -> None:
    """Fig. 4.9: the speed of iteration j."""
    plt = _pyplot()
    xl = np.asarray(x_last, dtype=float)
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.plot(xl[:, 2], "o-", ms=3)
    ax.set_xlabel("time step $t$")
    ax.set_ylabel("speed $v$")
    integer_ticks(ax, "x")
    ax.set_title(f"Fig. 4.9: speed at iteration {j}")
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.16, top=0.9)
    save_figure(fig, out, "fig4_9_speed", tight=False)


def table4_1(out, thesis: dict, costs) -> None:
    """Table 4.1 as a figure: T^j against j, ours and the thesis'."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot(costs, "o-", label="ours")
    tc = thesis["table_4_1_iteration_cost"]
    ax.plot(range(len(tc)), tc, "x--", label="Table 4.1")
    ax.set_xlabel("iteration $j$")
    ax.set_ylabel("$T^j$ (steps to reach $x_F$)")
    ax.set_title("Table 4.1: iteration cost (time steps)")
    integer_ticks(ax, "xy")
    ax.legend(loc="best")
    fig.subplots_adjust(left=0.14, right=0.96, bottom=0.16, top=0.9)
    save_figure(fig, out, "table4_1_iteration_cost", tight=False)
