"""Where the batched interior point's time goes on the device, from the profiler's own kernel
timings (not from parts timed alone, which on a GPU measure launches: see `ipm_parts`).

    python -m experiments.bench.ipm_profile --data .gpu-data/ch6_lifted.npz --iteration 10 \
        --batch-sizes 1024 --out results/bench/ipm_profile.json

The jitted batched solve of the padded Chapter 6 LP (`ipm_forms.padded_lp`, the closed loops'
`LOOP_IPM`, pair-form normal matrix) runs --repeats times under `jax.profiler.trace`; the
trace's device events are summed by name (`jax.profiler.ProfileData`), so each XLA fusion,
library call (cuBLAS, cuSOLVER) and copy gets its total time, call count and share of the
device time. The optimised HLO is written beside the JSON (`--hlo`) to read a fusion's name.
On a CPU the trace has no device plane; the host's XLA op events are summed instead.
"""

from __future__ import annotations

import dataclasses
import glob
import tempfile
import time
from collections import defaultdict

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from experiments._output import write_json  # noqa: E402
from experiments.bench._machine import machine  # noqa: E402
from experiments.bench.ipm_forms import lp_bench_arguments  # noqa: E402
from jlmpc.ftocp import set_initial_state  # noqa: E402
from jlmpc.robust.batched_loops import LOOP_IPM  # noqa: E402
from jlmpc.solvers import IPM, init, solve_batch  # noqa: E402


def device_events(path: str) -> tuple[dict, float, str]:
    """Summed device events of an .xplane.pb: ({name: [total_ns, count]}, total_ns, plane)."""
    from jax.profiler import ProfileData

    pd = ProfileData.from_file(path)
    planes = [p for p in pd.planes if p.name.startswith("/device:")]
    if not planes:
        planes = [p for p in pd.planes if p.name == "/host:CPU"]
    acc: dict = defaultdict(lambda: [0.0, 0])
    total = 0.0
    for plane in planes:
        for line in plane.lines:
            # the device plane's stream lines hold the kernels; its "XLA Ops" / "XLA Modules"
            # lines repeat them by HLO op and module: take the streams only
            if plane.name.startswith("/device:") and not line.name.startswith("Stream"):
                continue
            for e in line.events:
                acc[e.name][0] += e.duration_ns
                acc[e.name][1] += 1
                total += e.duration_ns
    return dict(acc), total, ",".join(p.name for p in planes)


def profile(f, args, repeats: int) -> dict:
    d = tempfile.mkdtemp(prefix="ipm_profile_")
    jax.block_until_ready(f(*args))
    t0 = time.perf_counter()
    with jax.profiler.trace(d):
        for _ in range(repeats):
            jax.block_until_ready(f(*args))
    wall = (time.perf_counter() - t0) / repeats
    path = sorted(glob.glob(f"{d}/**/*.xplane.pb", recursive=True))[-1]
    acc, total, planes = device_events(path)
    rows = sorted(([k, v[0] / repeats / 1e6, v[1] / repeats] for k, v in acc.items()),
                  key=lambda r: -r[1])
    return {"planes": planes, "wall_per_solve_ms": 1e3 * wall,
            "device_per_solve_ms": total / repeats / 1e6,
            "kernels": [{"name": k[:160], "ms_per_solve": ms, "calls_per_solve": c,
                         "share": ms / max(total / repeats / 1e6, 1e-12)}
                        for k, ms, c in rows[:60]],
            "distinct_kernels": len(rows)}


def main(argv=None):
    args, (P, q, A, Ap, lp_, up_, x0) = lp_bench_arguments(argv, __doc__, "ipm_profile", 3)
    ref = None
    flags = {"loop_ipm": {}, "inverse": {"inverse_factor": True},
             "blocked": {"blocked_factor": True}}
    variants = {k: dataclasses.replace(LOOP_IPM, **v) for k, v in flags.items()
                if not args.variants or k in args.variants}
    f = jax.jit(lambda s, Q, L, U: solve_batch(s, Q, L, U))
    out = {"benchmark": "ipm_profile", "machine": machine(), "runs": [],
           "lp": {"rows": int(A.shape[0]), "padded_rows": int(Ap.shape[0]),
                  "variables": int(A.shape[1])}}
    for B in args.batch_sizes:
        rng = np.random.default_rng(0)
        X = np.asarray(x0) + rng.uniform(-0.02, 0.02, (B, 2)) * [1.0, 0.1]
        L, U = set_initial_state(lp_, up_, X)
        Q = jnp.broadcast_to(jnp.asarray(q), (B, q.size))
        for name, cfg in variants.items():
            st = init(IPM(cfg), P, Ap)
            c = f.lower(st, Q, L, U).compile()
            hlo = args.out.with_name(f"{args.out.stem}_{name}_B{B}.hlo.txt")
            hlo.parent.mkdir(parents=True, exist_ok=True)
            hlo.write_text(c.as_text())
            r = jax.block_until_ready(c(st, Q, L, U))
            it = int(np.max(np.asarray(r.stats.iterations)))
            ref = r if ref is None else ref
            ok = np.asarray(ref.status) == 0
            row = {"batch": B, "variant": name, "iterations_max": it,
                   "iterations_mean": float(np.mean(np.asarray(r.stats.iterations))),
                   "same_status_as_first": bool(np.array_equal(np.asarray(r.status),
                                                               np.asarray(ref.status))),
                   "max_rel_value_diff_vs_first": float(np.max(
                       np.abs(np.asarray(r.obj)[ok] - np.asarray(ref.obj)[ok])
                       / (1 + np.abs(np.asarray(ref.obj)[ok])), initial=0.0)),
                   **profile(c, (st, Q, L, U), args.repeats)}
            row["device_per_iteration_ms"] = row["device_per_solve_ms"] / max(it, 1)
            out["runs"].append(row)
            print(f"B={B} {name}: {it} iterations, wall {row['wall_per_solve_ms']:.2f} ms, "
                  f"device {row['device_per_solve_ms']:.2f} ms per solve "
                  f"({row['device_per_iteration_ms']:.3f} ms per iteration), "
                  f"{row['distinct_kernels']} kernels", flush=True)
            for k in row["kernels"][:25]:
                print(f"   {k['ms_per_solve']:8.3f} ms {k['calls_per_solve']:6.0f} calls "
                      f"{100 * k['share']:5.1f}%  {k['name'][:90]}")
            write_json(args.out, out)
    return out


if __name__ == "__main__":
    main()
