"""`jlmpc.robust._processes.run_in_processes`: results in the order of the jobs, the workers'
environment (the parent's untouched), a worker's exception raised in the parent."""

import os

import pytest

from jlmpc.robust._processes import RemoteTraceback, run_in_processes


def test_run_in_processes_returns_in_order_with_the_workers_environment():
    before = dict(os.environ)
    got = run_in_processes(os.getenv, ["JLMPC_TEST_WORKER_ENV", "PATH"],
                           env={"JLMPC_TEST_WORKER_ENV": "on"})
    assert got == ["on", os.environ.get("PATH")]
    assert dict(os.environ) == before                  # the parent's environment untouched


def test_a_workers_exception_is_raised_in_the_parent():
    with pytest.raises(ValueError, match="invalid literal") as info:
        run_in_processes(int, ["not a number"])
    assert isinstance(info.value.__cause__, RemoteTraceback)
    assert "Traceback" in str(info.value.__cause__)
