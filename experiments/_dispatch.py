"""Synchronous CPU dispatch for the `jlmpc` command's host loops.

JAX runs a jitted call on its CPU backend asynchronously by default: the call returns at once
and the computation runs on a worker thread, which the host waits for at its next
`np.asarray`. The LMPC loops of Chapters 4-5 and 9-10 (SQP iterations, candidate searches,
racing steps) make thousands of small calls and read each result back at once, so every
call pays a hand-off between threads and nothing overlaps. On the 2-core development
machine that hand-off cost 30-140 us a call: `x * 2` on a [640, 6] array took 35-150 us
asynchronously and 8 us inline (docs/BENCHMARKS.md, "Synchronous CPU dispatch"). With
`jax_cpu_enable_async_dispatch` off, a call runs inline on the calling thread (XLA's own
threads still parallelise inside it); the numbers computed are the same.

`JLMPC_CPU_ASYNC_DISPATCH=1` keeps JAX's asynchronous default. The setting is read when
JAX creates its CPU client, so `configure` must run before the first JAX computation of the
process; it reports whether it took effect. It changes nothing on an accelerator backend.
"""

from __future__ import annotations

import os

_ON = {"1", "on", "true", "yes"}


def wanted(environ=None) -> bool:
    """Whether the command should dispatch synchronously (module docstring)."""
    env = os.environ if environ is None else environ
    return env.get("JLMPC_CPU_ASYNC_DISPATCH", "").strip().lower() not in _ON


def configure(environ=None) -> bool:
    """Turns JAX's asynchronous CPU dispatch off unless `JLMPC_CPU_ASYNC_DISPATCH` asks to
    keep it; returns True when CPU calls of this process now run inline (False: kept on by
    request, or JAX's backends were already created, so the setting could not apply)."""
    if not wanted(environ):
        return False
    import jax
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        return not jax.config.values["jax_cpu_enable_async_dispatch"]
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    return True
