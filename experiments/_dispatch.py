"""How the `jlmpc` command runs JAX on the host CPU: synchronous dispatch, and one CPU for the
experiments that are host loops.

* **Synchronous dispatch** (every experiment). JAX runs a jitted call on its CPU backend
  asynchronously by default: the call returns at once, the computation runs on a worker
  thread, and the host waits for it at its next `np.asarray`. The LMPC loops (SQP
  iterations, candidate searches, racing steps) make thousands of small calls and read each
  result back at once, so every call pays a hand-off between threads and nothing overlaps.
  With `jax_cpu_enable_async_dispatch` off a call runs inline on the calling thread (XLA's own
  threads still work inside it); the numbers computed are the same.
* **One CPU for a host loop** (an experiment whose module sets `HOST_LOOP = True`). The
  process, all its threads and the threads JAX's CPU client creates afterwards are pinned to
  one CPU, so XLA's worker threads and the Python loop that waits for them never wake each
  other across cores. Measured on the 2-core development machine: the racing control step
  1.8-2.2 -> 1.1 ms, `jlmpc run ch4-dubins` 4.0-4.9 -> 3.0-3.1 s of results.json wall time;
  the batched `ch6-exploration` is slower on one CPU and keeps them all (docs/BENCHMARKS.md,
  "Host loops: synchronous dispatch and one CPU"). The figure worker
  (`experiments._figworker`) is started before and keeps every CPU. The CPU is the one the
  process was last scheduled on (Linux's /proc/self/stat), which spreads concurrent
  commands over the cores.

Environment: `JLMPC_CPU_ASYNC_DISPATCH=1` keeps JAX's asynchronous default;
`JLMPC_HOST_CPU=off` keeps every CPU, `JLMPC_HOST_CPU=<n>` pins to CPU n. Both settings must
be made before JAX's first computation in the process (`configure` reports what applied).
Neither changes anything on an accelerator backend, nor outside the `jlmpc` command and the
benchmarks that call `configure`.
"""

from __future__ import annotations

import os
from pathlib import Path

_ON = {"1", "on", "true", "yes"}
_PIN_OFF = {"off", "none", "no", "false"}

#: The CPUs the process had before `configure` pinned it ("0,1"), for its children.
ORIGINAL_CPUS = "JLMPC_ORIGINAL_CPUS"


def wanted(environ=None) -> bool:
    """Whether the command should dispatch synchronously (module docstring)."""
    env = os.environ if environ is None else environ
    return env.get("JLMPC_CPU_ASYNC_DISPATCH", "").strip().lower() not in _ON


def host_cpu(allowed, environ=None, current: int | None = None) -> int | None:
    """The CPU a host loop is pinned to: `JLMPC_HOST_CPU` (off: None; a number in `allowed`),
    else `current` (the CPU the process runs on) when allowed, else the lowest allowed; None
    when only one CPU is allowed (nothing to do)."""
    env = os.environ if environ is None else environ
    allowed = sorted(allowed)
    value = env.get("JLMPC_HOST_CPU", "").strip().lower()
    if value in _PIN_OFF:
        return None
    if value:
        try:
            cpu = int(value)
        except ValueError:
            raise ValueError(f"JLMPC_HOST_CPU: expected 'off' or a CPU number in {allowed}, "
                             f"got {value!r}") from None
        if cpu not in allowed:
            raise ValueError(f"JLMPC_HOST_CPU: expected 'off' or a CPU number in {allowed}, "
                             f"got {cpu}")
        return cpu
    if len(allowed) <= 1:
        return None
    return current if current in allowed else allowed[0]


def _current_cpu() -> int | None:
    """The CPU this process last ran on (field 39 of /proc/self/stat), or None."""
    try:
        stat = Path("/proc/self/stat").read_text()
        return int(stat.rsplit(")", 1)[1].split()[36])
    except (OSError, IndexError, ValueError):
        return None


def _pin(cpu: int) -> bool:
    """Pins every thread of this process to `cpu` (threads created later inherit it)."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    try:
        for tid in tids:
            try:
                os.sched_setaffinity(tid, {cpu})
            except ProcessLookupError:   # a thread that has ended
                pass
    except OSError:
        return False
    return True


def _backends_exist() -> bool:
    """Whether JAX has created its backends (a private function of jax; False where a jax
    version lacks it: then the settings are applied and take effect if still in time)."""
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):
        return False


def configure(environ=None, host_loop: bool = False) -> dict:
    """Synchronous CPU dispatch unless `JLMPC_CPU_ASYNC_DISPATCH` keeps JAX's default, and
    with `host_loop` the process pinned to one CPU (module docstring). Returns what applies:
    {"cpu_async_dispatch": bool, "host_cpu": int or None}. Nothing changes once JAX's
    backends exist (then the CPU client keeps what it was made with)."""
    import jax

    env = os.environ if environ is None else environ
    if _backends_exist():
        return {"cpu_async_dispatch": bool(jax.config.values["jax_cpu_enable_async_dispatch"]),
                "host_cpu": None}
    if wanted(env):
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    pinned = None
    if host_loop and hasattr(os, "sched_getaffinity"):
        allowed = os.sched_getaffinity(0)
        cpu = host_cpu(allowed, env, _current_cpu())
        if cpu is not None and _pin(cpu):
            os.environ[ORIGINAL_CPUS] = ",".join(map(str, sorted(allowed)))
            pinned = cpu
    return {"cpu_async_dispatch": bool(jax.config.values["jax_cpu_enable_async_dispatch"]),
            "host_cpu": pinned}


def unpin_child() -> None:
    """In a child of a pinned command (the figure worker): back to the CPUs the command had."""
    cpus = os.environ.get(ORIGINAL_CPUS)
    if cpus and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {int(c) for c in cpus.split(",")})
        except (OSError, ValueError):
            pass
