"""The Chapter 5 experiments' figures from plain data (lists or arrays, no JAX), so that
`experiments._figworker` can draw them in its own process: T^j and the time per step against
the iteration index, and ch5-obstacle's Figures 5.5-5.8."""

from __future__ import annotations

import numpy as np

from experiments._figworker import _call
from experiments._output import integer_ticks, save_figure


def _plot_per_iteration(runs, key, first, ylabel, out_dir, name, title, thesis=None,
                        integer_y=False):
    """`key` of each run against the iteration index j = first, first + 1, ...; `thesis`:
    (value, label) of a horizontal reference line."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for r in runs:
        ax.plot(range(first, first + len(r[key])), r[key], "o-", label=f"P={r['P']}, i={r['i']}")
    if thesis is not None:
        ax.axhline(thesis[0], ls="--", color="k", lw=1, label=thesis[1])
    ax.set_xlabel("iteration $j$")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    integer_ticks(ax, "xy" if integer_y else "x")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return save_figure(fig, out_dir, name)


def plot_steps(runs, out_dir, name, title, thesis_steps=None, thesis_figure="the thesis"):
    """T^j against j; `thesis_steps`: the thesis' converged T^j (a reference line)."""
    thesis = None
    if thesis_steps is not None:
        thesis = (thesis_steps, f"{thesis_figure}: converged $T^j$ = {thesis_steps}")
    return _plot_per_iteration(runs, "steps", 0, "$T^j$ (steps to reach $x_F$)", out_dir,
                               name, title, thesis=thesis, integer_y=True)


def bound_lines(ax, bound, symbol):
    """Dotted lines at +-bound, one legend entry "$|symbol| <= bound$" (input constraints)."""
    ax.axhline(bound, ls=":", color="0.5", lw=1, label=rf"bounds $|{symbol}| \leq {bound:g}$")
    ax.axhline(-bound, ls=":", color="0.5", lw=1)


def plot_step_time(runs, out_dir, name, title):
    return _plot_per_iteration(runs, "median_step_ms", 1,
                               "median time per closed-loop step [ms]", out_dir, name, title)


def obstacle(out, thesis: dict, runs: list, first_x) -> None:
    """ch5-obstacle's Figures 5.5-5.8: runs as `experiments._ch5.run_configs` returns them
    (the keys P, i, steps, median_step_ms for all; iterations_x, x_final, u_final for the
    first), first_x [T0, 3] the first feasible trajectory; thesis: ch5_obstacle.THESIS.
    `obstacle_jobs` gives them as four figure-worker jobs (drawn in parallel)."""
    for fn, *args in obstacle_jobs(out, thesis, runs, first_x):
        _call({"fn": fn, "args": args})


def obstacle_jobs(out, thesis: dict, runs: list, first_x) -> list[tuple]:
    """`obstacle` as (function, *arguments) jobs of `experiments._figworker`, one per figure,
    each with the data it draws."""
    here = __name__ + ":"
    per_iteration = [{k: r[k] for k in ("P", "i", "steps", "median_step_ms")} for r in runs]
    r = runs[0]
    return [(here + "obstacle_steps", out, thesis, per_iteration),
            (here + "plot_step_time", per_iteration, out, "fig5_6_time_per_step",
             "Fig. 5.6 analogue: MI time-varying LMPC, time per step"),
            (here + "obstacle_trajectories", out, r, first_x),
            (here + "obstacle_inputs", out, thesis, r)]


def obstacle_steps(out, thesis: dict, runs: list) -> None:
    """Fig. 5.5: T^j against j for every policy, with the thesis' converged T^j."""
    plot_steps(runs, out, "fig5_5_iteration_steps", "Fig. 5.5 analogue: obstacle avoidance",
               thesis_steps=thesis["converged_steps"], thesis_figure="Fig. 5.5")


def obstacle_trajectories(out, r: dict, first_x) -> None:
    """Fig. 5.7: the first feasible trajectory, the stored states and the last closed loop of
    policy `r` (keys P, i, steps, iterations_x, x_final)."""
    import matplotlib.pyplot as plt

    first_x = np.asarray(first_x, dtype=float)
    fig, ax = plt.subplots(figsize=(6, 4))
    th = np.linspace(0, 2 * np.pi, 200)
    ax.fill(27 + 8 * np.cos(th), -1 + 6 * np.sin(th), color="0.8", label="obstacle")
    ax.plot(first_x[:, 0], first_x[:, 1], "k.-",
            label=f"first feasible ({len(first_x) - 1} steps)")
    for k, x in enumerate(r["iterations_x"]):
        x = np.asarray(x, dtype=float)
        ax.plot(x[:, 0], x[:, 1], ".", color="tab:blue", ms=3,
                label="stored states" if k == 0 else None)
    x = np.asarray(r["x_final"], dtype=float)
    ax.plot(x[:, 0], x[:, 1], "o-", color="tab:red", ms=3,
            label=f"iteration {len(r['steps']) - 1} ({r['steps'][-1]} steps)")
    ax.set_aspect("equal")
    ax.set_xlabel("$x$")
    ax.set_ylabel("$y$")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.set_title(f"Fig. 5.7 analogue: P={r['P']}, i={r['i']}")
    save_figure(fig, out, "fig5_7_trajectories")


def obstacle_inputs(out, thesis: dict, r: dict) -> None:
    """Fig. 5.8: the acceleration and the speed of policy `r`'s last closed loop (keys P, i,
    x_final, u_final), with the thesis' braking step."""
    import matplotlib.pyplot as plt

    x = np.asarray(r["x_final"], dtype=float)
    fig, axs = plt.subplots(2, 1, figsize=(5, 4), sharex=True)
    ua = np.asarray(r["u_final"], dtype=float)
    axs[0].step(range(len(ua)), ua[:, 1], where="post", label="ours")
    bound_lines(axs[0], 1.0, "a")
    axs[0].axvline(thesis["steps_before_braking"], ls="--", color="k", lw=1,
                   label=f"thesis: braking from $t$ = {thesis['steps_before_braking']}")
    axs[0].set_ylabel("acceleration $a$")
    axs[0].set_title(f"Fig. 5.8 analogue: P={r['P']}, i={r['i']}, at convergence")
    axs[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    axs[1].plot(x[:, 2], "o-")
    axs[1].set_ylabel("speed $v$")
    axs[1].set_xlabel("time step $t$")
    integer_ticks(axs[1], "x")
    save_figure(fig, out, "fig5_8_acceleration_speed")
