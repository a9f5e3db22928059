"""ch10-racing-oval / ch10-racing-lshape: the local data-based policy (10.11)-(10.12) on the
MJX car after the racing LMPC (Section 10.4.2).

The first 29 laps (2 path-following laps, then 27 LMPC laps of Chapter 9, Table 9.1
parameters) are those of `ch9-racing-*`; from lap 30 the local data-based policy drives, on
the latest M = 8 laps with K = 10 stored states per lap (80 multipliers), nearest in s. The
thesis' LP needs the state inside the hull of the selected states, which the MJX car (a
nonlinear plant) leaves at almost every step; we therefore solve its exact-penalty relaxation
(`--penalty`, docs/DATABASED.md) and count a step whose state is farther than
`--max-residual` from that hull as outside the safe set: that step is the LMPC's, as is a
step whose multipliers combine inputs spread wider than `--max-spread` (not in the thesis;
docs/DATABASED.md, "The spread check"). Lap times
of both phases, track violations, the share of data-based steps, and the per-step times of
both controllers (Table 10.3). Figures 10.2-10.5 analogues.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from experiments import _progress
from experiments._args import nonneg_float, nonneg_int, positive_float, positive_int
from experiments._checkpoint import Checkpoint
from experiments._compare import AtMost, Equal, row
from experiments._output import integer_ticks, log_scale, save_figure
from experiments.ch9_racing import TRACK_NAMES, G, _plant, lateral_accel

#: the relaxed policy's acceptance (per coordinate): on the L-shape a single 0.05 bound let
#: the car leave the track in the first data-based lap (docs/DATABASED.md)
MAX_RESIDUAL = (0.05, 0.05, 0.05, 0.02, 0.05, 0.01)

#: the spread check (not in the thesis): a data-based step combining steering inputs more
#: than 5 mrad apart (lambda-weighted mean) is the LMPC's (docs/DATABASED.md, "The spread check")
MAX_SPREAD = (0.005, float("inf"))

THESIS = {"laps_lmpc": 29, "M": 8, "K": 10, "multipliers": 80,
          "step_ms": {"lmpc": {"mean": 29.5, "min": 21.8, "max": 50.0, "std": 6.1},
                      "data_based": {"mean": 1.3, "min": 1.1, "max": 2.3, "std": 0.2}},
          "speedup_mean": 29.5 / 1.3,
          "lap_times": "the data-based policy replicates the best LMPC lap times (Fig. 10.3)"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true",
                        help="8 LMPC laps and 2 data-based laps (M = 8 needs 8 laps before)")
    parser.add_argument("--laps", type=positive_int, default=27,
                        help="LMPC laps after the 2 path-following ones (thesis: 29 laps in all)")
    parser.add_argument("--data-laps", type=positive_int, default=5,
                        help="laps of the data-based policy")
    parser.add_argument("--M", type=positive_int, default=8, help="latest laps used (10.11)")
    parser.add_argument("--K", type=positive_int, default=10, help="stored states per lap")
    parser.add_argument("--penalty", type=positive_float, default=100.0,
                        help="exact-penalty weight of the relaxed equality (0 < ...); the "
                             "thesis' exact LP is --max-residual 0 with any penalty")
    parser.add_argument("--max-residual", type=nonneg_float, nargs="+",
                        default=list(MAX_RESIDUAL),
                        help="one number or 6 (v_x, v_y, w_z, e_psi, s, e_y): a state farther "
                             "than this from the hull of the selected states is outside the "
                             "safe set, and the LMPC takes that step (default: tighter on "
                             "e_psi and e_y, the coordinates that keep the car on the track)")
    parser.add_argument("--max-spread", type=nonneg_float, nargs=2, default=list(MAX_SPREAD),
                        metavar=("STEER", "ACCEL"),
                        help="a data-based step whose multipliers combine inputs spread wider "
                             "than this (sum lam_k |u_k - u|: steering [rad], acceleration "
                             "[m/s^2]; inf: no bound) is the LMPC's: on the nonlinear car the "
                             "combined input reaches the combined successor only up to a term "
                             "in that spread (docs/DATABASED.md; not in the thesis; "
                             "default: 0.005 inf; 'inf inf' turns it off)")
    parser.add_argument("--mu", type=positive_float, default=0.8, help="friction")
    parser.add_argument("--ay-margin", type=positive_float, default=0.9,
                        help="the LMPC's soft limit |v_x w_z| <= margin mu g (as ch9)")
    parser.add_argument("--lmpc-plan", choices=("lap", "data"), default="lap",
                        help="the candidate plan of an LMPC step after data-based steps: the "
                             "last lap's stored states from the nearest in s, or the data's "
                             "own prediction (the last multipliers on the stored successors)")
    parser.add_argument("--lmpc-backend", choices=("osqp", "clarabel"), default=None,
                        help="the QP solver of the LMPC's steps in the data-based laps (default: "
                             "the LMPC laps' warm-started OSQP; clarabel: an interior point, "
                             "independent of the warm start a hand-over resets)")
    parser.add_argument("--stored", choices=("lmpc", "latest"), default="lmpc",
                        help="the M laps the data-based policy stores: the last M laps "
                             "before the data phase (the LMPC's; with --quick the path-following "
                             "laps too), as Section 10.4.2 builds SS (default), or the latest M "
                             "laps (from the second data lap on, data laps among them)")
    parser.add_argument("--seed", type=nonneg_int, default=0)


def _residual(values):
    if len(values) not in (1, 6):
        import sys

        print(f"jlmpc: error: argument --max-residual: expected 1 or 6 numbers, got "
              f"{len(values)}", file=sys.stderr)
        raise SystemExit(2)
    return float(values[0]) if len(values) == 1 else tuple(map(float, values))


def _stats(ms) -> dict:
    ms = np.asarray(ms, float)
    return {"mean": float(ms.mean()), "min": float(ms.min()), "max": float(ms.max()),
            "std": float(ms.std()), "median": float(np.median(ms))} if ms.size else {}


def _summary(res, n_path, n_lmpc, dt, mu) -> dict:
    lt = np.asarray(res.lap_times)
    kinds = list(res.lap_kind)
    lmpc = [t for t, k in zip(lt, kinds) if k == "lmpc"]
    data = [t for t, k in zip(lt, kinds) if k == "data"]
    ds = res.data_steps
    used = [d for d in ds if not d["lmpc"]]
    # the LMPC's steps of its laps after the first one (the first includes JAX compilation)
    lm_ms = [s["time_total"] * 1e3 for s in res.steps if n_path < s["lap"] < n_path + n_lmpc]
    db_ms = [d["time_total"] * 1e3 for d in used]
    ay = lateral_accel(res.states, dt)
    best = float(min(lmpc)) if lmpc else float("nan")
    return {
        "lap_times": [{"lap": i, "kind": k, "time_s": float(t), "violations": int(v)}
                      for i, (t, k, v) in enumerate(zip(lt, kinds, res.lap_violations))],
        "lap_times_s": lt.tolist(),
        "track_violations": int(sum(res.lap_violations)),
        "completed": bool(res.completed),
        "messages": res.messages,
        "best_lmpc_lap_s": best,
        "data_lap_times_s": [float(t) for t in data],
        "data_vs_best_lmpc": [float(t / best - 1.0) for t in data],
        "data_steps": len(ds),
        "data_steps_used": len(used),
        "data_steps_lmpc": len(ds) - len(used),
        # why the LMPC took a step (`DataBasedRacer.rejection`)
        "data_steps_rejected": {why: sum(d.get("rejected") == why for d in ds)
                                for why in ("status", "residual", "spread")},
        "residual_median": float(np.median([d["residual"] for d in ds])) if ds else None,
        "step_ms": {"lmpc": _stats(lm_ms), "data_based": _stats(db_ms),
                    # of the data-based steps: the selection K^j(x) and the LP alone (the
                    # rest of time_total is the loop's bookkeeping around them)
                    "data_based_select": _stats([d["time_select"] * 1e3 for d in used]),
                    "data_based_lp": _stats([d["time_solve"] * 1e3 for d in used])},
        "peak_lateral_accel_over_mu_g": float(np.max(np.abs(ay)) / (mu * G)),
    }


def _figures(out, name, res, track, n_path, summ, suffix):
    import matplotlib.pyplot as plt

    from rollouts.envs.plotting import plot_trajectory

    lt = np.asarray(res.lap_times)
    kinds = np.asarray(res.lap_kind)
    fig, ax = plt.subplots(figsize=(7, 4))
    for kind, mk in (("path", "s"), ("lmpc", "o"), ("data", "^")):
        idx = np.nonzero(kinds == kind)[0]
        ax.plot(idx, lt[idx], mk, ms=4, label={"path": "path following", "lmpc": "LMPC (Ch. 9)",
                                               "data": "local data-based policy"}[kind])
    ax.axhline(summ["best_lmpc_lap_s"], ls="--", color="k", lw=1, label="best LMPC lap")
    ax.set(xlabel="lap", ylabel="lap time [s]",
           title=f"Figure 10.3 analogue: lap times ({name}, MJX car)")
    integer_ticks(ax, "x")
    ax.legend(loc="best")
    save_figure(fig, out, f"fig10_3_lap_times_{suffix}")

    data_laps = np.nonzero(kinds == "data")[0]
    lmpc_laps = np.nonzero(kinds == "lmpc")[0]
    picks = [int(lmpc_laps[-1])] + [int(j) for j in data_laps[-1:]]
    fig, axes = plt.subplots(1, len(picks), figsize=(5.5 * len(picks), 4.5),
                             layout="constrained")
    for ax, j in zip(np.atleast_1d(axes), picks):
        a, b = res.lap_starts[j], res.lap_starts[j + 1] + 1
        sc = plot_trajectory(ax, track, res.states[a:b],
                             f"lap {j} ({res.lap_kind[j]}, {res.lap_times[j]:.2f} s)")
        fig.colorbar(sc, ax=ax, label="speed [m/s]")
    fig.suptitle(f"Figures 10.2 / 10.4-10.5 analogue: LMPC vs data-based lap ({name})")
    save_figure(fig, out, f"fig10_2_trajectories_{suffix}")

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True, layout="constrained")
    for j, style in zip(picks, ("-", "--")):
        a, b = res.lap_starts[j], res.lap_starts[j + 1]
        s = res.states[a:b, 4] - j * track.length
        for ax, k, lab in zip(axes, (0, 1), ("steering $\\delta$ [rad]", "acceleration [m/s$^2$]")):
            ax.plot(s, res.inputs[a:b, k], style, lw=0.9, label=f"lap {j} ({res.lap_kind[j]})")
            ax.set_ylabel(lab)
    axes[1].set_xlabel("s [m]")
    axes[0].legend(loc="best")
    axes[0].set_title("Figures 10.4-10.5 analogue: inputs of the LMPC and data-based laps")
    save_figure(fig, out, f"fig10_4_inputs_{suffix}")

    fig, ax = plt.subplots(figsize=(7, 3.5))
    lm = np.array([s["time_total"] for s in res.steps]) * 1e3
    db = np.array([d["time_total"] for d in res.data_steps if not d["lmpc"]]) * 1e3
    ax.plot(np.arange(lm.size), lm, lw=0.6, label="LMPC step")
    ax.plot(lm.size + np.arange(db.size), db, lw=0.6, label="data-based step")
    log_scale(ax, "y")
    ax.set(xlabel="step", ylabel="time per step [ms]",
           title="Table 10.3 analogue: computation per step")
    integer_ticks(ax, "x")
    ax.legend(loc="best")
    save_figure(fig, out, f"table10_3_step_times_{suffix}")


def _rows(tag, summ, args, mr, spread) -> list:
    rej = summ["data_steps_rejected"]
    lm, db = summ["step_ms"]["lmpc"], summ["step_ms"]["data_based"]
    worst = max(summ["data_vs_best_lmpc"]) if summ["data_vs_best_lmpc"] else None
    speedup = lm["mean"] / db["mean"] if db else None
    share = summ["data_steps_used"] / max(summ["data_steps"], 1)
    stop = "" if summ["completed"] else "; " + (summ["messages"][-1] if summ["messages"] else "")
    return [
        row(f"{tag}: data-based lap times [s]", [round(t, 3) for t in summ["data_lap_times_s"]],
            note=f"best LMPC lap {summ['best_lmpc_lap_s']:.3f} s" + stop),
        row(f"{tag}: worst relative gap of a data-based lap to the best LMPC lap", worst, 0.02,
            AtMost(), "issue 16's bound (2%); the thesis: 'replicates the best lap times'"),
        row(f"{tag}: track violations (states)", summ["track_violations"], 0, Equal(),
            "the loop stops at a lap that leaves the track" if summ["track_violations"] else ""),
        row(f"{tag}: steps taken by the data-based policy", f"{summ['data_steps_used']} of "
            f"{summ['data_steps']} ({100 * share:.0f}%)", note=(
                f"the rest were the LMPC's: {rej['residual']} outside the safe set (residual "
                f"> {mr}), {rej['spread']} above the spread bound {spread}, {rej['status']} "
                f"without an LP solution; median residual {summ['residual_median']:.3g}")),
        row(f"{tag}: step time, data-based, mean [ms]", db.get("mean"),
            THESIS["step_ms"]["data_based"]["mean"],
            note=f"min {db.get('min', np.nan):.3f}, max {db.get('max', np.nan):.3f}, std "
                 f"{db.get('std', np.nan):.3f} (thesis 1.1 / 2.3 / 0.2)" if db else "no step"),
        row(f"{tag}: speed-up of the data-based step (mean LMPC / mean data-based)", speedup,
            THESIS["speedup_mean"], note="same run, same machine (the LMPC's laps after its "
            "first); experiments/bench/databased_step.py replays both on the same states"),
    ]


def run_track(args, name: str) -> dict:
    from jlmpc.racing import RacingConfig, RacingLMPC, race
    from jlmpc.racing.databased import DataBasedConfig
    from rollouts.envs import track as trk

    ckpt = Checkpoint.open(args, f"ch10-racing-{name}")
    track = trk.get_track(TRACK_NAMES[name])
    cfg = RacingConfig(lateral_accel_max=args.ay_margin * args.mu * G)
    n_path = 2
    n_lmpc = max(8 - n_path, 1) if args.quick else args.laps
    n_data = 2 if args.quick else args.data_laps
    lmpc_plan = getattr(args, "lmpc_plan", "lap")
    lmpc_backend = getattr(args, "lmpc_backend", None)
    spread = tuple(map(float, getattr(args, "max_spread", (np.inf, np.inf))))
    common = dict(laps=args.M, points=args.K, lmpc_plan=lmpc_plan, lmpc_backend=lmpc_backend,
                  max_spread=None if np.all(np.isinf(spread)) else spread,
                  stored=getattr(args, "stored", "lmpc"))
    variants = {
        "exact LP (10.11)": DataBasedConfig(max_residual=1e-6, **common),
        "relaxed LP": DataBasedConfig(penalty=(args.penalty,) * 6,
                                      max_residual=_residual(args.max_residual), **common),
    }
    f = _plant("mjx", track, args.mu)
    f(np.zeros(6), np.zeros(2))
    ctrl = RacingLMPC(cfg, track, backend="osqp")
    _progress.note(args, f"ch10-racing-{name}: {n_path} path-following laps, {n_lmpc} LMPC "
                         f"laps, then {n_data} laps of the local data-based policy (MJX car), "
                         f"twice from the same state: {', '.join(variants)}")

    def drive(start, save, n_data_laps, dcfg, tag):
        total = n_path + n_lmpc + n_data_laps
        with _progress.bar(args, total, f"ch10/{name}/{tag}",
                           initial=0 if start is None else len(start.lap_kind),
                           unit="lap") as bar:
            def lap(j, T, kind, v):
                _progress.log(f"  [ch10/{name}/{tag}] lap {j:2d} {kind:5s} {T:6.2f} s"
                              f"{'  LEFT THE TRACK' if v else ''}")
                bar.update()

            last = {}

            def keep(state):
                last["state"] = state
                save(state)

            t0 = time.perf_counter()
            res = race(f, track, cfg, n_path_laps=n_path, n_lmpc_laps=n_lmpc,
                       n_data_laps=n_data_laps, data_config=dcfg, seed=args.seed,
                       controller=ctrl, progress=lap, start=start, checkpoint=keep)
            return {"result": res, "state": last.get("state"),
                    "wall_s": time.perf_counter() - t0}

    base = ckpt.stage("lmpc", lambda start, save: drive(start, save, 0,
                                                        variants["relaxed LP"], "lmpc"))
    if not base["result"].completed or base["state"] is None:
        raise RuntimeError(f"ch10-racing-{name}: the LMPC laps did not complete: "
                           f"{base['result'].messages[-1:]}")
    runs, comparison = {}, []
    res0 = base["result"]
    comparison.append(row("LMPC lap times [s]", [round(t, 3) for t, k in
                                                 zip(res0.lap_times, res0.lap_kind)
                                                 if k == "lmpc"],
                          note="Chapter 9's racing LMPC (MJX car), laps 3-29"))
    for tag, dcfg in variants.items():
        key = "exact" if tag.startswith("exact") else "relaxed"
        out = ckpt.stage(key, lambda start, save, dcfg=dcfg, key=key: drive(
            start or base["state"], save, n_data, dcfg, key))
        res = out["result"]
        summ = _summary(res, n_path, n_lmpc, cfg.dt, args.mu)
        summ["wall_s"] = out["wall_s"] + base["wall_s"]
        summ["data_config"] = dict(vars(dcfg))
        runs[key] = (res, summ)
        comparison += _rows(tag, summ, args, dcfg.max_residual, dcfg.max_spread)
    lm = runs["relaxed"][1]["step_ms"]["lmpc"]
    comparison.insert(1, row("step time, LMPC, mean [ms]", lm.get("mean"),
                             THESIS["step_ms"]["lmpc"]["mean"],
                             note=f"min {lm.get('min', np.nan):.2f}, max "
                                  f"{lm.get('max', np.nan):.2f}, std {lm.get('std', np.nan):.2f}"
                                  ", LMPC laps after the first (thesis 21.8 / 50.0 / 6.1; the "
                                  "BARC laptop vs this 2-core CPU)"))
    for key, (res, summ) in runs.items():
        _figures(args.out, f"{name}, {key}", res, track, n_path, summ, key)
    main = runs["relaxed"][1]
    return {
        "lap_times": main["lap_times"],
        "track_violations": {k: s["track_violations"] for k, (_, s) in runs.items()},
        "summary": {k: s for k, (_, s) in runs.items()},
        "thesis": THESIS,
        "comparison": comparison,
        "config": {"racing": dict(vars(cfg)), "laps": {"path": n_path, "lmpc": n_lmpc,
                                                       "data": n_data},
                   "track": TRACK_NAMES[name]},
    }
