"""Figures drawn by a child process while the experiment computes (`FigureWorker`).

Importing matplotlib and drawing a figure take about as long as ch4-clqr's whole learning;
a `FigureWorker` starts `python -m experiments._figworker` at once (a fresh interpreter: no
JAX, no fork of a multithreaded process), which imports matplotlib while the parent works,
then draws each figure as soon as the parent `submit`s it: a function of a module of
`experiments` (one that does not import JAX) and JSON arguments (lists for arrays; Python's
floats round-trip exactly). `close()` waits for the child; when it could not start or failed,
every job is drawn again in this process (so a plotting error is raised here, and figures are
written either way).

The child draws each job in a process forked from it (matplotlib imported and warmed up
once), several at a time: while the command still computes, on all but one of its CPUs (the
command is pinned to one, `experiments._dispatch`); once the command waits in `close()`, on
all of them (`JLMPC_FIGURE_JOBS=<n>` caps it; 1 draws one job at a time). Each forked child
keeps its figures.json entries and the worker records them in submission order, so
figures.json and every PNG are those of drawing the jobs one after the other.
"""

from __future__ import annotations

import importlib
import json
import os
import select
import subprocess
import sys
import tempfile
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _function(job: dict):
    module, _, name = job["fn"].partition(":")
    if module.split(".")[0] != "experiments":
        raise ValueError(f"figure worker: refusing {job['fn']!r} (not of experiments)")
    return getattr(importlib.import_module(module), name)


def _call(job: dict) -> None:
    _function(job)(*job["args"])


_started: FigureWorker | None = None


def prestart() -> None:
    """Starts the worker that the next `FigureWorker.shared()` returns (the `jlmpc` command
    calls this before it imports the experiment, so the child imports matplotlib while this
    process imports JAX)."""
    global _started
    if _started is None:
        _started = FigureWorker()


class FigureWorker:
    """A child process that draws figures (module docstring)."""

    @classmethod
    def shared(cls) -> FigureWorker:
        """The prestarted worker (`prestart`), else a new one."""
        global _started
        worker, _started = _started, None
        return worker if worker is not None else cls()

    def __init__(self):
        max_jobs()                     # a bad JLMPC_FIGURE_JOBS is an error here, at once
        self.jobs: list[dict] = []
        self._err = tempfile.TemporaryFile()
        env = {**os.environ, "MPLBACKEND": "Agg",
               "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "experiments._figworker"],
                                         stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                         stderr=self._err, env=env, text=True)
        except OSError:
            self.proc = None

    def submit(self, fn: str, *args) -> None:
        """Draw `fn(*args)` ("experiments.module:function", JSON-able arguments)."""
        from experiments._output import to_jsonable

        job = {"fn": fn, "args": to_jsonable(list(args))}
        self.jobs.append(job)
        if self.proc is not None:
            try:
                self.proc.stdin.write(json.dumps(job) + "\n")
                self.proc.stdin.flush()
            except OSError:            # the child is gone: close() draws here
                pass

    def close(self, timeout: float = 600.0) -> None:
        """Waits for the child; draws every job here if it could not (see module docstring)."""
        ok = False
        if self.proc is not None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
            try:
                ok = self.proc.wait(timeout=timeout) == 0
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if not ok:
            self._err.seek(0)
            why = self._err.read().decode(errors="replace").strip().splitlines()[-1:] or [""]
            print(f"figure worker failed ({why[0]}); drawing here", file=sys.stderr)
            for job in self.jobs:
                _call(job)
        self._err.close()


def max_jobs(environ=None, cpus: int | None = None) -> int:
    """How many jobs the worker draws at once once the command waits: `JLMPC_FIGURE_JOBS`
    (an int >= 1), else the CPUs this process may run on."""
    env = os.environ if environ is None else environ
    value = env.get("JLMPC_FIGURE_JOBS", "").strip()
    if value:
        try:
            n = int(value)
        except ValueError:
            n = 0
        if n < 1:
            raise ValueError(f"JLMPC_FIGURE_JOBS: expected an int >= 1, got {value!r}")
        return n
    if cpus is None:
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    return max(1, cpus)


def _warm_up() -> None:
    """One small figure drawn in memory (ticks, a legend, mathtext), so that the fonts, the
    mathtext parser and the text caches exist before the jobs' processes are forked."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [0, 1], "o-", label="$x_F$")
    ax.set_xlabel("$j$")
    ax.set_title("warm-up")
    ax.legend()
    fig.canvas.draw()
    plt.close(fig)


def _draw_forked(job: dict) -> tuple[int, str]:
    """Forks a process that draws `job`, keeping its figures.json entries in a temporary file
    (returned with the pid) for the worker to record."""
    fd, entries_path = tempfile.mkstemp(prefix="jlmpc-fig", suffix=".json")
    os.close(fd)
    pid = os.fork()
    if pid:
        return pid, entries_path
    code = 1
    try:
        from experiments import _output

        entries = []
        _output.figure_recorder = lambda out, file, meta: entries.append([str(out), file, meta])
        _call(job)
        Path(entries_path).write_text(json.dumps(_output.to_jsonable(entries)))
        code = 0
    except BaseException:
        traceback.print_exc()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def _record(entries_path: str) -> None:
    from experiments._output import record_figure

    try:
        for out, file, meta in json.loads(Path(entries_path).read_text()):
            record_figure(Path(out), file, meta)
    finally:
        Path(entries_path).unlink(missing_ok=True)


def _serve(stream, limit: int) -> int:
    """Draws the jobs read from `stream` (one JSON line each) in forked processes: at most
    `limit - 1` at once (at least 1) until the stream ends (the command still computes), then
    `limit`; records each job's figures.json entries in submission order. 0 if every job was
    drawn, else 1 (a traceback is on stderr)."""
    fd = stream.fileno()
    buffer, eof, queue = b"", False, []
    running: dict[int, tuple[int, str]] = {}     # pid -> (job index, entries file)
    finished: dict[int, str | None] = {}          # job index -> entries file, None if failed
    submitted = recorded = 0

    def reap(block: bool) -> None:
        flags = 0 if block else os.WNOHANG
        while running:
            pid, status = os.waitpid(-1, flags)
            if pid == 0:
                return
            index, path = running.pop(pid)
            if os.waitstatus_to_exitcode(status) == 0:
                finished[index] = path
            else:
                finished[index] = None
                Path(path).unlink(missing_ok=True)
            flags = os.WNOHANG

    failed = False
    while True:
        cap = limit if eof else max(1, limit - 1)
        while queue and len(running) < cap:
            job = queue.pop(0)
            _function(job)                        # imported here, once, before the fork
            pid, path = _draw_forked(job)
            running[pid] = (submitted, path)
            submitted += 1
        if eof and not running:
            return 1 if failed else 0
        if eof:
            reap(block=True)
        else:
            ready, _, _ = select.select([fd], [], [], 0.005 if running else None)
            if ready:
                chunk = os.read(fd, 1 << 16)
                eof = not chunk
                buffer += chunk if chunk else b"\n"
                *lines, buffer = buffer.split(b"\n")
                queue += [json.loads(line) for line in lines if line.strip()]
            reap(block=False)
        while recorded in finished:               # submission order
            path = finished.pop(recorded)
            if path is None:
                failed = True
            else:
                _record(path)
            recorded += 1


def main() -> int:
    from experiments._dispatch import unpin_child

    unpin_child()   # started by a command pinned to one CPU: draw on the others too
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401  (imported while the parent computes)

    limit = max_jobs()
    if not hasattr(os, "fork"):
        for line in sys.stdin:
            try:
                _call(json.loads(line))
            except Exception:
                traceback.print_exc()
                return 1
        return 0
    _warm_up()
    try:
        return _serve(sys.stdin, limit)
    except Exception:
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # every figure and figures.json are written and closed: skip the interpreter's teardown
    # of matplotlib (~0.1 s that the command would wait for in close())
    os._exit(code)
