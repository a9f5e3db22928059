"""ch9-racing-oval / ch9-racing-lshape: the racing LMPC of Chapter 9 (Section 9.4).

Two path-following laps (~1.2 m/s, small input dither for identification), then LMPC laps
with the Table 9.1 parameters, on two plants: the JAX dynamic bicycle model with Pacejka
tyres (the public racing code's plant) and the MJX car. Figures 9.2-9.6: lap times,
trajectories coloured by speed, lateral acceleration, data points used per lap, per-step
computation times.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from experiments import _progress
from experiments._args import nonneg_int, positive_float, positive_int
from experiments._checkpoint import Checkpoint
from experiments._compare import AtMost, Close, Equal, row
from experiments._output import integer_ticks, log_scale, save_figure

G = 9.81
TRACK_NAMES = {"oval": "oval", "lshape": "l_shape"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="5 LMPC laps instead of --laps")
    parser.add_argument("--laps", type=positive_int, default=30, help="LMPC laps (thesis: ~34)")
    parser.add_argument("--path-laps", type=positive_int, default=2, help="path-following laps")
    parser.add_argument("--plants", default="bicycle,mjx",
                        help="comma-separated plants: bicycle, mjx")
    parser.add_argument("--mu", type=positive_float, default=0.8, help="friction (both plants)")
    parser.add_argument("--backend", default="osqp", choices=("osqp", "jax"))
    parser.add_argument("--seed", type=nonneg_int, default=0, help="path-following dither seed")
    parser.add_argument("--ay-margin", type=positive_float, default=0.9,
                        help="soft limit |v_x w_z| <= margin mu g on the predicted states "
                             "(0: off, the thesis' QP)")


def _plant(kind, track, mu):
    import jax
    import jax.numpy as jnp

    if kind == "bicycle":
        from rollouts.envs import bicycle as bic

        p = bic.BicycleParams(mu=mu)
        f = jax.jit(lambda x, u: bic.step(p, track, x, u))
    elif kind == "mjx":
        from rollouts.envs import car as carm

        step = carm.make_step(carm.load_car(mu=mu))
        f = jax.jit(lambda x, u: step(track, x, u))
    else:
        raise ValueError(f"--plants: unknown plant {kind!r} (expected bicycle or mjx)")
    return lambda x, u: np.asarray(f(jnp.asarray(x), jnp.asarray(u)))


def lateral_accel(xs, dt):
    """a_y = v_x w_z + dv_y/dt at the interval midpoints (T-1,) [m/s^2]."""
    mid = 0.5 * (xs[1:] + xs[:-1])
    return mid[:, 0] * mid[:, 2] + np.diff(xs[:, 1]) / dt


def convergence(lmpc_times, tol=0.03, window=5):
    """(converged lap time, index) or (nan, None) where the laps have not converged: the
    converged time is the median of the last `window` LMPC laps, and only if each of them is
    within tol of it; the index (0-based among LMPC laps) is the first lap after which every
    lap is within tol of it."""
    t = np.asarray(lmpc_times, float)
    if t.size < window:
        return np.nan, None
    conv = float(np.median(t[-window:]))
    within = np.abs(t - conv) <= tol * conv
    if not within[-window:].all():
        return np.nan, None
    k = next(k for k in range(t.size) if within[k:].all())
    return conv, k


def spread(lmpc_times, window=5) -> float:
    """(max - min) / median of the last `window` laps (nan if fewer)."""
    t = np.asarray(lmpc_times, float)[-window:]
    return float((t.max() - t.min()) / np.median(t)) if t.size >= window else float("nan")


def _summary(res, track, dt, mu, n_path):
    xs = res.states
    ay = lateral_accel(xs, dt)
    lap_times = np.asarray(res.lap_times)
    lmpc = lap_times[n_path:]
    conv, k = convergence(lmpc) if res.completed else (np.nan, None)
    steps = res.steps
    tb = np.array([s["time_build"] for s in steps]) * 1e3
    ts = np.array([s["time_solve"] for s in steps]) * 1e3
    tt = np.array([s["time_total"] for s in steps]) * 1e3
    ok = [s for s in steps if not s["fallback"]]
    lane = np.array([s["lane_slack"] for s in ok])
    term = np.array([s["terminal_slack"] for s in ok])
    starts = res.lap_starts
    per_lap_ay = [float(np.max(np.abs(ay[a:b]))) for a, b in zip(starts[:-1], starts[1:])]

    def q(v, p):
        return float(np.percentile(v, p)) if v.size else np.nan

    return {
        "lap_times": [{"lap": i, "kind": kind, "time_s": float(t),
                       "violations": int(v)} for i, (t, kind, v) in
                      enumerate(zip(lap_times, res.lap_kind, res.lap_violations))],
        "lap_times_s": lap_times.tolist(),
        "track_violations": int(sum(res.lap_violations)),
        "completed": bool(res.completed),
        "messages": res.messages,
        "converged_lap_time_s": conv,
        "converged_at_lmpc_lap": None if k is None else int(k + 1),
        "best_lap_time_s": float(np.min(lmpc)) if lmpc.size else np.nan,
        "peak_lateral_accel": float(np.max(np.abs(ay))),
        "peak_lateral_accel_over_mu_g": float(np.max(np.abs(ay)) / (mu * G)),
        "peak_lateral_accel_per_lap": per_lap_ay,
        "max_abs_e_y": float(np.max(np.abs(xs[:, 5]))),
        "max_speed": float(np.max(np.hypot(xs[:, 0], xs[:, 1]))),
        "points_used_per_lmpc_lap": res.points_used,
        "step_ms": {"build_median": q(tb, 50), "build_p95": q(tb, 95),
                    "solve_median": q(ts, 50), "solve_p95": q(ts, 95),
                    "total_median": q(tt, 50), "total_p95": q(tt, 95)},
        "fallback_steps": int(sum(s["fallback"] for s in steps)),
        "lmpc_steps": len(steps),
        "lane_slack": {"max": float(np.max(lane)) if lane.size else np.nan,
                       "steps_used": int(np.sum(lane > 1e-4))},
        "terminal_slack": {"max": float(np.max(term)) if term.size else np.nan,
                           "median": q(term, 50)},
    }


THESIS_CONVERGED_LAP = 29  # Figure 9.2: lap times fall until lap ~29


def _figures(out, name, runs, track, dt, n_path, mu=None):
    """Figures 9.2-9.6 analogues; `mu`: the friction coefficient (the +-mu g friction limit
    on the lateral acceleration, Figure 9.4)."""
    import matplotlib.pyplot as plt

    from rollouts.envs.plotting import plot_trajectory

    fig, ax = plt.subplots(figsize=(7, 4))
    last_lap = 0
    for plant, (res, _) in runs.items():
        t = np.asarray(res.lap_times)
        last_lap = max(last_lap, t.size - 1)
        ax.plot(np.arange(t.size), t, "o-", ms=3, label=plant)
    ax.axvspan(-0.5, n_path - 0.5, color="0.9", label="path following")
    if last_lap >= THESIS_CONVERGED_LAP:
        ax.axvline(THESIS_CONVERGED_LAP, ls="--", color="k", lw=1,
                   label=f"thesis: converged at lap ~{THESIS_CONVERGED_LAP}")
    ax.set_xlabel("lap")
    ax.set_ylabel("lap time [s]")
    integer_ticks(ax, "x")
    ax.legend(loc="best")
    ax.set_title(f"Figure 9.2 analogue: lap times ({name})")
    save_figure(fig, out, "lap_times")

    for plant, (res, _) in runs.items():
        n = len(res.lap_starts) - 1
        picks = sorted({0, min(n_path + 1, n - 1), n - 1})
        fig, axes = plt.subplots(1, len(picks), figsize=(5 * len(picks), 4.5),
                                 layout="constrained")
        for ax, j in zip(np.atleast_1d(axes), picks):
            a, b = res.lap_starts[j], res.lap_starts[j + 1] + 1
            sc = plot_trajectory(ax, track, res.states[a:b],
                                 f"{plant}: lap {j} ({res.lap_kind[j]}, "
                                 f"{res.lap_times[j]:.2f} s)")
            fig.colorbar(sc, ax=ax, label="speed [m/s]")
        fig.suptitle(f"Figure 9.3 analogue: trajectories coloured by speed ({name})")
        save_figure(fig, out, f"trajectories_{plant}")

        ay = lateral_accel(res.states, dt)
        fig, ax = plt.subplots(figsize=(8, 3.5))
        ax.plot(np.arange(ay.size) * dt, ay, lw=0.7, label="$a_y$")
        for k, s in enumerate(res.lap_starts):
            ax.axvline(s * dt, color="0.8", lw=0.5, label="lap start" if k == 0 else None)
        if mu is not None:
            for sign in (1, -1):
                ax.axhline(sign * mu * G, ls="--", color="k", lw=1,
                           label=(rf"friction limit $\pm\mu g$ = $\pm${mu * G:.2f} m/s$^2$ "
                                  rf"($\mu$ = {mu:g})") if sign > 0 else None)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("$a_y$ [m/s$^2$]")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
        ax.set_title(f"Figure 9.4 analogue: lateral acceleration ({plant}, {name})")
        save_figure(fig, out, f"lateral_accel_{plant}")

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for plant, (res, _) in runs.items():
        ax.plot(np.arange(len(res.points_used)) + n_path, res.points_used, "o-", ms=3,
                label=plant)
    ax.set_xlabel("lap")
    ax.set_ylabel("stored states used")
    integer_ticks(ax, "x")
    ax.set_title("Figure 9.5 analogue: data points in the safe set's iterations")
    ax.legend(loc="best")
    save_figure(fig, out, "points_used")

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for plant, (res, _) in runs.items():
        tb = np.array([s["time_build"] for s in res.steps]) * 1e3
        ts = np.array([s["time_solve"] for s in res.steps]) * 1e3
        axes[0].plot(ts, lw=0.6, label=plant)
        axes[1].plot(tb, lw=0.6, label=plant)
    for ax in axes:
        log_scale(ax, "y")  # the first step includes compilation
    axes[0].set_ylabel("QP solve [ms]")
    axes[1].set_ylabel("sys-ID + QP build [ms]")
    axes[1].set_xlabel("LMPC step")
    integer_ticks(axes[1], "x")
    axes[0].legend(loc="best")
    axes[0].set_title("Figure 9.6 analogue: computation per step")
    save_figure(fig, out, "computation_time")


def _drive(args, name, plant, f, track, cfg, laps, ctrl, start, save) -> dict:
    """The race of one plant (from `start`, a checkpoint after a lap), a line and a bar tick
    per lap; {"result": RaceResult, "clarabel_fallbacks", "wall_s" (of this call)}."""
    from jlmpc.racing import race

    base = 0 if start is None else start["clarabel_fallbacks"]
    done = 0 if start is None else len(start["race"].lap_kind)
    with _progress.bar(args, args.path_laps + laps, f"{name}/{plant}", initial=done,
                       unit="lap") as bar:
        def lap(j, T, kind, v):
            _progress.log(f"  [{name}/{plant}] lap {j:2d} {kind:5s} {T:6.2f} s"
                          f"{'  LEFT THE TRACK' if v else ''}")
            bar.update()

        def checkpoint(state):
            save({"race": state, "clarabel_fallbacks": base + ctrl.fallbacks})

        t0 = time.perf_counter()
        res = race(f, track, cfg, n_path_laps=args.path_laps, n_lmpc_laps=laps,
                   seed=args.seed, controller=ctrl, progress=lap,
                   start=None if start is None else start["race"], checkpoint=checkpoint)
        return {"result": res, "clarabel_fallbacks": base + ctrl.fallbacks,
                "wall_s": time.perf_counter() - t0}


def run_track(args, name: str) -> dict:
    from jlmpc.racing import RacingConfig, RacingLMPC
    from rollouts.envs import track as trk

    ckpt = Checkpoint.open(args, f"ch9-racing-{name}")
    track = trk.get_track(TRACK_NAMES[name])
    cfg = RacingConfig(lateral_accel_max=args.ay_margin * args.mu * G)
    laps = 5 if args.quick else args.laps
    plants = [p.strip() for p in args.plants.split(",") if p.strip()]
    runs, summaries, comparison = {}, {}, []
    for plant in plants:
        f = _plant(plant, track, args.mu)
        t0 = time.perf_counter()
        f(np.zeros(6), np.zeros(2))        # compile outside the timed loop
        compile_s = time.perf_counter() - t0
        ctrl = RacingLMPC(cfg, track, backend=args.backend)
        _progress.note(args, f"ch9-racing-{name}: {plant}: {args.path_laps} path-following "
                             f"laps, then {laps} LMPC laps")
        out = ckpt.stage(plant, lambda start, save, f=f, ctrl=ctrl, plant=plant: _drive(
            args, name, plant, f, track, cfg, laps, ctrl, start, save))
        res = out["result"]
        summ = _summary(res, track, cfg.dt, args.mu, args.path_laps)
        summ["wall_s"] = out["wall_s"]
        summ["plant_compile_s"] = compile_s
        summ["clarabel_fallback_solves"] = out["clarabel_fallbacks"]
        runs[plant] = (res, summ)
        summaries[plant] = summ
        lt = summ["lap_times_s"]
        lmpc_laps = lt[args.path_laps:]
        converged = np.isfinite(summ["converged_lap_time_s"])
        why = ("" if converged else
               ("run stopped early; " if not summ["completed"] else "")
               + f"not converged: the last 5 LMPC laps span {100 * spread(lmpc_laps):.1f}% "
               "(criterion: each within 3% of their median)"
               if len(lmpc_laps) >= 5 else f"not converged: only {len(lmpc_laps)} LMPC laps")
        comparison += [
            row(f"{plant}: path-following lap times [s]", lt[:args.path_laps],
                note="thesis: 2 laps at ~1.2 m/s (Fig. 9.3, blue)"),
            row(f"{plant}: LMPC lap times [s]", lmpc_laps,
                note="Fig. 9.2 (read off: falls until lap ~29)"),
            row(f"{plant}: converged lap time [s]",
                summ["converged_lap_time_s"] if converged else None,
                note=why or "median of the last 5 LMPC laps, each within 3% of it (the "
                            "authors' RacingLMPC run side by side is issue 19's benchmark)"),
            row(f"{plant}: converged at LMPC lap", summ["converged_at_lmpc_lap"], 29,
                Close(atol=2),
                why or "first LMPC lap after which all are within 3% of the converged time; "
                       "the thesis' 29 is read off Figure 9.2 (+-2 laps) for the BARC car on "
                       "its track: a different car, track and sys-ID data"),
            row(f"{plant}: peak |a_y| / (mu g)", summ["peak_lateral_accel_over_mu_g"], 1.0,
                Close(rtol=0.1),
                f"mu = {args.mu}; thesis: close to 1 g with mu = 1 (Fig. 9.4)"
                + ("" if summ["peak_lateral_accel_over_mu_g"] >= 0.9 else
                   "; the bicycle's Pacejka tyres understeer strongly (low cornering "
                   "stiffness, docs/CAR.md), so it never reaches the limit"
                   if plant == "bicycle" else
                   "; the laps have not converged: the car is still speeding up"
                   if not converged else "; below the friction limit")),
            row(f"{plant}: track violations (states)", summ["track_violations"], 0, Equal(),
                "the loop stops at a lap that leaves the track"
                if summ["track_violations"] else ""),
            row(f"{plant}: step time median [ms]", summ["step_ms"]["total_median"], 10.0,
                AtMost(), f"p95 {summ['step_ms']['total_p95']:.2f} ms; sys-ID + build + "
                          "solve + host; thesis: QP < 10 ms (the authors' RacingLMPC step is "
                          "timed side by side by experiments/bench/reference.py: "
                          "docs/BENCHMARKS.md)"),
            row(f"{plant}: max lane / terminal slack",
                [summ["lane_slack"]["max"], summ["terminal_slack"]["max"]],
                note="soft constraints (ours); lane slack in the plan, not the closed loop"),
        ]
    _figures(args.out, name, runs, track, cfg.dt, args.path_laps, mu=args.mu)
    first = summaries[plants[0]]
    return {
        "lap_times": first["lap_times"],
        "track_violations": int(sum(s["track_violations"] for s in summaries.values())),
        "plants": summaries,
        "thesis": {"figures": "9.2 lap times, 9.3 trajectories, 9.4 lateral acceleration, "
                              "9.5 data points, 9.6 computation time",
                   "converged_at_lap": 29, "peak_lateral_accel_g": "close to 1",
                   "qp_time_ms": "< 10 on average"},
        "comparison": comparison,
        "config": {"racing": {k: v for k, v in vars(cfg).items()}, "lmpc_laps": laps,
                   "track": TRACK_NAMES[name], "plants": plants},
    }
