"""Where the CLI's persistent compilation cache goes (experiments/_jaxcache.py)."""

from pathlib import Path

from experiments._jaxcache import cache_dir


def test_cache_dir_order():
    assert cache_dir({"JAX_COMPILATION_CACHE_DIR": "/a", "JLMPC_JAX_CACHE": "/b"}) == Path("/a")
    assert cache_dir({"JLMPC_JAX_CACHE": "/b"}) == Path("/b")
    assert cache_dir({"XDG_CACHE_HOME": "/c"}) == Path("/c/jlmpc/jax")
    assert cache_dir({}) == Path.home() / ".cache" / "jlmpc" / "jax"
    for off in ("off", "0", "", "None"):
        assert cache_dir({"JLMPC_JAX_CACHE": off}) is None
