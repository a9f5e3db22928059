"""Worker processes that live no longer than the call that started them.

`run_in_processes(fn, jobs, env)` runs fn(job) for each job in a fresh interpreter of its own
(`sys.executable` with the parent's interpreter flags and `sys.path`, started with
`subprocess`, one per job, all at once) and returns the results in the order of `jobs`. A
worker's exception is raised in the parent, its traceback as the `__cause__`. `env` is added
to the workers' environment only: the parent's `os.environ` is not touched.

Lifecycle (issue 18). After a SIGKILL or SIGTERM of the parent, the workers of a
`multiprocessing` pool ran on until their chunk ended and then wrote BrokenPipe tracebacks
(their result queue) into the terminal; multiprocessing's resource tracker, a child of the
parent too, outlived it as well and, once the last worker had gone, warned there about the
pool queues' named semaphores ("leaked semaphore objects"). Here:

- The parent dies, however (SIGKILL included). On Linux a worker's first statements set
  `prctl(PR_SET_PDEATHSIG, SIGKILL)` and then compare `os.getppid()` with the parent's pid
  given on its command line, exiting at once if the parent died before the prctl. The kernel
  sends that signal when the *thread* that forked the worker exits, not the process: the
  workers are started and waited for in the calling thread, which kills them before it
  returns or raises, so whichever thread calls this outlives its workers. Everywhere (the
  fallback off Linux, untested there) a worker also watches its stdin, a pipe from the
  parent kept open until the result is read: at its end of file the parent is gone and the
  worker leaves with `os._exit` (no traceback, no output); this takes effect at the worker's
  next switch between Python threads, not at once.
- SIGTERM of the parent while the workers run in the main thread and SIGTERM has its default
  action: a handler kills and reaps the workers, restores the default action and raises
  SIGTERM again, so the parent dies as it would have (exit status 143, -15 to `subprocess`),
  without a traceback. A SIGTERM handler the program installed is left in place (if it
  raises, the workers are killed on the way out).
- SIGINT: the workers ignore it (a terminal's Ctrl-C reaches the whole process group); the
  parent's KeyboardInterrupt kills them on its way out.
- No `multiprocessing`: no resource tracker process, no named semaphores, no queue feeder
  threads. The job and the result travel pickled through pipes. Inside a worker, file
  descriptor 1 is the result pipe's, and what the worker prints goes to the parent's stderr.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterable, Mapping

# The worker's first statements: SIGINT ignored, the death signal, the check that the parent
# is still the one that started it, then the job; `_serve` from this file, loaded by path (the
# worker imports the project only if the job needs it).
_BOOT = f"""\
import os, signal, sys
signal.signal(signal.SIGINT, signal.SIG_IGN)
if sys.platform.startswith("linux"):
    import ctypes
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
if os.getppid() != int(sys.argv[1]):
    os._exit(1)
import importlib.util, pickle
path, blob = pickle.load(sys.stdin.buffer)
sys.path[:] = path
spec = importlib.util.spec_from_file_location("_jlmpc_worker_boot", {__file__!r})
boot = importlib.util.module_from_spec(spec)
spec.loader.exec_module(boot)
boot._serve(blob)
"""


class RemoteTraceback(Exception):
    """The formatted traceback of a worker's exception (the `__cause__` of its re-raise)."""

    def __str__(self):
        return self.args[0]


def _exit_at_eof(fd: int) -> None:
    """Blocks on the pipe from the parent; its end of file means the parent is gone."""
    while True:
        try:
            if not os.read(fd, 4096):
                break
        except OSError:
            break
    os._exit(0)


def _serve(blob: bytes) -> None:
    """In the worker: fn(job) from the pickled blob; (True, result) or (False, exception,
    traceback) pickled onto the original stdout; then the worker exits."""
    import traceback

    out = os.dup(1)
    os.dup2(2, 1)                      # prints of the job go to stderr, not into the result
    threading.Thread(target=_exit_at_eof, args=(0,), daemon=True).start()
    try:
        fn, job = pickle.loads(blob)
        data = pickle.dumps((True, fn(job)), protocol=pickle.HIGHEST_PROTOCOL)
    except BaseException as e:         # noqa: BLE001  (handed to the parent)
        tb = traceback.format_exc()
        try:
            data = pickle.dumps((False, e, tb), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:              # noqa: BLE001  (an exception that cannot be pickled)
            data = pickle.dumps((False, RuntimeError(repr(e)), tb))
    try:
        with os.fdopen(out, "wb") as f:
            f.write(data)
    except BrokenPipeError:            # the parent is gone: leave without a word
        os._exit(0)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(0)                        # no interpreter teardown (as a pool's terminate())


def _interpreter_flags() -> list[str]:
    flags = getattr(subprocess, "_args_from_interpreter_flags", None)
    return flags() if flags is not None else []


class _Worker:
    def __init__(self, env: Mapping[str, str]):
        self.proc = subprocess.Popen(
            [sys.executable, *_interpreter_flags(), "-c", _BOOT, str(os.getpid())],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=dict(env))

    def send(self, fn, job) -> None:
        blob = pickle.dumps((fn, job), protocol=pickle.HIGHEST_PROTOCOL)
        with contextlib.suppress(BrokenPipeError):      # it died: `result` says so
            pickle.dump((list(sys.path), blob), self.proc.stdin,
                        protocol=pickle.HIGHEST_PROTOCOL)
            self.proc.stdin.flush()        # stdin stays open: its end of file is our death

    def result(self):
        data = self.proc.stdout.read()
        try:
            msg = pickle.loads(data)
        except Exception:                  # noqa: BLE001  (cut short: the worker died)
            rc = self.proc.wait()
            raise RuntimeError(f"worker process {self.proc.pid} exited with status {rc} "
                               "before returning its result") from None
        if msg[0]:
            return msg[1]
        raise msg[1] from RemoteTraceback(msg[2])

    def kill_now(self) -> None:
        """From the SIGTERM handler: no `Popen` locks (the main thread may hold one)."""
        if self.proc.returncode is None:
            with contextlib.suppress(OSError):
                os.kill(self.proc.pid, signal.SIGKILL)
            with contextlib.suppress(OSError):
                os.waitpid(self.proc.pid, 0)

    def stop(self, kill: bool) -> None:
        if kill and self.proc.poll() is None:
            self.proc.kill()
        for f in (self.proc.stdin, self.proc.stdout):
            with contextlib.suppress(OSError):
                f.close()
        try:
            self.proc.wait(timeout=None if kill else 10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@contextlib.contextmanager
def _sigterm_kills(workers: list[_Worker]):
    """While active, SIGTERM (if at its default action) kills and reaps `workers`, then
    kills this process with SIGTERM as the default action would have."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL):
        yield
        return

    def handler(signum, frame):
        for w in workers:
            w.kill_now()
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        signal.raise_signal(signal.SIGTERM)

    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def run_in_processes(fn: Callable, jobs: Iterable, env: Mapping[str, str] | None = None) -> list:
    """[fn(job) for job in jobs], each in a worker process of its own, all at once (`fn` and
    the jobs and results must pickle; `fn` importable from the parent's `sys.path`). `env`:
    variables added to the workers' environment (the parent's is left alone)."""
    jobs = list(jobs)
    environ = {**os.environ, **(env or {})}
    workers: list[_Worker] = []
    ok = False
    try:
        with _sigterm_kills(workers):
            for _ in jobs:
                workers.append(_Worker(environ))
            for w, job in zip(workers, jobs):
                w.send(fn, job)
            results = [w.result() for w in workers]
        ok = True
        return results
    finally:
        for w in workers:
            w.stop(kill=not ok)
