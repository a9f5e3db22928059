"""car-demo: the MJX car driven by the path follower around both Chapter 9 tracks, and its
responses beside the dynamic bicycle model with Pacejka tyres (Sections 9.1, 9.4)."""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from experiments._args import positive_float, positive_int
from experiments._compare import Close, Equal, row
from experiments._output import save_figure
from rollouts.envs import bicycle as bic
from rollouts.envs import car as carm
from rollouts.envs import track as trk
from rollouts.envs.path_follower import PathFollowerParams, path_follower
from rollouts.envs.plotting import trajectory_figure

DESCRIPTION = "MJX 1/10 car: two path-following laps per track (1.2 m/s) + bicycle comparison"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)
THESIS = {"path_following_speed": 1.2, "track_violations": 0, "note": (
    "the thesis gives no car-model numbers; the references are kinematic (L / v, v^2 kappa) "
    "or the public code's bicycle model")}
N_SEG = 8
G = 9.81


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="fewer cornering speeds")
    parser.add_argument("--laps", type=positive_int, default=2,
                        help="path-following laps per track")
    parser.add_argument("--v-ref", type=positive_float, default=1.2,
                        help="path-following speed [m/s]")


def _closed_loop(step, track, params, n):
    policy = jax.jit(path_follower)
    x = jnp.zeros(6)
    xs, us = [x], []
    for _ in range(n):
        u = policy(params, track, x)
        x = step(track, x, u)
        xs.append(x)
        us.append(u)
    return np.asarray(xs), np.asarray(us)


def _lateral_accel(xs, dt):
    """a_y = v_x w_z + dv_y/dt at the interval midpoints (T-1,)."""
    mid = 0.5 * (xs[1:] + xs[:-1])
    return mid[:, 0] * mid[:, 2] + np.diff(xs[:, 1]) / dt


def _steady_arc_accel(track, xs, ay):
    """Median |a_y| over the steps on the track's tightest arcs, and that curvature."""
    s_mid = (0.5 * (xs[1:, 4] + xs[:-1, 4])) % float(track.length)
    s0, kap = np.asarray(track.seg_s0), np.abs(np.asarray(track.seg_kappa))
    k = kap[np.clip(np.searchsorted(s0, s_mid, side="right") - 1, 0, kap.size - 1)]
    on = k >= kap.max() * (1 - 1e-9)
    return float(np.median(np.abs(ay[on]))), float(kap.max())


def _open_loop_mjx(step, track, x0, inputs):
    xs = [jnp.asarray(x0)]
    for u in inputs:
        xs.append(step(track, xs[-1], jnp.asarray(u)))
    return np.asarray(xs)


def _open_loop_bicycle(p, g0, inputs):
    f = jax.jit(bic.step_global, static_argnums=(3, 4))
    gs = [jnp.asarray(g0)]
    for u in inputs:
        gs.append(f(p, gs[-1], jnp.asarray(u), carm.DT, 100))
    return np.asarray(gs)


def _cornering(step, track, p, v, n=40):
    """Full lock (0.25 rad), speed held by a = 1.5 (v - v_x): mean a_y over the last second."""
    x, g = jnp.array([v, 0, 0, 0, 1.0, 0]), jnp.array([v, 0, 0, 0, 0, 0.0])
    fb = jax.jit(bic.step_global, static_argnums=(3, 4))
    xs, gs = [x], [g]
    for _ in range(n):
        xs.append(step(track, xs[-1], jnp.array([carm.STEER_MAX, 1.5 * (v - xs[-1][0])])))
        gs.append(fb(p, gs[-1], jnp.array([carm.STEER_MAX, 1.5 * (v - gs[-1][0])]), carm.DT, 100))
    out = []
    for arr in (np.asarray(xs)[-11:], np.asarray(gs)[-11:]):
        ay = np.mean(arr[:, 0] * arr[:, 2]) + (arr[-1, 1] - arr[0, 1]) / (10 * carm.DT)
        out.append((float(ay), float(np.mean(arr[:, 2])), float(np.std(arr[:, 2]))))
    return out


def run(args) -> dict:
    import matplotlib.pyplot as plt

    car = carm.load_car()
    step = carm.make_step(car)
    params = PathFollowerParams(v_ref=args.v_ref)
    results, comparison = {"lap_times": {}, "max_lateral_accel": {}, "track_violations": {}}, []
    for name in ("oval", "l_shape"):
        track = trk.pad(trk.get_track(name), N_SEG)
        n = int(args.laps * float(track.length) / args.v_ref / carm.DT) + 40
        xs, us = _closed_loop(step, track, params, n)
        laps = np.asarray(trk.lap_times(track, xs[:, 4], carm.DT, args.laps))
        ay = _lateral_accel(xs, carm.DT)
        results["lap_times"][name] = laps.tolist()
        results["max_lateral_accel"][name] = float(np.max(np.abs(ay)))
        results["track_violations"][name] = int(np.sum(np.abs(xs[:, 5]) > float(track.half_width)))
        results[f"max_abs_e_y_{name}"] = float(np.max(np.abs(xs[:, 5])))
        fig = trajectory_figure(track, xs, f"{name.replace('_', '-')}: path following at "
                                           f"{args.v_ref} m/s (MJX)")
        save_figure(fig, args.out, f"path_following_{name}")
        steady, kappa_max = _steady_arc_accel(track, xs, ay)
        results.setdefault("steady_arc_lateral_accel", {})[name] = steady
        comparison.append(row(f"lap times {name} [s]", laps.tolist(),
                              [float(track.length) / args.v_ref] * len(laps), Close(rtol=0.1),
                              "reference: L / v_ref (the thesis: path following at ~1.2 m/s, "
                              "no time given)"))
        comparison.append(row(
            f"{name}: steady |a_y| on the tightest arc, median [m/s^2]", steady,
            args.v_ref**2 * kappa_max, Close(rtol=0.2),
            f"reference: v_ref^2 kappa_max (kappa_max = {kappa_max:.3f} 1/m); a_y ~ v^2, so "
            "~1.2 m/s within 10% allows 20%; the peak |a_y| "
            f"{results['max_lateral_accel'][name]:.2f} includes the transients where the "
            "curvature steps (arc entries)"))
    comparison.append(row("track violations (steps with |e_y| > 0.4)",
                          sum(results["track_violations"].values()), 0, Equal(),
                          "both tracks" if sum(results["track_violations"].values()) == 0
                          else "the path follower left the track"))

    # --- MJX car vs dynamic bicycle with Pacejka tyres
    p = bic.BicycleParams(mu=car.mu)
    track = trk.pad(trk.oval(), N_SEG)
    t = carm.DT * np.arange(21)
    steer = [[0.15, 0.0]] * 20
    mj = _open_loop_mjx(step, track, [2.0, 0, 0, 0, 1.0, 0], steer)
    bi = _open_loop_bicycle(p, [2.0, 0, 0, 0, 0, 0], steer)
    acc = [[0.0, 1.0]] * 10
    mja = _open_loop_mjx(step, track, [0.5, 0, 0, 0, 12.0, 0], acc)
    bia = _open_loop_bicycle(p, [0.5, 0, 0, 0, 0, 0], acc)
    speeds = (1.0, 2.0, 3.0) if args.quick else (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)
    corner = [_cornering(step, track, p, v) for v in speeds]
    results["bicycle_comparison"] = {
        "step_steer": {"delta": 0.15, "v0": 2.0, "t": t.tolist(),
                       "w_z_mjx": mj[:, 2].tolist(), "w_z_bicycle": bi[:, 2].tolist(),
                       "v_y_mjx": mj[:, 1].tolist(), "v_y_bicycle": bi[:, 1].tolist()},
        "acceleration": {"a": 1.0, "accel_mjx": float((mja[-1, 0] - mja[0, 0]) / 1.0),
                         "accel_bicycle": float((bia[-1, 0] - bia[0, 0]) / 1.0)},
        "steady_cornering": [{"v": v, "a_y_mjx": c[0][0], "w_z_mjx": c[0][1],
                              "w_z_std_mjx": c[0][2], "a_y_bicycle": c[1][0],
                              "w_z_bicycle": c[1][1], "w_z_std_bicycle": c[1][2]}
                             for v, c in zip(speeds, corner, strict=True)],
    }
    tyres = ("reference = the public code's Pacejka bicycle, not the thesis: the MJX tyres "
             "are rigid Coulomb contacts (no slip below the friction limit), the bicycle's "
             "cornering stiffness is very low, so it understeers (docs/CAR.md)")
    comparison.append(row("step steer 0.15 rad at 2 m/s: w_z after 2 s [rad/s]",
                          float(mj[-1, 2]), float(bi[-1, 2]), Close(rtol=0.1), tyres))
    comparison.append(row("acceleration, a = 1 m/s^2 command [m/s^2]",
                          results["bicycle_comparison"]["acceleration"]["accel_mjx"],
                          results["bicycle_comparison"]["acceleration"]["accel_bicycle"],
                          Close(rtol=0.01), "the bicycle applies a exactly"))
    for v, c in zip(speeds, corner, strict=True):
        comparison.append(row(f"steady a_y, full lock, {v} m/s [m/s^2]", c[0][0], c[1][0],
                              Close(rtol=0.1), f"mu g = {car.mu * G:.2f}; reference = the bicycle; "
                              "the tyre models differ (see the step-steer row)"))
        comparison.append(row(f"steady a_y, full lock, {v} m/s: within the friction limit",
                              c[0][0] <= car.mu * G * 1.02, True, Equal(),
                              f"a_y <= 1.02 mu g = {1.02 * car.mu * G:.2f} (2% for the "
                              "finite-difference estimate)"))

    fig, axes = plt.subplots(1, 3, figsize=(14, 4), layout="constrained")
    axes[0].plot(t, mj[:, 2], label="MJX car")
    axes[0].plot(t, bi[:, 2], "--", label="bicycle (Pacejka)")
    axes[0].set(xlabel="$t$ [s]", ylabel=r"yaw rate $\omega_z$ [rad/s]",
                title=r"step steer $\delta$ = 0.15 rad, $v_0$ = 2 m/s")
    axes[0].legend(loc="best")
    ta = carm.DT * np.arange(11)
    axes[1].plot(ta, mja[:, 0], label="MJX car")
    axes[1].plot(ta, bia[:, 0], "--", label="bicycle")
    axes[1].set(xlabel="$t$ [s]", ylabel="$v_x$ [m/s]", title="$a$ = 1 m/s$^2$ command")
    axes[1].legend(loc="best")
    axes[2].plot(speeds, [c[0][0] for c in corner], "o-", label="MJX car")
    axes[2].plot(speeds, [c[1][0] for c in corner], "s--", label="bicycle")
    axes[2].axhline(car.mu * G, color="k", lw=0.8, ls="--",
                    label=rf"friction limit $\mu g$ = {car.mu * G:.2f} m/s$^2$")
    axes[2].set(xlabel="speed target [m/s]", ylabel="$a_y$ [m/s$^2$]",
                title="full lock, speed held")
    axes[2].set_ylim(top=max(axes[2].get_ylim()[1], 1.1 * car.mu * G))
    axes[2].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.suptitle("MJX car vs dynamic bicycle model (Pacejka tyres)")
    save_figure(fig, args.out, "bicycle_comparison")

    results["comparison"] = comparison
    results["thesis"] = THESIS
    results["config"] = {"n_substeps": car.n_substeps, "physics_timestep": car.dt / car.n_substeps,
                         "mu": car.mu, "steer_max": carm.STEER_MAX, "mass": car.mass,
                         "yaw_inertia": car.yaw_inertia, "lf": car.lf, "lr": car.lr}
    return results
