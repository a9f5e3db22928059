"""The gradient of a batched closed loop (issue 17): a T = 50-step closed loop of the
double-integrator MPC (N = 10, |x|_inf <= 15, |u| <= 5, (3.2) without terminal set; terminal
cost = the stage Q) over B initial states, differentiated with respect to all its MPC
parameters (Q [2, 2], R, terminal scale, A [2, 2], B [2, 1]: 12 numbers) by
`jlmpc.gradients` (reverse mode through the scan and the implicit adjoint).

Measured in one run, warm (compiled before timing), median of --repeats:
  forward   the closed loops and the masked objective (mean realised cost)
  gradient  value and reverse-mode gradient (jax.value_and_grad)
  forward-mode gradient (jax.jacfwd, 12 tangents), unless --no-forward-mode
  finite differences: 2 x 12 forward closed loops (central), timed as run
Reported: seconds per closed loop, gradient / forward (target <= 5), gradient / finite
differences as run and gradient / (2 x 12 x forward) (both must be < 1), and how far the
gradient is from the finite differences.
Only jax and numpy (and the project) are needed.

    python -m experiments.bench.closed_loop_grad --batch 10000 --out results/bench
    python -m experiments.bench.closed_loop_grad --batch 200 --out results/bench   # CPU
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, default=None,
                   help="initial states B (default: 10000 on a GPU, 200 on a CPU)")
    p.add_argument("--steps", type=int, default=50, help="closed-loop length T")
    p.add_argument("--N", type=int, default=10, help="MPC horizon")
    p.add_argument("--backend", default="jax", choices=["jax", "jax-ipm"])
    p.add_argument("--float32", action="store_true", help="float32 (default float64)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--fd-step", type=float, default=1e-6)
    p.add_argument("--no-forward-mode", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("results/bench"),
                   help="folder (closed_loop_grad.json inside) or a .json path")
    a = p.parse_args(argv)
    for name in ("steps", "N", "repeats"):
        if getattr(a, name) < 1:
            p.error(f"argument --{name}: must be a positive integer, got {getattr(a, name)}")
    if a.batch is not None and a.batch < 1:
        p.error(f"argument --batch: must be a positive integer, got {a.batch}")
    return a


def _timed(fn, repeats):
    out = jax.block_until_ready(fn())      # compile + first run
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return out, float(np.median(ts)), ts


def main(argv=None) -> dict:
    args = parse(argv)
    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    from experiments.bench._machine import machine
    from jlmpc import gradients as gr
    from jlmpc.costs import quadratic_cost
    from jlmpc.policies import MPC
    from jlmpc.sets import box
    from jlmpc.systems import linear_system

    dev = jax.devices()[0]
    B = args.batch or (10000 if dev.platform == "gpu" else 200)
    dt = jnp.float32 if args.float32 else jnp.float64
    sysm = linear_system(np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]]))
    mpc = MPC(sysm, quadratic_cost(np.eye(2), np.eye(1)), box(-15.0, 15.0, dim=2),
              box(-5.0, 5.0, dim=1), args.N)
    loop, p = gr.mpc_loop(mpc, args.steps, backend=args.backend, dtype=dt, engine="batch")
    loss = gr.quadratic_loop_cost(np.eye(2), np.eye(1))
    rng = np.random.default_rng(args.seed)
    # initial states from which the N = 10 MPC is feasible: |x1| <= 12, |x2| <= 2
    X0 = jnp.asarray(np.stack([rng.uniform(-12, 12, B), rng.uniform(-2, 2, B)], 1), dt)
    f = gr.masked_objective(loop, loss, reduce="mean")
    forward = jax.jit(lambda p: f(p, X0))
    grad = jax.jit(jax.value_and_grad(lambda p: f(p, X0), has_aux=True))
    leaves, tree = jax.tree_util.tree_flatten(p)
    sizes = [int(np.size(a)) for a in leaves]
    n_params = sum(sizes)

    def unflat(v):
        parts = np.split(v, np.cumsum(sizes)[:-1])
        return jax.tree_util.tree_unflatten(
            tree, [jnp.asarray(a.reshape(np.shape(leaf)), dt) for a, leaf in zip(parts, leaves)])

    flat = np.concatenate([np.ravel(np.asarray(a, np.float64)) for a in leaves])
    (val, (per, valid)), t_fwd, _ = _timed(lambda: forward(p), args.repeats)
    ((val_g, (_, valid_g)), g), t_grad, _ = _timed(lambda: grad(p), args.repeats)
    g_flat = np.concatenate([np.ravel(np.asarray(a, np.float64))
                             for a in jax.tree_util.tree_leaves(g)])

    # finite differences: 2 n_params forward closed loops, as run (symmetric perturbations
    # of Q and R keep them symmetric: the directions are the unit vectors of the entries)
    h = args.fd_step
    fd = np.zeros(n_params)
    jax.block_until_ready(forward(p))
    t0 = time.perf_counter()
    for i in range(n_params):
        e = np.zeros(n_params)
        e[i] = h
        vp = forward(unflat(flat + e))[0]
        vm = forward(unflat(flat - e))[0]
        fd[i] = (float(vp) - float(vm)) / (2 * h)
    t_fd = time.perf_counter() - t0
    fd_err = float(np.abs(fd - g_flat).max() / max(np.abs(fd).max(), 1e-300))

    res = {
        "benchmark": "closed_loop_grad",
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": " ".join(["python -m experiments.bench.closed_loop_grad", *sys.argv[1:]]),
        "device_kind": dev.device_kind,
        "platform": dev.platform,
        "machine": machine(),
        "dtype": "float32" if args.float32 else "float64",
        "backend": args.backend,
        "batch": B, "steps": args.steps, "N": args.N, "n_params": n_params,
        "valid_loops": int(np.sum(np.asarray(valid))),
        "objective": float(val),
        "forward_s": t_fwd,
        "gradient_s": t_grad,
        "finite_differences_s": t_fd,
        "forward_per_loop_us": 1e6 * t_fwd / B,
        "gradient_per_loop_us": 1e6 * t_grad / B,
        "finite_differences_per_loop_us": 1e6 * t_fd / B,
        "ratio_gradient_over_forward": t_grad / t_fwd,
        "ratio_gradient_over_finite_differences": t_grad / t_fd,
        "ratio_gradient_over_2n_forward": t_grad / (2 * n_params * t_fwd),
        "target_ratio_gradient_over_forward": 5.0,
        "gradient_vs_fd_max_rel_error": fd_err,
        "fd_step": h,
    }
    if not args.no_forward_mode:
        jf = jax.jit(jax.jacfwd(lambda p: f(p, X0)[0]))
        gf, t_jf, _ = _timed(lambda: jf(p), args.repeats)
        gf_flat = np.concatenate([np.ravel(np.asarray(a, np.float64))
                                  for a in jax.tree_util.tree_leaves(gf)])
        res["forward_mode_s"] = t_jf
        res["ratio_forward_mode_over_forward"] = t_jf / t_fwd
        res["forward_vs_reverse_max_rel_diff"] = float(
            np.abs(gf_flat - g_flat).max() / max(np.abs(g_flat).max(), 1e-300))
    out = args.out if args.out.suffix == ".json" else args.out / "closed_loop_grad.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    for k in ("device_kind", "batch", "forward_s", "gradient_s", "finite_differences_s",
              "ratio_gradient_over_forward", "ratio_gradient_over_finite_differences",
              "ratio_gradient_over_2n_forward",
              "gradient_vs_fd_max_rel_error", "forward_mode_s", "valid_loops"):
        if k in res:
            print(f"{k:42s} {res[k]}")
    print(f"written {out}")
    return res


if __name__ == "__main__":
    main()
