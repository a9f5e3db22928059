"""Chapter 6's double integrator (6.26) set-up shared by the ch6-* experiments, and their
plotting helpers."""

from __future__ import annotations

import numpy as np

from experiments._args import nonneg_float, nonneg_int, positive_float, positive_int
from jlmpc.examples import ROBUST_U_BOUND as U_BOUND
from jlmpc.examples import ROBUST_W_BOUND as W_BOUND
from jlmpc.examples import ROBUST_X_BOUND as X_BOUND
from jlmpc.examples import robust_double_integrator
from jlmpc.robust.iteration import EXECUTORS, RobustProblem

__all__ = ["U_BOUND", "W_BOUND", "X_BOUND", "add_common_arguments", "problem",
           "plot_polygon", "reduction_entry", "terminal_value_grid"]
N = 3  # the thesis' horizon for (6.26)


def add_common_arguments(parser, R: int, iterations: int | None = None):
    parser.add_argument("--R", type=positive_int, default=R, help="roll-outs per iteration")
    if iterations is not None:
        parser.add_argument("--iterations", type=positive_int, default=iterations)
    parser.add_argument("--T", type=positive_int, default=40,
                        help="closed-loop steps (upper bound)")
    parser.add_argument("--seed", type=nonneg_int, default=0)
    parser.add_argument("--N", type=positive_int, default=N, help="horizon of (6.12)")
    parser.add_argument("--mrpi-epsilon", type=positive_float, default=1e-3,
                        help="outer approximation error of the mRPI set O (Rakovic et al.)")
    parser.add_argument("--workers", type=positive_int, default=None,
                        help="CPU processes for the closed loops (default: all)")
    parser.add_argument("--executor", choices=list(EXECUTORS), default="auto",
                        help="host: one LP at a time (DAQP, then Clarabel) in CPU processes; "
                             "jax: one batched interior-point solve per step over the "
                             "unfinished loops (the host re-solves what it does not solve); "
                             "auto (default): jax where JAX has an accelerator, else host; "
                             "jax-scan: a jitted vmapped scan of --T steps, LPs through "
                             "--backend")
    parser.add_argument("--backend", default="clarabel",
                        help="LP backend of the jax-scan executor")
    parser.add_argument("--envelope-rtol", type=nonneg_float, default=1e-3,
                        help="the stored points of CS~/Q~ reduced until Q~ is within this "
                             "fraction of its maximum (0: the exact Q~); bounds the LP "
                             "(jlmpc/robust/reduction.py)")
    parser.add_argument("--quick", action="store_true",
                        help="a small version (minutes on a 2-core machine)")


def problem(args, w_x: float = 1.0, w_u: float = 1.0) -> RobustProblem:
    """(6.26) with O the mRPI of the LQR gain for Q = I, R = 1, h = w_x |x|_O + w_u |u|_KO."""
    return robust_double_integrator(args.N, w_x, w_u, args.mrpi_epsilon)


def reduction_entry(record) -> dict:
    """The terminal reduction of one `RobustRecord` for results.json: the certified gap
    max(Q_S - Q~) on CS~, the points kept, the lower-hull points they were chosen from."""
    red = record.reduction
    if red is None:
        return {}
    return {"envelope_gap": red.gap, "lifted_kept": int(len(red.kept)),
            "lower_hull_points": red.candidates}


def plot_polygon(ax, V, **kw):
    """Closed outline of conv(V) [k, 2]."""
    from scipy.spatial import ConvexHull

    V = np.asarray(V)
    if len(V) >= 3:
        try:
            V = V[ConvexHull(V).vertices]
        except Exception:  # noqa: BLE001 (degenerate: draw the points in order)
            pass
    V = np.vstack([V, V[:1]])
    ax.plot(V[:, 0], V[:, 1], **kw)


def terminal_value_grid(terminal, lim, n: int = 121):
    """Q~ on a grid over [-lim, lim]^2, NaN outside CS~ (for contour plots)."""
    import jax.numpy as jnp

    g = np.linspace(-lim[0], lim[0], n), np.linspace(-lim[1], lim[1], n)
    X1, X2 = np.meshgrid(*g)
    pts = jnp.asarray(np.stack([X1, X2], axis=-1))
    inside = np.asarray(terminal.contains(pts, 1e-9))
    val = np.where(inside, np.asarray(terminal.value(pts)), np.nan)
    return X1, X2, val
