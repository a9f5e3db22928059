"""The worker processes of `host_closed_loops` (`jlmpc.robust._processes`) die with their
parent (issue 18): a SIGKILL or SIGTERM of the process that runs the closed loops leaves no
worker running and nothing written into its stdout or stderr afterwards; SIGTERM still ends
it with the signal's status. Plus the plain contract of `run_in_processes` (order, the
workers' environment, a worker's exception)."""

import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from jlmpc.examples import robust_double_integrator
from jlmpc.robust._processes import RemoteTraceback, run_in_processes
from jlmpc.terminals import polyhedral_terminal
from rollouts.disturbances import box_uniform

ROOT = Path(__file__).resolve().parents[2]

# 2 x 4096 closed loops on Clarabel (the slower host solver): each worker's chunk takes far
# longer than the test waits
SCRIPT = """
import pickle, sys
import jax
jax.config.update("jax_enable_x64", True)
from jlmpc.robust.host_loops import host_closed_loops
ctrl, lp, O, x0, ws = pickle.load(open(sys.argv[1], "rb"))
host_closed_loops(ctrl, lp, O, x0, ws, workers=2, solver="clarabel")
print("finished", flush=True)
"""


def _stat(pid):
    """(state, ppid, start time) of a process from /proc, None if there is none."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    f = text.rsplit(")", 1)[1].split()
    return f[0], int(f[1]), f[19]


def _children(pid):
    """{child pid: its start time} (a pid and its start time name one process)."""
    out = {}
    for d in os.listdir("/proc"):
        st = _stat(d) if d.isdigit() else None
        if st is not None and st[1] == pid:
            out[int(d)] = st[2]
    return out


def _alive(pid, start):
    st = _stat(pid)
    return st is not None and st[2] == start and st[0] != "Z"     # a zombie is dead


def _in_job(pid):
    """The worker has imported the solvers (the next thing it does is the job)."""
    try:
        return "clarabel" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.fixture(scope="module")
def loops_file(tmp_path_factory):
    prob = robust_double_integrator(N=2, mrpi_epsilon=1e-2)
    lp = [np.asarray(a) for a in prob.ctrl.lp(polyhedral_terminal(prob.O))]
    ws = np.asarray(box_uniform(jax.random.PRNGKey(1), [-0.1, -0.1], [0.1, 0.1], (8192, 12)))
    path = tmp_path_factory.mktemp("loops") / "loops.pkl"
    path.write_bytes(pickle.dumps((prob.ctrl, lp, prob.O, np.array([-0.9, 0.2]), ws)))
    return path


@pytest.mark.e2e
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc, PR_SET_PDEATHSIG")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_workers_die_with_their_parent_and_stay_silent(loops_file, tmp_path, sig):
    out, err = tmp_path / "stdout", tmp_path / "stderr"
    path = [str(ROOT), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(path)}
    with open(out, "wb") as fo, open(err, "wb") as fe:
        proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(loops_file)], stdout=fo,
                                stderr=fe, env=env, cwd=ROOT, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            kids = _children(proc.pid)
            if sum(map(_in_job, kids)) >= 2:
                break
            assert proc.poll() is None, err.read_text()
            assert time.monotonic() < deadline, f"no busy workers: {kids}"
            time.sleep(0.2)
        time.sleep(1.0)                                # into their chunks
        kids = _children(proc.pid)
        assert all(_alive(p, s) for p, s in kids.items())
        sizes = out.stat().st_size, err.stat().st_size
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == -sig           # 137 / 143 in a shell
        time.sleep(2.0)
        assert [p for p, s in kids.items() if _alive(p, s)] == []
        assert (out.stat().st_size, err.stat().st_size) == sizes, err.read_text()
        assert "Traceback" not in err.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        try:                          # whatever is left of this test's process group
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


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
