"""sysid-car (issue 17): identify the dynamic bicycle's tyre and inertia parameters from MJX
car trajectories by gradient descent through the JAX bicycle model, compare its held-out
one-step and 10-step predictions with the kernel local linear regression (9.13) on the same
data, then race the L-shaped track (ch9-racing-lshape's set-up, MJX plant) with the
identified model as the LMPC's nominal (ATV) model beside the kernel-regression run.

Data: the MJX car on the L-shape, driven by the path follower (Section 9.4's iteration 0) at
target speeds 1.2, 1.8, 2.4, 3.0 m/s (one lap each: the training laps) and 2.7 m/s (the
held-out lap), with an input dither (std 0.08 rad, 0.3 m/s^2, clipped at 2 std) for
excitation. Windows with v_x < 0.5 m/s (the start from rest) are left out of both.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from experiments import _progress
from experiments._args import nonneg_int, positive_float, positive_int
from experiments._compare import AtMost, Close, Equal, row
from experiments._output import integer_ticks, log_scale, save_figure

DESCRIPTION = ("Issue 17: identify the bicycle model (Pacejka B, C, mu, I_z/m) from MJX car "
               "laps by gradient descent; vs the kernel regression (9.13); race with it")
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)

G = 9.81
TRAIN_SPEEDS = (1.2, 1.8, 2.4, 3.0)
HELD_OUT_SPEED = 2.7
DITHER = (0.08, 0.3)
MIN_SPEED = 0.5
STATE_NAMES = ("v_x", "v_y", "w_z", "e_psi", "s", "e_y")

__all__ = ["DESCRIPTION", "add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true",
                        help="40 descent steps and 3 LMPC laps per race")
    parser.add_argument("--steps", type=positive_int, default=200,
                        help="descent steps (half on the one-step loss, half on the H-step)")
    parser.add_argument("--method", default="lbfgs", choices=("lbfgs", "adam"),
                        help="optax method (identify.fit_bicycle)")
    parser.add_argument("--horizon", type=positive_int, default=10,
                        help="H of the multi-step loss and the prediction error")
    parser.add_argument("--lr", type=positive_float, default=0.05,
                        help="Adam's initial learning rate (cosine decay)")
    parser.add_argument("--laps", type=nonneg_int, default=30,
                        help="LMPC laps of each race (0: no race)")
    parser.add_argument("--path-laps", type=positive_int, default=2,
                        help="path-following laps of each race")
    parser.add_argument("--mu", type=positive_float, default=0.8, help="MJX car friction")
    parser.add_argument("--seed", type=nonneg_int, default=0,
                        help="dither seed (identification data and races)")
    parser.add_argument("--ay-margin", type=positive_float, default=0.9,
                        help="the races' soft limit |v_x w_z| <= margin mu g (as ch9-racing)")


def _drive(plant, track, speeds, seed):
    """Path-following laps at `speeds` (one lap each, continuous): states [T, 6], inputs
    [T-1, 2], lap_starts [laps + 1]."""
    import jax
    import jax.numpy as jnp

    from rollouts.envs.path_follower import PathFollowerParams, path_follower

    pf = jax.jit(path_follower)
    rng = np.random.default_rng(seed)
    L = float(track.length)
    x = np.zeros(6)
    xs, us, starts = [x], [], [0]
    for j, v in enumerate(speeds):
        pp = PathFollowerParams(v_ref=float(v))
        while x[4] < (j + 1) * L:
            u = np.asarray(pf(pp, track, jnp.asarray(x)))
            u = u + np.clip(rng.normal(size=2), -2, 2) * np.asarray(DITHER)
            u = np.clip(u, [-pp.steer_max, pp.a_min], [pp.steer_max, pp.a_max])
            x = plant(x, u)
            xs.append(x)
            us.append(u)
        starts.append(len(xs) - 1)
    return np.asarray(xs), np.asarray(us), starts


def _starts(xs, a, b, h):
    """Window starts t in [a, b - h] whose states x_t..x_{t+h} all have v_x >= MIN_SPEED."""
    return np.asarray([t for t in range(a, b - h + 1) if xs[t:t + h + 1, 0].min() >= MIN_SPEED])


def _errors(pred, true, scale):
    """Per-horizon errors of pred, true [W, H, 6]: rms per state [H, 6] and the normalised
    velocity error sqrt(mean ||dv / scale||^2) [H] (the identification loss' metric)."""
    e = pred - true
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    nv = np.sqrt(np.mean(np.sum((e[..., :3] / scale) ** 2, axis=-1), axis=0))
    return rms, nv


def _race(plant, track, cfg, args, laps, model):
    from jlmpc.racing import RacingLMPC, race

    ctrl = RacingLMPC(cfg, track, model=model)
    name = "kernel regression" if model is None else "identified"

    def lap(j, T, kind, v):
        _progress.log(f"  [sysid-car/{name}] lap {j:2d} {kind:5s} {T:6.2f} s"
                      f"{'  LEFT THE TRACK' if v else ''}")

    t0 = time.perf_counter()
    res = race(plant, track, cfg, n_path_laps=args.path_laps, n_lmpc_laps=laps,
               seed=args.seed, controller=ctrl, progress=lap)
    lt = np.asarray(res.lap_times, float)
    # every state, the unfinished last lap of a stopped race included (the loop's per-lap
    # counts cover closed laps only)
    off = np.abs(res.states[:, 5]) > float(track.half_width)
    first = int(np.argmax(off)) if off.any() else None
    return {"lap_times_s": lt.tolist(), "lmpc_lap_times_s": lt[args.path_laps:].tolist(),
            "lap_kind": list(res.lap_kind), "violations_per_lap": list(res.lap_violations),
            "track_violations": int(off.sum()),
            "first_off_track": None if first is None else {
                "state": first, "lap": int(np.searchsorted(res.lap_starts, first, "right") - 1),
                "s_in_lap": float(res.states[first, 4] % float(track.length))},
            "completed": bool(res.completed),
            "messages": list(res.messages), "max_abs_e_y": float(np.max(np.abs(
                res.states[:, 5]))),
            "fallback_steps": int(sum(s["fallback"] for s in res.steps)),
            "wall_s": time.perf_counter() - t0}


def run(args) -> dict:
    import jax
    import jax.numpy as jnp

    from jlmpc.racing import RacingConfig, identify, prediction
    from rollouts.envs import bicycle as bic
    from rollouts.envs import car as carm
    from rollouts.envs import track as trk

    steps = 40 if args.quick else args.steps
    laps = min(args.laps, 3) if args.quick else args.laps
    H = args.horizon
    track = trk.get_track("l_shape")
    car = carm.load_car(mu=args.mu)
    step = jax.jit(carm.make_step(car))
    plant = lambda x, u: np.asarray(step(track, jnp.asarray(x), jnp.asarray(u)))  # noqa: E731

    # --- data ----------------------------------------------------------------------------
    t0 = time.perf_counter()
    xs, us, starts = _drive(plant, track, TRAIN_SPEEDS + (HELD_OUT_SPEED,), args.seed)
    t_data = time.perf_counter() - t0
    n_train = len(TRAIN_SPEEDS)
    a_ho, b_ho = starts[n_train], starts[n_train + 1]
    tr1 = _starts(xs, 0, a_ho, 1)
    trH = _starts(xs, 0, a_ho, H)
    ho1 = _starts(xs, a_ho, b_ho, 1)
    hoH = _starts(xs, a_ho, b_ho, H)
    w_tr1, w_trH = identify.windows(xs, us, 1, tr1), identify.windows(xs, us, H, trH)
    w_ho1, w_hoH = identify.windows(xs, us, 1, ho1), identify.windows(xs, us, H, hoH)
    dv = np.diff(xs[:a_ho + 1, :3], axis=0)[tr1]
    scale = jnp.asarray(dv.std(axis=0))          # one-step changes of the training data

    # --- identification: one-step loss, then the H-step loss from there -----------------
    base = bic.BicycleParams(m=car.mass, lf=car.lf, lr=car.lr, iz=car.yaw_inertia, mu=args.mu)
    prior = bic.BicycleParams()           # the public code's tyres: the initial guess
    theta0 = identify.from_bicycle(prior)
    t0 = time.perf_counter()
    fit1 = identify.fit_bicycle(theta0, w_tr1, scale, steps - steps // 2, args.lr, base,
                                method=args.method)
    fitH = identify.fit_bicycle(fit1.theta, w_trH, scale, max(steps // 2, 1), args.lr / 2,
                                base, method=args.method)
    t_fit = time.perf_counter() - t0
    p_id = identify.to_bicycle(fitH.theta, base)
    p_id = bic.BicycleParams(*(float(v) for v in p_id))
    loss_id = jax.jit(identify.prediction_loss)
    held = {"one_step": float(loss_id(fitH.theta, w_ho1, scale, base)),
            f"{H}_step": float(loss_id(fitH.theta, w_hoH, scale, base))}

    # --- prediction errors on the held-out lap -----------------------------------------
    cfg = RacingConfig(lateral_accel_max=args.ay_margin * args.mu * G)
    x0 = jnp.asarray(xs[hoH])
    true = np.asarray(w_hoH.x[:, 1:])
    pred_id = np.asarray(jax.jit(prediction.bicycle_predict)(p_id, track, x0, w_hoH.u))
    pred_prior = np.asarray(jax.jit(prediction.bicycle_predict)(
        prior._replace(m=car.mass, lf=car.lf, lr=car.lr), track, x0, w_hoH.u))
    tr_idx = np.arange(a_ho)
    data = (jnp.asarray(xs[tr_idx]), jnp.asarray(us[tr_idx]), jnp.asarray(xs[tr_idx + 1]),
            jnp.asarray(xs[tr_idx, 0] >= MIN_SPEED))
    pred_kr = np.asarray(jax.jit(prediction.regression_predict, static_argnums=0)(
        cfg, track, x0, w_hoH.u, *data))
    # the racing loop's window: only the last two laps (Table 9.1's l = j - 2)
    last2 = np.arange(starts[n_train - 2], a_ho)
    data2 = (jnp.asarray(xs[last2]), jnp.asarray(us[last2]), jnp.asarray(xs[last2 + 1]),
             jnp.asarray(xs[last2, 0] >= MIN_SPEED))
    pred_kr2 = np.asarray(jax.jit(prediction.regression_predict, static_argnums=0)(
        cfg, track, x0, w_hoH.u, *data2))
    sc = np.asarray(scale)
    err = {k: _errors(p, true, sc) for k, p in
           (("identified", pred_id), ("kernel_regression", pred_kr),
            ("kernel_regression_last_two_laps", pred_kr2), ("prior", pred_prior))}

    def per_state(rms_k):
        return {n: float(v) for n, v in zip(STATE_NAMES, rms_k)}

    prediction_error = {
        h_name: {k: {"normalised_velocity": float(nv[h - 1]), "rms": per_state(rms[h - 1])}
                 for k, (rms, nv) in err.items()}
        for h_name, h in (("one_step", 1), ("ten_step" if H == 10 else f"{H}_step", H))}

    # --- races -----------------------------------------------------------------------------
    races = {}
    if laps > 0:
        for name, model in (("kernel_regression", None), ("identified", p_id)):
            _progress.note(args, f"sysid-car: race with the {name} model: {args.path_laps} "
                                 f"path-following + {laps} LMPC laps (MJX car, L-shape)")
            races[name] = _race(plant, track, cfg, args, laps, model)

    # --- figures -----------------------------------------------------------------------
    _figures(args.out, fit1, fitH, err, races, args.path_laps, H, args.method)

    # --- rows ------------------------------------------------------------------------------
    ident = {"b": p_id.b, "c": p_id.c, "mu": p_id.mu, "d_per_axle_N": p_id.mu * p_id.m * G / 2,
             "iz": p_id.iz, "iz_per_m": p_id.iz / p_id.m,
             "cornering_stiffness_per_axle_N_per_rad": p_id.b * p_id.c * p_id.mu * p_id.m * G / 2,
             "fixed": {"m": p_id.m, "lf": p_id.lf, "lr": p_id.lr}}
    true_params = {"m": car.mass, "lf": car.lf, "lr": car.lr, "iz": car.yaw_inertia,
                   "iz_per_m": car.yaw_inertia / car.mass, "mu": car.mu,
                   "b": None, "c": None,
                   "note": "from car.xml (car.yaw_inertia: chassis + wheels/knuckles about the "
                           "CoG); mu is the MJX contact friction, the limit mu m g / 2 per axle "
                           "= Pacejka's D at equal axle loads (lf = lr); B and C have no "
                           "counterpart: MuJoCo's contacts are Coulomb (almost no slip below "
                           "the limit, docs/CAR.md)"}
    e1 = prediction_error["one_step"]
    eH = prediction_error["ten_step" if H == 10 else f"{H}_step"]
    comparison = [
        row("I_z / m identified [m^2]", ident["iz_per_m"], true_params["iz_per_m"],
            Close(rtol=0.1), "car.xml's composite yaw inertia / mass"),
        row("mu identified (D = mu m g / 2)", ident["mu"], car.mu, Close(rtol=0.1),
            "Pacejka's peak D against the MJX contact friction; the data reach the limit "
            "only on the 3.0 m/s lap (peak v_x w_z in results.json data)"),
        row("Pacejka B, C identified", [ident["b"], ident["c"]],
            note=f"initial guess {prior.b}, {prior.c} (the public code's); no XML counterpart"),
        row("cornering stiffness B C D per axle [N/rad]",
            ident["cornering_stiffness_per_axle_N_per_rad"],
            note=f"public code's Pacejka: {prior.b * prior.c * prior.mu * prior.m * G / 2:.1f}"),
        row("H-step training loss: final <= initial", fitH.losses[-1].item(),
            float(fit1.losses[0]), AtMost(), f"one-step loss {float(fit1.losses[0]):.3g} -> "
            f"{float(fit1.losses[-1]):.3g}; {H}-step loss {float(fitH.losses[0]):.3g} -> "
            f"{float(fitH.losses[-1]):.3g}"),
        row("held-out one-step error, identified (normalised)",
            e1["identified"]["normalised_velocity"],
            e1["kernel_regression"]["normalised_velocity"], AtMost(),
            "reference: the kernel regression on the same training laps; sqrt(mean "
            "||dv/scale||^2), scale = std of the training one-step changes"),
        row(f"held-out {H}-step error, identified (normalised)",
            eH["identified"]["normalised_velocity"],
            eH["kernel_regression"]["normalised_velocity"], AtMost(),
            "reference: the kernel regression re-fitted at every predicted state"),
        row(f"held-out {H}-step e_y rms [m]: identified, kernel regression",
            [eH["identified"]["rms"]["e_y"], eH["kernel_regression"]["rms"]["e_y"]],
            note="the same sub-stepped kinematics (9.12) for both"),
        row("held-out one-step / H-step error, kernel regression on the last two training "
            "laps only", [e1["kernel_regression_last_two_laps"]["normalised_velocity"],
                          eH["kernel_regression_last_two_laps"]["normalised_velocity"]],
            note=f"the racing loop's window (l = j - 2): laps at {TRAIN_SPEEDS[-2]} and "
                 f"{TRAIN_SPEEDS[-1]} m/s"),
        row("held-out one-step error, public-code tyres (normalised)",
            e1["prior"]["normalised_velocity"], note="the initial guess, for scale"),
    ]
    if races:
        rk, ri = races["kernel_regression"], races["identified"]
        comparison += [
            row("LMPC lap times, kernel regression [s]", rk["lmpc_lap_times_s"],
                note="ch9-racing-lshape set-up, MJX plant, same seed and laps"),
            row("LMPC lap times, identified model [s]", ri["lmpc_lap_times_s"],
                note="; ".join(ri["messages"][-2:]) if not ri["completed"] else ""),
            row("best LMPC lap: identified <= kernel regression [s]",
                _best(ri), _best(rk), AtMost(), "the issue asks for the comparison only"),
            row("track violations (states), kernel regression", rk["track_violations"], 0,
                Equal(), _off_note(rk)),
            row("track violations (states), identified model", ri["track_violations"], 0,
                Equal(), _off_note(ri)),
            row("both races completed", rk["completed"] and ri["completed"], True, Equal(),
                "; ".join((rk["messages"] + ri["messages"])[-2:])),
        ]
    return {
        "identified_params": ident,
        "true_params": true_params,
        "initial_params": {"b": prior.b, "c": prior.c, "mu": prior.mu,
                           "iz_per_m": prior.iz / prior.m},
        "prediction_error": prediction_error,
        "prediction_error_by_horizon": {
            k: {"normalised_velocity": nv.tolist(),
                "rms": {n: rms[:, i].tolist() for i, n in enumerate(STATE_NAMES)}}
            for k, (rms, nv) in err.items()},
        "held_out_loss": held,
        "loss_curve": {"one_step": np.asarray(fit1.losses).tolist(),
                       f"{H}_step": np.asarray(fitH.losses).tolist()},
        "lap_times": {k: v["lap_times_s"] for k, v in races.items()},
        "track_violations": {k: v["track_violations"] for k, v in races.items()},
        "races": races,
        "data": {"train_speeds": list(TRAIN_SPEEDS), "held_out_speed": HELD_OUT_SPEED,
                 "dither": list(DITHER), "lap_starts": list(map(int, starts)),
                 "train_windows": {"one_step": int(tr1.size), f"{H}_step": int(trH.size)},
                 "held_out_windows": {"one_step": int(ho1.size), f"{H}_step": int(hoH.size)},
                 "regression_transitions": int(np.sum(np.asarray(data[3]))),
                 "scale": sc.tolist(), "max_abs_e_y": float(np.max(np.abs(xs[:, 5]))),
                 "peak_vx_wz_over_mu_g": float(np.max(np.abs(xs[:, 0] * xs[:, 2]))
                                               / (args.mu * G))},
        "timing_s": {"data": t_data, "fit": t_fit},
        "comparison": comparison,
        "config": {"steps": steps, "method": args.method, "horizon": H, "lr": args.lr,
                   "lmpc_laps": laps,
                   "path_laps": args.path_laps, "seed": args.seed, "mu": args.mu,
                   "ay_margin": args.ay_margin, "track": "l_shape", "plant": "mjx",
                   "bicycle_substeps": 100},
    }


def _off_note(r):
    f = r["first_off_track"]
    return "" if f is None else (f"first off the track in lap {f['lap']} at s = "
                                 f"{f['s_in_lap']:.2f} m (states of the unfinished lap "
                                 "included)")


def _best(r):
    t = np.asarray(r["lmpc_lap_times_s"], float)
    return float(np.nanmin(t)) if t.size and np.isfinite(t).any() else None


def _figures(out, fit1, fitH, err, races, n_path, H, method):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    l1 = np.asarray(fit1.losses)
    lH = np.asarray(fitH.losses)
    ax.plot(np.arange(l1.size), l1, label="one-step loss")
    ax.plot(np.arange(lH.size) + l1.size - 1, lH, label=f"{H}-step loss")
    log_scale(ax, "y")
    ax.set_xlabel(f"descent step (optax {'L-BFGS' if method == 'lbfgs' else 'Adam'})")
    ax.set_ylabel("training loss (normalised squared error)")
    integer_ticks(ax, "x")
    ax.legend(loc="best")
    ax.set_title("Identification of the bicycle model from MJX laps")
    save_figure(fig, out, "loss_curve")

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
    labels = {"identified": "identified bicycle", "kernel_regression": "kernel regression (9.13)",
              "kernel_regression_last_two_laps": "kernel regression, last two laps",
              "prior": "public-code tyres (initial guess)"}
    for k, (rms, nv) in err.items():
        h = np.arange(1, nv.size + 1)
        axes[0].plot(h, nv, "o-", ms=3, label=labels[k])
        axes[1].plot(h, rms[:, 5], "o-", ms=3, label=labels[k])
    for ax in axes:
        ax.set_xlabel("prediction horizon [steps of 0.1 s]")
        integer_ticks(ax, "x")
        log_scale(ax, "y")
    axes[0].set_ylabel("normalised velocity error")
    axes[1].set_ylabel("$e_y$ rms error [m]")
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle("Held-out prediction error vs horizon (MJX car, held-out lap)")
    save_figure(fig, out, "prediction_error")

    if races:
        fig, ax = plt.subplots(figsize=(7, 4))
        for k, r in races.items():
            t = np.asarray(r["lap_times_s"])
            ax.plot(np.arange(t.size), t, "o-", ms=3, label=labels[k])
        ax.axvspan(-0.5, n_path - 0.5, color="0.9", label="path following")
        ax.set_xlabel("lap")
        ax.set_ylabel("lap time [s]")
        integer_ticks(ax, "x")
        ax.legend(loc="best")
        ax.set_title("Racing LMPC on the L-shape (MJX car): nominal model")
        save_figure(fig, out, "lap_times")
