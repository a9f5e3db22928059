"""Figures drawn by a child process while the experiment computes (`FigureWorker`).

Importing matplotlib and drawing a figure take about as long as ch4-clqr's whole learning;
a `FigureWorker` starts `python -m experiments._figworker` at once (a fresh interpreter: no
JAX, no fork of a multithreaded process), which imports matplotlib while the parent works,
then draws each figure as soon as the parent `submit`s it: a function of a module of
`experiments` (one that does not import JAX) and JSON arguments (lists for arrays; Python's
floats round-trip exactly). `close()` waits for the child; when it could not start or failed,
every job is drawn again in this process (so a plotting error is raised here, and figures are
written either way). Jobs run in submission order (figures.json keeps that order).
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import tempfile
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _call(job: dict) -> None:
    module, _, name = job["fn"].partition(":")
    if module.split(".")[0] != "experiments":
        raise ValueError(f"figure worker: refusing {job['fn']!r} (not of experiments)")
    getattr(importlib.import_module(module), name)(*job["args"])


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


def main() -> int:
    from experiments._dispatch import unpin_child

    unpin_child()   # started by a command pinned to one CPU: draw on the others too
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401  (imported while the parent computes)

    for line in sys.stdin:
        try:
            _call(json.loads(line))
        except Exception:
            traceback.print_exc()
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
