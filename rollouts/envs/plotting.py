"""Track rendering with a trajectory colour-coded by speed (as Figure 9.3)."""

from __future__ import annotations

import numpy as np

from rollouts.envs import track as trk


def plot_track(ax, track: trk.Track, n: int = 2000):
    """Draws the centreline (dashed) and the two edges of `track` on matplotlib axes `ax`."""
    s = np.linspace(0.0, float(track.length), n)
    hw = float(track.half_width)
    for ey, style in ((0.0, "--"), (hw, "-"), (-hw, "-")):
        x, y, _ = trk.to_global(track, s, ey, 0.0)
        ax.plot(np.asarray(x), np.asarray(y), style, color="0.3" if ey else "g", lw=1)
    ax.set_aspect("equal")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")


def plot_trajectory(ax, track: trk.Track, states, title: str = ""):
    """Track plus the closed-loop positions of `states` (T, 6) in the thesis state, coloured by
    speed sqrt(v_x^2 + v_y^2); returns the scatter (for a colour bar)."""
    states = np.asarray(states)
    plot_track(ax, track)
    x, y, _ = trk.to_global(track, states[:, 4], states[:, 5], states[:, 3])
    speed = np.hypot(states[:, 0], states[:, 1])
    sc = ax.scatter(np.asarray(x), np.asarray(y), c=speed, s=6, cmap="jet")
    ax.set_title(title)
    return sc


def trajectory_figure(track: trk.Track, states, title: str = ""):
    """A new figure with `plot_trajectory` and a speed colour bar [m/s]."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 5))
    sc = plot_trajectory(ax, track, states, title)
    fig.colorbar(sc, ax=ax, label="speed [m/s]")
    return fig
