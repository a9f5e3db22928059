"""JAX's persistent compilation cache for the `jlmpc` command.

Each `jlmpc run` is a new process, so every jitted function is compiled again on each run
(`ch4-clqr`: about 90 small compilations, a third of its wall time). With the cache on, a
compiled executable is written to disk once and read back by later runs (tracing and
lowering still happen in each process; only the XLA compilation is skipped).

Where (first that applies):

* `JAX_COMPILATION_CACHE_DIR` set: JAX's own setting, used as is;
* `JLMPC_JAX_CACHE` set: that folder; `off` (or `0`, `none`, empty) disables the cache;
* otherwise `$XDG_CACHE_HOME/jlmpc/jax` (default `~/.cache/jlmpc/jax`).

Every compilation is cached (minimum compile time 0 s, minimum entry size 0 bytes; JAX's
defaults skip those under 1 s, which are all of ours) unless the user set
`JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS` / `JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES`.
The folder may be deleted at any time; JAX keys entries by the program, the jax/jaxlib
versions, the backend and the flags, so a stale entry is never used.
"""

from __future__ import annotations

import os
from pathlib import Path

_OFF = {"", "0", "off", "none", "false", "no"}


def cache_dir(environ=None) -> Path | None:
    """The folder the cache uses (module docstring), or None when disabled."""
    env = os.environ if environ is None else environ
    if env.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(env["JAX_COMPILATION_CACHE_DIR"])
    if "JLMPC_JAX_CACHE" in env:
        value = env["JLMPC_JAX_CACHE"].strip()
        return None if value.lower() in _OFF else Path(value).expanduser()
    base = env.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "jlmpc" / "jax"


def enable(environ=None) -> Path | None:
    """Turns the persistent compilation cache on (before the first compilation); returns its
    folder, or None when disabled or the folder cannot be created (then nothing changes)."""
    env = os.environ if environ is None else environ
    path = cache_dir(env)
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in env:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    if "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES" not in env:
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
