"""Eager (un-jitted) calls of the JAX solvers: `init` and `solve` with concrete arrays, as a
research script or a test calls them, against the same computation run op by op (the
`__wrapped__` function of the jit, what `solve` did before it was one jit), in one process.

    PYTHONPATH=. python3 experiments/bench/eager_solve.py --repeats 3 --out r.json

The QP: the double-integrator MPC QP of `qp_batch.py` (N = 10), solved by the reduced interior
point (`EqualityEliminated(IPM)`, backend "jax-ipm") and the ADMM (backend "jax"). The first
call of each includes its compilation; the median of the later calls is what a loop of eager
calls pays per call.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from experiments._output import write_json  # noqa: E402
from experiments.bench._machine import machine  # noqa: E402
from experiments.bench.qp_batch import mpc_qp  # noqa: E402
from jlmpc.solvers import _solve as front  # noqa: E402
from jlmpc.solvers import init, solve  # noqa: E402


def _timed(fn, repeats: int) -> dict:
    times = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return {"first_s": times[0], "median_later_s": float(np.median(times[1:]))}


def run(repeats: int) -> dict:
    P, q, A, l, u = mpc_qp()
    out = {}
    for backend in ("jax-ipm", "jax"):
        state = init(backend, P, A, l, u)
        jitted = _timed(lambda state=state: solve(state, q, l, u), repeats)
        x0, y0 = np.zeros(state.nz), np.zeros(state.nc)

        def op_by_op(state=state, x0=x0, y0=y0):
            return front._jax_solve.__wrapped__(state, q, l, u, x0, y0,
                                                front.ImplicitKKT(), False)

        eager = _timed(op_by_op, repeats)
        out[backend] = {"solve": jitted, "op_by_op": eager,
                        "ratio_later": jitted["median_later_s"] / eager["median_later_s"]}
        print(f"{backend:8s} solve first {jitted['first_s']:.3f} s, later "
              f"{jitted['median_later_s'] * 1e3:.2f} ms | op by op first {eager['first_s']:.3f} s, "
              f"later {eager['median_later_s'] * 1e3:.1f} ms | ratio "
              f"{out[backend]['ratio_later']:.4f}")
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    res = {"machine": machine(), "results": run(args.repeats)}
    if args.out:
        write_json(Path(args.out), res)


if __name__ == "__main__":
    main()
