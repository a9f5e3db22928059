"""The `jlmpc` command's synchronous CPU dispatch (experiments/_dispatch.py)."""

import json
import subprocess
import sys
from pathlib import Path

from experiments._dispatch import wanted


def test_wanted_reads_the_opt_out():
    assert wanted({})
    assert wanted({"JLMPC_CPU_ASYNC_DISPATCH": "0"})
    for on in ("1", "on", "TRUE", " yes "):
        assert not wanted({"JLMPC_CPU_ASYNC_DISPATCH": on})


def _configure_in_child(env_value, compute_first):
    code = (
        "import json, os, jax\n"
        f"{'jax.numpy.zeros(1).block_until_ready()' if compute_first else ''}\n"
        "from experiments._dispatch import configure\n"
        "print(json.dumps([configure(), jax.config.values['jax_cpu_enable_async_dispatch']]))\n")
    env = {"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin"}
    if env_value is not None:
        env["JLMPC_CPU_ASYNC_DISPATCH"] = env_value
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120, check=True,
                         cwd=Path(__file__).resolve().parents[2])
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_configure_turns_async_dispatch_off_before_the_backend_exists():
    assert _configure_in_child(None, compute_first=False) == [True, False]
    assert _configure_in_child("1", compute_first=False) == [False, True]
    # too late: the CPU client was created asynchronous, and configure says so
    assert _configure_in_child(None, compute_first=True) == [False, True]
