"""Benchmark: the MJX car batched on MJX's JAX implementation against its Warp one (issue 19).

`mujoco.mjx.put_model(m, impl="jax" | "warp")`: the same `car.xml` model, the same batched
start states and the same held controls, stepped `--periods` control periods of `--substeps`
physics steps, vmapped over the batch in one jitted scan. Prints env steps/s (one env step =
one 0.1 s control period) per implementation and batch size, and "equal physics": the largest
and the median difference of the chassis' planar state (X, Y, psi wrapped to [-pi, pi], v_x,
v_y, w_z) between the two implementations after the last period, over the batch.

MJX-Warp needs `warp-lang` (`pip install -e ".[warp]"`), runs in float32 only, and on a CPU
compiles its kernels with warp-clang (slow, for checking only). Example:

    python -m experiments.bench.car_env_impls --batch-sizes 10000 100000 \
        --out results/bench/car_env_impls.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from experiments._output import write_json  # after every measurement: a cut run keeps them

IMPLS = ("jax", "warp")


def start_states(car, track, batch: int):
    """(qpos [B, nq], qvel [B, nv], ctrl [B, 4]): the car on the centreline, spread along the
    lap and over speeds 0.5-2.5 m/s, with steering and throttle spread over their boxes."""
    import jax
    import jax.numpy as jnp

    from rollouts.envs import car as carm

    f = jnp.zeros(()).dtype    # float32 in the benchmark (MJX-Warp), the default elsewhere
    i = jnp.arange(batch, dtype=f) / max(batch, 1)
    x = jnp.stack([0.5 + 2.0 * i, jnp.zeros_like(i), jnp.zeros_like(i), jnp.zeros_like(i),
                   i * track.length, jnp.zeros_like(i)], axis=1)
    u = jnp.stack([carm.STEER_MAX * (2 * jnp.mod(7 * i, 1.0) - 1),
                   carm.ACCEL_MIN + (carm.ACCEL_MAX - carm.ACCEL_MIN) * jnp.mod(3 * i, 1.0)],
                  axis=1)
    qpos, qvel = jax.vmap(lambda xx, uu: carm.qpos_qvel(car, track, xx, uu[0]))(x, u)
    ctrl = jax.vmap(lambda uu: carm.controls(car, uu))(u)
    return qpos, qvel, ctrl


def make_rollout(car, impl: str, periods: int, naconmax: int, njmax: int):
    """jit((qpos, qvel, ctrl) [B, ...]) -> (qpos, qvel) after `periods` control periods on
    MJX's `impl` (one `mjx.step` per physics step, vmapped over the batch). Warp only:
    `naconmax` contacts over all B worlds, `njmax` constraint rows per world."""
    import jax
    from mujoco import mjx

    from rollouts.envs import car as carm

    m = car.mj_model
    model = mjx.put_model(m, impl=impl)
    kw = {"naconmax": naconmax, "njmax": njmax} if impl == "warp" else {}

    def one(qpos, qvel, ctrl):
        with carm.mjx_promotion():
            d = mjx.make_data(m, impl=impl, **kw).replace(qpos=qpos, qvel=qvel, ctrl=ctrl)

            def sub(d, _):
                return mjx.step(model, d), None

            d = jax.lax.scan(sub, d, None, length=periods * car.n_substeps)[0]
        return d.qpos, d.qvel

    return jax.jit(jax.vmap(one))


def planar(qpos, qvel):
    """[B, 6] chassis (X, Y, psi, v_x, v_y, w_z)."""
    import jax
    import jax.numpy as jnp

    from rollouts.envs import car as carm

    return jax.vmap(lambda q, v: jnp.stack(carm.planar_state(q, v)))(qpos, qvel)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[10000, 100000])
    ap.add_argument("--impls", nargs="+", choices=IMPLS, default=list(IMPLS))
    ap.add_argument("--periods", type=int, default=10, help="timed 0.1 s control periods")
    ap.add_argument("--substeps", type=int, default=20, help="physics steps per 0.1 s")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls; the best is reported")
    ap.add_argument("--contacts", type=int, default=16,
                    help="Warp: contacts allocated per world (naconmax = B x this)")
    ap.add_argument("--njmax", type=int, default=96, help="Warp: constraint rows per world")
    ap.add_argument("--track", default="oval")
    ap.add_argument("--out", type=Path, default=Path("results/bench/car_env_impls.json"))
    args = ap.parse_args(argv)
    for name in ("periods", "substeps", "repeats", "contacts", "njmax"):
        if getattr(args, name) < 1:
            ap.error(f"--{name}: expected an int >= 1, got {getattr(args, name)}")
    if min(args.batch_sizes) < 1:
        ap.error(f"--batch-sizes: expected ints >= 1, got {args.batch_sizes}")

    import jax
    import numpy as np

    from experiments.bench._machine import machine
    from rollouts.envs import car as carm
    from rollouts.envs import track as trk

    jax.config.update("jax_enable_x64", False)  # MJX-Warp is float32 only
    car = carm.load_car(n_substeps=args.substeps)
    track = trk.get_track(args.track)
    payload = {"benchmark": "car_env_impls", "machine": machine(),
               "config": {"periods": args.periods, "substeps": args.substeps,
                          "physics_timestep_s": 0.1 / args.substeps, "track": args.track,
                          "contacts_per_world": args.contacts, "njmax": args.njmax,
                          "dtype": "float32", "repeats": args.repeats},
               "rows": [], "equal_physics": [], "errors": {}}
    for b in args.batch_sizes:
        qpos, qvel, ctrl = jax.block_until_ready(start_states(car, track, b))
        finals = {}
        for impl in args.impls:
            t0 = time.perf_counter()
            try:  # e.g. warp-lang absent: reported, the other impl still runs
                fn = make_rollout(car, impl, args.periods, b * args.contacts, args.njmax)
                out = jax.block_until_ready(fn(qpos, qvel, ctrl))
            except Exception as e:
                payload["errors"][f"{impl}@{b}"] = f"{type(e).__name__}: {e}"
                print(f"{impl} B={b}: failed ({payload['errors'][f'{impl}@{b}']})", flush=True)
                continue
            first = time.perf_counter() - t0
            walls = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                out = jax.block_until_ready(fn(qpos, qvel, ctrl))
                walls.append(time.perf_counter() - t0)
            finals[impl] = np.asarray(planar(*out))
            row = {"impl": impl, "batch_size": b, "wall_s": min(walls), "first_call_s": first,
                   "env_steps_per_s": b * args.periods / min(walls),
                   "physics_steps_per_s": b * args.periods * args.substeps / min(walls),
                   "finite": bool(np.isfinite(finals[impl]).all())}
            payload["rows"].append(row)
            print(f"{impl:>4s} B={b:>7d}: {row['env_steps_per_s']:12.4g} env steps/s "
                  f"({row['wall_s']:.3f} s for {args.periods} periods; first call {first:.1f} s)",
                  flush=True)
            write_json(args.out, {**payload, "partial": True})
        if len(finals) == 2:
            d = np.abs(finals["jax"] - finals["warp"])
            d[:, 2] = np.abs(np.angle(np.exp(1j * (finals["jax"][:, 2] - finals["warp"][:, 2]))))
            names = ["X", "Y", "psi", "v_x", "v_y", "w_z"]
            eq = {"batch_size": b, "max_abs_diff": dict(zip(names, map(float, d.max(0)))),
                  "median_abs_diff": dict(zip(names, map(float, np.median(d, 0))))}
            payload["equal_physics"].append(eq)
            print(f"      B={b:>7d}: |jax - warp| max " +
                  ", ".join(f"{k} {v:.2e}" for k, v in eq["max_abs_diff"].items()), flush=True)
        write_json(args.out, {**payload, "partial": True})
    for b in args.batch_sizes:
        r = {row["impl"]: row for row in payload["rows"] if row["batch_size"] == b}
        if len(r) == 2:
            ratio = r["warp"]["env_steps_per_s"] / r["jax"]["env_steps_per_s"]
            payload.setdefault("warp_over_jax", {})[str(b)] = ratio
            print(f"B={b}: warp / jax env steps/s = {ratio:.2f}")
    write_json(args.out, payload)
    print(f"wrote {args.out}")
    return payload


if __name__ == "__main__":
    main()
