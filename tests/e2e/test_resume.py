"""Crash-safe runs: a real `jlmpc run` is SIGKILLed in the middle of its learning iterations
(once a partial checkpoint is on disk), continued with `--resume`, and its results.json must
equal an uninterrupted run's exactly (CPU, float64, same seed), all but the wall-clock
timings. A resume with other arguments is refused in one line."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.e2e

#: wall-clock measurements: they differ between any two runs
WALL = {"wall_time_s", "learning_wall_time_s", "learning_wall_time_warm_s", "setup_time_s",
        "closed_loop_step_time_s", "qp_solve_time_s", "time_s"}
TIMED_ROWS = ("(s, warm)",)
PER_RUN = {"out", "resume", "quiet"}          # config entries that name the run itself
#: machine entries of one process: a host loop's CPU (experiments/_dispatch.py); two runs side
#: by side are pinned to different CPUs
PER_PROCESS = {"cpus_allowed"}


def untimed(value, key=None):
    if isinstance(value, dict):
        return {k: untimed(v, k) for k, v in value.items()
                if k not in WALL and not (key == "config" and k in PER_RUN)
                and not (key == "machine" and k in PER_PROCESS)}
    if isinstance(value, list):
        return [untimed(v) for v in value if not (
            isinstance(v, dict) and any(t in str(v.get("quantity")) for t in TIMED_ROWS))]
    return value


def command(name, out, *args):
    return [sys.executable, "-m", "experiments.cli", "run", name, "--out", str(out), *args]


#: a checkpoint after every iteration (default: at most one a second), so that a run can be
#: killed between two of them
ENV = {**os.environ, "JLMPC_CHECKPOINT_INTERVAL": "0"}


def kill_mid_run(proc, meta, min_seq):
    """SIGKILLs `proc` once the stage metadata `meta` records a partial state with seq >=
    min_seq; returns that metadata (read after the kill)."""
    deadline = time.monotonic() + 240
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            m = json.loads(meta.read_text())
            if m["seq"] >= min_seq and not m["done"]:
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return json.loads(meta.read_text())


def killed_and_resumed(tmp_path, name, stage, min_seq, *args):
    """(uninterrupted results, resumed results, the killed run's checkpoint metadata, the
    resume's stderr); the uninterrupted run and the one to kill run side by side."""
    full, cut = tmp_path / "full", tmp_path / "cut"
    a = subprocess.Popen(command(name, full, *args), stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True, env=ENV)
    b = subprocess.Popen(command(name, cut, *args), stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, env=ENV)
    meta = kill_mid_run(b, cut / "checkpoint" / f"{stage}.json", min_seq)
    _, err = a.communicate(timeout=300)
    assert a.returncode == 0, err
    assert b.returncode == -signal.SIGKILL and not (cut / "results.json").exists()
    written = (cut / "checkpoint" / "args.json").stat()
    r = subprocess.run(command(name, cut, "--resume", *args), capture_output=True, text=True,
                       timeout=300, env=ENV)
    assert r.returncode == 0, r.stderr
    again = (cut / "checkpoint" / "args.json").stat()     # continued, not cleared and redone
    assert (again.st_ino, again.st_mtime_ns) == (written.st_ino, written.st_mtime_ns)
    return (json.loads((full / "results.json").read_text()),
            json.loads((cut / "results.json").read_text()), meta, r.stderr)


def test_ch4_clqr_killed_mid_learning_resumes_to_the_same_results(tmp_path):
    want, got, meta, err = killed_and_resumed(tmp_path, "ch4-clqr", "run0", 1,
                                              "--iterations", "6")
    assert not meta["done"] and 1 <= meta["seq"] < 6      # killed inside run 0's iterations
    assert "resuming from" in err
    assert got["config"]["resume"] and not want["config"]["resume"]
    assert untimed(got) == untimed(want)
    assert len(got["runs"][0]["iteration_cost"]) == 7
    # other arguments: refused in one line naming the argument, nothing run
    r = subprocess.run(command("ch4-clqr", tmp_path / "cut", "--resume", "--iterations", "5"),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert r.stderr.strip().count("\n") == 0 and "--iterations 6" in r.stderr


@pytest.mark.slow  # ~20 s; tests/robust/test_parking.py resumes run_lmpc by default
def test_ch6_parking_killed_mid_iterations_resumes_to_the_same_results(tmp_path):
    """The PRNG key and the pooled statistics carried across iterations (Chapter 6)."""
    want, got, meta, _ = killed_and_resumed(tmp_path, "ch6-parking", "seed0-min", 2, "--n", "19",
                                            "--p", "0.2", "--C", "30", "--R", "200",
                                            "--iterations", "6", "--seeds", "2")
    assert not meta["done"] and 2 <= meta["seq"] < 7
    assert untimed(got) == untimed(want)
    assert len(got["iterations"]) == 7
