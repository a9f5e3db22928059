"""Test-suite configuration: float64 everywhere (reference comparisons need it), and strict
dtype and rank promotion (as diffrax's test suite): an implicit promotion in the library is
an error. (The one exception is inside MJX, third-party code: `rollouts.envs.car`
calls it under standard promotion, `mjx_promotion`.)"""

import jax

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
