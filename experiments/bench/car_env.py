"""Benchmark: MJX car environment steps per second against batch size, and the single-env
control step beside CPU MuJoCo (`mujoco.mj_step`) on the same model.

One env step = one 0.1 s control period = `--substeps` physics steps. Runs on whatever JAX
device is the default (CPU or GPU). Example:

    python -m experiments.bench.car_env --batch-sizes 1,10,100,1000,10000 \
        --out results/bench/car_env.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def _parse_sizes(text: str) -> list[int]:
    try:
        sizes = [int(float(v)) for v in text.split(",") if v.strip()]
    except ValueError as e:
        raise argparse.ArgumentTypeError(
            f"--batch-sizes: expected e.g. 1,10,100; got {text!r}") from e
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"--batch-sizes: expected positive ints, got {text!r}")
    return sizes


def _write(path: Path, payload: dict) -> None:
    """Written after every batch size, so a run cut short keeps what it measured."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2) + "\n")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-sizes", type=_parse_sizes, default=_parse_sizes("1,10,100,1000,10000"))
    ap.add_argument("--out", type=Path, default=Path("results/bench/car_env.json"))
    ap.add_argument("--substeps", type=int, default=20, help="physics steps per 0.1 s")
    ap.add_argument("--steps", type=int, default=10, help="timed env steps per batch size")
    ap.add_argument("--track", default="oval")
    ap.add_argument("--x64", action="store_true", help="float64 (default float32)")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", bool(args.x64))
    import jax.numpy as jnp
    import mujoco
    from brax.envs.wrappers.training import VmapWrapper

    from experiments.bench._machine import machine
    from rollouts.envs import car as carm
    from rollouts.envs import track as trk
    from rollouts.envs.racing_env import RacingEnv

    env = VmapWrapper(RacingEnv(args.track, n_substeps=args.substeps))
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    rows = []
    for b in args.batch_sizes:
        state = reset(jax.random.split(jax.random.PRNGKey(0), b))
        action = jnp.tile(jnp.array([0.05, 0.5], state.obs.dtype), (b, 1))
        t0 = time.perf_counter()
        state = jax.block_until_ready(step(state, action))
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(args.steps):
            state = step(state, action)
        jax.block_until_ready(state)
        wall = time.perf_counter() - t0
        rows.append({"batch_size": b, "env_steps_per_s": b * args.steps / wall,
                     "physics_steps_per_s": b * args.steps * args.substeps / wall,
                     "step_wall_s": wall / args.steps, "first_call_s": compile_s})
        print(f"batch {b:>6d}: {rows[-1]['env_steps_per_s']:12.1f} env steps/s "
              f"(first call {compile_s:.1f} s)", flush=True)
        _write(args.out, {"benchmark": "car_env", "partial": True, "batched_env": rows})

    # single environment: the pure step, and CPU MuJoCo for the same model and sub-steps
    car = carm.load_car(n_substeps=args.substeps)
    track = trk.get_track(args.track)
    pure = carm.make_step(car)
    x = jnp.array([1.0, 0, 0, 0, 0.5, 0])
    u = jnp.array([0.05, 0.5])
    jax.block_until_ready(pure(track, x, u))
    n = 50
    t0 = time.perf_counter()
    for _ in range(n):
        y = pure(track, x, u)
    jax.block_until_ready(y)
    pure_s = (time.perf_counter() - t0) / n
    m = car.mj_model
    d = mujoco.MjData(m)
    d.qvel[0] = 1.0
    d.ctrl[:] = [0.05, 0.05, 0.02, 0.02]
    nmj = 2000 * args.substeps
    t0 = time.perf_counter()
    for _ in range(nmj):
        mujoco.mj_step(m, d)
    mj_s = (time.perf_counter() - t0) / nmj

    single = next((r for r in rows if r["batch_size"] == 1), None)
    payload = {
        "benchmark": "car_env",
        "machine": {**machine(), "mujoco": mujoco.__version__},
        "config": {"substeps": args.substeps, "physics_timestep_s": 0.1 / args.substeps,
                   "control_period_s": 0.1, "track": args.track, "timed_steps": args.steps,
                   "x64": bool(args.x64)},
        "batched_env": rows,
        "single_env": {"brax_env_step_s": single["step_wall_s"] if single else None,
                       "pure_step_s": pure_s,
                       "cpu_mujoco_mj_step_s": mj_s,
                       "cpu_mujoco_control_step_s": mj_s * args.substeps},
    }
    _write(args.out, payload)
    for r in rows:
        print(f"batch {r['batch_size']:>6d}: {r['env_steps_per_s']:12.1f} env steps/s "
              f"({r['step_wall_s'] * 1e3:9.2f} ms per step, first call {r['first_call_s']:.1f} s)")
    print(f"single env: pure step {pure_s * 1e3:.2f} ms; CPU mj_step {mj_s * 1e6:.1f} us "
          f"x {args.substeps} = {mj_s * args.substeps * 1e3:.3f} ms per control step")
    print(f"wrote {args.out}")
    return payload


if __name__ == "__main__":
    main()
