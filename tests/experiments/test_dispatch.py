"""How the `jlmpc` command runs JAX on the host CPU (experiments/_dispatch.py): synchronous
dispatch, and one CPU for a host loop."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from experiments._dispatch import host_cpu, wanted

ROOT = Path(__file__).resolve().parents[2]


def test_wanted_reads_the_opt_out():
    assert wanted({})
    assert wanted({"JLMPC_CPU_ASYNC_DISPATCH": "0"})
    for on in ("1", "on", "TRUE", " yes "):
        assert not wanted({"JLMPC_CPU_ASYNC_DISPATCH": on})


def test_host_cpu_choice():
    assert host_cpu({0, 1, 2}, {}, current=2) == 2          # where the process runs
    assert host_cpu({0, 1, 2}, {}, current=7) == 0          # not allowed: the lowest
    assert host_cpu({0, 1, 2}, {}, current=None) == 0
    assert host_cpu({3}, {}, current=3) is None              # one CPU: nothing to pin
    assert host_cpu({0, 1}, {"JLMPC_HOST_CPU": "1"}, current=0) == 1
    assert host_cpu({0, 1}, {"JLMPC_HOST_CPU": "0"}, current=1) == 0
    for off in ("off", "OFF", "none", "no", "false"):
        assert host_cpu({0, 1}, {"JLMPC_HOST_CPU": off}, current=0) is None
    with pytest.raises(ValueError, match=r"JLMPC_HOST_CPU: expected 'off' or a CPU number in "
                                         r"\[0, 1\], got 5"):
        host_cpu({0, 1}, {"JLMPC_HOST_CPU": "5"})
    with pytest.raises(ValueError, match="got 'fast'"):
        host_cpu({0, 1}, {"JLMPC_HOST_CPU": "fast"})


def _child(code, **env_extra):
    env = {"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin", **env_extra}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120, check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _configure_code(compute_first=False, host_loop=False):
    return ("import json, os, jax\n"
            f"{'jax.numpy.zeros(1).block_until_ready()' if compute_first else ''}\n"
            "from experiments._dispatch import configure\n"
            f"r = configure(host_loop={host_loop})\n"
            "jax.numpy.zeros(1).block_until_ready()\n"
            "print(json.dumps([r, jax.config.values['jax_cpu_enable_async_dispatch'], "
            "sorted(os.sched_getaffinity(0)), os.environ.get('JLMPC_ORIGINAL_CPUS')]))\n")


def test_configure_turns_async_dispatch_off_before_the_backend_exists():
    r, flag, _, _ = _child(_configure_code())
    assert r == {"cpu_async_dispatch": False, "host_cpu": None} and flag is False
    r, flag, _, _ = _child(_configure_code(), JLMPC_CPU_ASYNC_DISPATCH="1")
    assert r["cpu_async_dispatch"] is True and flag is True
    # too late: the CPU client was created asynchronous, and configure says so
    r, flag, _, _ = _child(_configure_code(compute_first=True, host_loop=True))
    assert r == {"cpu_async_dispatch": True, "host_cpu": None} and flag is True


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to pin to one")
def test_configure_pins_a_host_loop_and_its_children_get_the_cpus_back():
    cpus = sorted(os.sched_getaffinity(0))
    r, _, aff, original = _child(_configure_code(host_loop=True))
    assert r["host_cpu"] in cpus and aff == [r["host_cpu"]]
    assert original == ",".join(map(str, cpus))
    r, _, aff, _ = _child(_configure_code(host_loop=True), JLMPC_HOST_CPU=str(cpus[-1]))
    assert r["host_cpu"] == cpus[-1] and aff == [cpus[-1]]
    r, _, aff, original = _child(_configure_code(host_loop=True), JLMPC_HOST_CPU="off")
    assert r["host_cpu"] is None and aff == cpus and original is None
    # the figure worker's call: a pinned parent's child widens back to the original CPUs
    code = ("import json, os\n"
            f"os.sched_setaffinity(0, {{{cpus[0]}}})\n"
            "from experiments._dispatch import unpin_child\n"
            "unpin_child()\n"
            "print(json.dumps(sorted(os.sched_getaffinity(0))))\n")
    assert _child(code, JLMPC_ORIGINAL_CPUS=",".join(map(str, cpus))) == cpus


def test_no_host_loop_experiment_starts_worker_processes():
    """A HOST_LOOP experiment runs pinned to one CPU, and processes it started would inherit
    that CPU: those with host worker processes (`--workers`, `host_closed_loops`) are not
    host loops."""
    import importlib.util

    from experiments.cli import EXPERIMENTS, is_host_loop

    loops = [n for n in EXPERIMENTS if is_host_loop(n)]
    assert "ch4-dubins" in loops and "ch9-racing-oval" in loops
    assert not {"ch6-exploration", "ch6-improvement", "ch6-approximation"} & set(loops)
    for name in loops:
        src = Path(importlib.util.find_spec(EXPERIMENTS[name][0]).origin).read_text()
        assert "host_closed_loops" not in src and "add_common_arguments" not in src, name
