"""The `jlmpc` command.

Each experiment module defines `DESCRIPTION: str`, `add_arguments(parser)` and
`run(args) -> dict`; `run` writes its figures into `args.out` and returns the results, which
this layer completes with `experiment`, `wall_time_s` and `config`, writes to `results.json`,
and prints as a comparison table with verdicts (`experiments/_compare.py`).
"""

from __future__ import annotations

import argparse
import ast
import difflib
import functools
import importlib
import importlib.util
import os
import shutil
import sys
import time
from pathlib import Path

# name -> (module, extra it needs or None). Add a line here for each new experiment.
EXPERIMENTS: dict[str, tuple[str, str | None]] = {
    "ch3-feasibility": ("experiments.ch3_feasibility", None),
    "ch4-clqr": ("experiments.ch4_clqr", None),
    "ch4-dubins": ("experiments.ch4_dubins", None),
    "ch5-obstacle": ("experiments.ch5_obstacle", None),
    "ch5-double-integrator": ("experiments.ch5_double_integrator", None),
    "ch5-dubins-racing": ("experiments.ch5_dubins_racing", None),
    "ch6-approximation": ("experiments.ch6_approximation", None),
    "ch6-exploration": ("experiments.ch6_exploration", None),
    "ch6-improvement": ("experiments.ch6_improvement", None),
    "ch6-parking": ("experiments.ch6_parking", None),
    "sensitivity-ch6": ("experiments.sensitivity_ch6", None),
    "tune-mpc": ("experiments.tune_mpc", None),
    "car-demo": ("experiments.car_demo", "mjx"),
    "ch9-racing-oval": ("experiments.ch9_racing_oval", "mjx"),
    "ch9-racing-lshape": ("experiments.ch9_racing_lshape", "mjx"),
    "ch10-double-integrator": ("experiments.ch10_double_integrator", None),
    "ch8-tube": ("experiments.ch8_tube", None),
    "ch10-racing-oval": ("experiments.ch10_racing_oval", "mjx"),
    "ch10-racing-lshape": ("experiments.ch10_racing_lshape", "mjx"),
    "sysid-car": ("experiments.sysid_car", "mjx"),
    "ch7-iterative": ("experiments.ch7_iterative", None),
    "ch7-domain": ("experiments.ch7_domain", None),
    "ch7-safe-policy": ("experiments.ch7_safe_policy", None),
}
EXTRAS = {"mjx": ("mujoco", "mujoco-mjx", "brax")}  # distributions (pyproject's [mjx] extra)
COMMANDS = ("run", "list", "report")

USAGE = """\
usage: jlmpc run <experiment> [--out DIR] [--quick] [--resume] [--quiet] [options]
       jlmpc run all [--quick] [--out DIR]     every experiment, then the report
       jlmpc list                              the experiments
       jlmpc report [DIR]                      report.html + report.md of a results folder
       jlmpc run <experiment> --help           an experiment's options"""

# What a run writes into its folder; removed at the start of a fresh run (never other files).
OUTPUTS = ("results.json", "partial.json", "figures.json", "report.html", "report.md")


class UsageError(Exception):
    """A user error: `main` prints it as one line on stderr and exits with status 2, before
    any work."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not usage + traceback
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def _suggest(word: str, options) -> str:
    close = difflib.get_close_matches(word, list(options), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


@functools.cache
def _module_body(name: str) -> tuple:
    """The top-level statements of the experiment's source (parsed once per process)."""
    spec = importlib.util.find_spec(EXPERIMENTS[name][0])
    return tuple(ast.parse(Path(spec.origin).read_text()).body)


def _module_flag(name: str, flag: str) -> bool:
    """Whether the experiment's source sets `<flag> = True` (read without importing it, like
    `description`)."""
    for node in _module_body(name):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == flag
                                                for t in node.targets):
            return ast.literal_eval(node.value) is True
    return False


def uses_figure_worker(name: str) -> bool:
    """Whether the experiment sets `FIGURE_WORKER = True` (`experiments._figworker`)."""
    return _module_flag(name, "FIGURE_WORKER")


def is_host_loop(name: str) -> bool:
    """Whether the experiment sets `HOST_LOOP = True`: a sequential loop of small JAX calls,
    run on one CPU (`experiments._dispatch`)."""
    return _module_flag(name, "HOST_LOOP")


def description(name: str) -> str:
    """An experiment's DESCRIPTION read from its source (no import: `list` stays fast and works
    without the optional extras)."""
    for node in _module_body(name):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "DESCRIPTION"
                                                for t in node.targets):
            return ast.literal_eval(node.value)
        if isinstance(node, ast.ImportFrom) and any(a.name == "DESCRIPTION" for a in node.names):
            src = importlib.util.find_spec(node.module).origin
            for sub in ast.parse(Path(src).read_text()).body:
                if isinstance(sub, ast.Assign) and any(getattr(t, "id", None) == "DESCRIPTION"
                                                       for t in sub.targets):
                    return ast.literal_eval(sub.value)
    return ""


def missing_extra(name: str) -> str | None:
    """The extra an experiment needs and this install lacks, or None."""
    extra = EXPERIMENTS[name][1]
    if extra is None:
        return None
    from importlib import metadata

    for dist in EXTRAS[extra]:
        try:
            metadata.version(dist)
        except metadata.PackageNotFoundError:
            return extra
    return None


def _load(name: str):
    if name not in EXPERIMENTS:
        raise UsageError(f"unknown experiment {name!r}{_suggest(name, EXPERIMENTS)} "
                         "(jlmpc list shows them)")
    extra = missing_extra(name)
    if extra:
        raise UsageError(f"{name} needs the {extra} extra: pip install 'jlmpc[{extra}]' "
                         "(from a clone: pip install -e '.[mjx]')")
    return importlib.import_module(EXPERIMENTS[name][0])


def _parser_for(name: str, module) -> argparse.ArgumentParser:
    parser = _Parser(prog=f"jlmpc run {name}", description=module.DESCRIPTION)
    parser.add_argument("--out", type=Path, default=Path("results") / name,
                        help="output folder (default: results/<name>)")
    parser.add_argument("--float32", action="store_true",
                        help="run in float32 (default: float64, as the thesis comparisons need)")
    parser.add_argument("--resume", action="store_true",
                        help="continue from the last checkpoint in <out>/checkpoint (same "
                             "arguments); results equal an uninterrupted run's")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress bars (they are off anyway when not on a terminal)")
    module.add_arguments(parser)
    return parser


def prepare_output(out: Path, resume: bool) -> None:
    """Checks that `out` is (or can be made) a writable folder, and removes what an earlier run
    wrote there (results, figures listed in figures.json, the checkpoint unless resuming)."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"argument --out: {str(out)!r} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".jlmpc-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise UsageError(f"argument --out: cannot write into {str(out)!r} "
                         f"({e.strerror or e})") from None
    import json

    index = out / "figures.json"
    if index.is_file():
        try:
            figures = json.loads(index.read_text())
        except ValueError:
            figures = {}
        names = figures.get("figures", figures) if isinstance(figures, dict) else figures
        for entry in names or []:
            fname = entry.get("file") if isinstance(entry, dict) else entry
            if isinstance(fname, str) and "/" not in fname:
                (out / fname).unlink(missing_ok=True)
    for fname in OUTPUTS:
        (out / fname).unlink(missing_ok=True)
    if not resume and (out / "checkpoint").is_dir():
        shutil.rmtree(out / "checkpoint")


def run_experiment(name: str, argv: list[str]) -> dict:
    """Runs one experiment with command-line arguments `argv`; returns what it wrote."""
    from experiments import _dispatch
    from experiments._compare import check_rows, tally
    from experiments._output import format_comparison, write_json
    from experiments.bench._machine import machine

    known = name in EXPERIMENTS and not missing_extra(name) \
        and not {"-h", "--help"} & set(argv)
    if known and uses_figure_worker(name):
        from experiments import _figworker

        _figworker.prestart()   # matplotlib imported in a child while JAX is imported here
    # before any JAX computation, after the worker started (it keeps every CPU)
    _dispatch.configure(host_loop=known and is_host_loop(name))
    module = _load(name)
    args = _parser_for(name, module).parse_args(argv)
    prepare_output(args.out, args.resume)
    import jax

    from experiments import _jaxcache

    _jaxcache.enable()   # compiled executables reused across runs (experiments/_jaxcache.py)
    jax.config.update("jax_enable_x64", not args.float32)
    start = time.perf_counter()
    results = module.run(args)
    wall = time.perf_counter() - start
    rows = results.get("comparison") or []
    check_rows(rows)
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    payload = {"experiment": name, "wall_time_s": wall, **results, "verdicts": tally(rows),
               "machine": machine(), "config": {**config, **results.get("config", {})}}
    write_json(args.out / "results.json", payload)
    print(f"== {name}: {module.DESCRIPTION}")
    if rows:
        print(format_comparison(rows))
        counts = ", ".join(f"{n} {v}" for v, n in payload["verdicts"].items() if n)
        print(f"verdicts: {counts}")
    print(f"wall time {wall:.2f} s; results in {args.out / 'results.json'}")
    return payload


def run_all(argv: list[str]) -> int:
    """`jlmpc run all [--quick] [--out DIR]`: every experiment (its quick variant where it has
    one), each in DIR/<name>, one after another; a failure is reported and the rest run; then
    the report. Exit status 1 if any failed."""
    import subprocess

    parser = _Parser(prog="jlmpc run all", description=run_all.__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("results"))
    args = parser.parse_args(argv)
    prepare_output(args.out, resume=False)
    failed = []
    for name in EXPERIMENTS:
        if missing_extra(name):
            print(f"-- {name}: skipped ({EXPERIMENTS[name][1]} extra not installed)")
            continue
        cmd = [sys.executable, "-m", "experiments.cli", "run", name, "--out",
               str(args.out / name)]
        if args.quick and _has_quick(name):
            cmd.append("--quick")
        print(f"-- {name}: {' '.join(cmd[3:])}", flush=True)
        rc = subprocess.call(cmd)
        if rc:
            failed.append(name)
            print(f"-- {name}: FAILED (exit status {rc})", flush=True)
    from experiments.report import write_report

    html, _ = write_report(args.out)
    print(f"report: {html}" + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


def _has_quick(name: str) -> bool:
    parser = argparse.ArgumentParser()
    importlib.import_module(EXPERIMENTS[name][0]).add_arguments(parser)
    return "--quick" in parser._option_string_actions


def _help() -> str:
    lines = [USAGE, "", "experiments:"]
    for name in EXPERIMENTS:
        extra = EXPERIMENTS[name][1]
        tag = f" [needs jlmpc[{extra}]]" if extra and missing_extra(name) else ""
        lines.append(f"  {name:24s} {description(name)}{tag}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if not argv or argv[0] in {"-h", "--help", "help"}:
            print(_help())
            return 0
        cmd = argv[0]
        if cmd == "list":
            for name in EXPERIMENTS:
                extra = EXPERIMENTS[name][1]
                tag = f"  [needs: pip install 'jlmpc[{extra}]']" if missing_extra(name) else ""
                print(f"{name:24s} {description(name)}{tag}")
            return 0
        if cmd == "report":
            from experiments.report import write_report

            folder = Path(argv[1]) if len(argv) > 1 else Path("results")
            if not folder.is_dir():
                raise UsageError(f"argument DIR: {str(folder)!r} is not a folder")
            html, md = write_report(folder)
            print(f"wrote {html} and {md}")
            return 0
        if cmd == "run":
            if len(argv) < 2 or argv[1].startswith("-"):
                raise UsageError("jlmpc run needs an experiment name or 'all' (jlmpc list "
                                 "shows them)")
            if argv[1] == "all":
                return run_all(argv[2:])
            run_experiment(argv[1], argv[2:])
            return 0
        raise UsageError(f"unknown command {cmd!r}{_suggest(cmd, COMMANDS)} (jlmpc --help "
                         "shows the commands)")
    except UsageError as e:
        print(f"jlmpc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jlmpc: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `jlmpc list | head`: the reader left; no traceback
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def entry() -> None:
    """The `jlmpc` console script (and `python -m experiments.cli`): `main`, then, once it
    returned, the process ends without the interpreter's teardown (JAX's alone takes ~0.2 s,
    7% of `jlmpc run ch4-clqr`); every output was written and closed by then, stdout and
    stderr are flushed here. An exception (or argparse's SystemExit) ends it as usual."""
    code = main()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except BrokenPipeError:  # the reader left (`jlmpc list | head`)
        pass
    os._exit(code)


if __name__ == "__main__":
    entry()
