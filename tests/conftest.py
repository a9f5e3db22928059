"""Test-suite configuration: float64 everywhere (reference comparisons need it), and strict
dtype and rank promotion (as diffrax's test suite): an implicit promotion in the library is
an error. (The one exception is inside MJX, third-party code: `rollouts.envs.car`
calls it under standard promotion, `mjx_promotion`.)

The suite compiles with XLA's CPU loop emitters instead of its newer fusion emitters
(`--xla_cpu_use_fusion_emitters=false`, `_FAST_COMPILE`): compilation is ~70% of the suite's
time on 2 cores, and this flag takes a third off the whole run (docs/BENCHMARKS.md, "The test
suite"). It changes how XLA generates code, not what the programs compute: the solver and
LP experiments' results came out bit-identical with and without it; MJX's physics differs in
the last bit, as between two CPUs. `JLMPC_TEST_XLA_DEFAULT=1` runs the suite under XLA's
defaults, the configuration users run (done before each closing note). The flag is set only
where this jaxlib accepts it (a probe process: XLA aborts on an unknown flag), and inherited
by the xdist workers and by the `jlmpc` commands the end-to-end tests start."""

import os
import subprocess
import sys

_FAST_COMPILE = "--xla_cpu_use_fusion_emitters=false"


def _fast_compile_flags() -> str | None:
    """XLA_FLAGS with `_FAST_COMPILE` added, or None (opted out, already decided, or refused
    by this jaxlib). Runs before JAX is imported: XLA reads XLA_FLAGS once per process."""
    flags = os.environ.get("XLA_FLAGS", "")
    if os.environ.get("JLMPC_TEST_XLA_DEFAULT") == "1" or "fusion_emitters" in flags:
        return None
    new = f"{flags} {_FAST_COMPILE}".strip()
    code = "import jax; jax.numpy.zeros(1).block_until_ready()"
    try:
        probe = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120,
                               env={**os.environ, "XLA_FLAGS": new, "JAX_PLATFORMS": "cpu"})
    except subprocess.TimeoutExpired:
        return None
    return new if probe.returncode == 0 else None


if (_flags := _fast_compile_flags()) is not None:
    os.environ["XLA_FLAGS"] = _flags

import jax  # noqa: E402  (after XLA_FLAGS)

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


def pytest_configure(config):
    """The `jlmpc` commands the end-to-end tests start get one compilation cache per test run
    (`JLMPC_JAX_CACHE`, experiments/_jaxcache.py), shared by the xdist workers, which inherit
    the environment: the runs start cold, as on a fresh machine, and nothing is written into
    the user's ~/.cache. A cache the user set is kept."""
    import os
    import tempfile

    if hasattr(config, "workerinput") or "JLMPC_JAX_CACHE" in os.environ \
            or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    path = tempfile.mkdtemp(prefix="jlmpc-test-jaxcache-")
    os.environ["JLMPC_JAX_CACHE"] = path
    config._jlmpc_test_cache = path


def pytest_unconfigure(config):
    import shutil

    path = getattr(config, "_jlmpc_test_cache", None)
    if path:
        shutil.rmtree(path, ignore_errors=True)
