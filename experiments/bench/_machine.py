"""The machine a benchmark ran on, for its JSON output."""

from __future__ import annotations

import os
import platform


def machine() -> dict:
    import jax

    info = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "devices": [f"{d.platform}:{getattr(d, 'device_kind', '?')}" for d in jax.devices()],
        # the setting JAX's CPU client was made with (experiments/_dispatch.py)
        "cpu_async_dispatch": bool(jax.config.values["jax_cpu_enable_async_dispatch"]),
    }
    if hasattr(os, "sched_getaffinity"):   # one CPU: a host loop pinned by _dispatch
        info["cpus_allowed"] = sorted(os.sched_getaffinity(0))
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu_model"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return info


def timing_stats(seconds) -> dict:
    """Median, 95th percentile and mean in milliseconds of a list of timings in seconds
    (None for an empty list)."""
    import numpy as np

    v = np.asarray(seconds, float) * 1e3
    if v.size == 0:
        return None
    return {"median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95)),
            "mean_ms": float(np.mean(v)), "n": int(v.size)}
