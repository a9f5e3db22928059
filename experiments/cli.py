"""The `jlmpc` command: `jlmpc run <experiment> [--out DIR] [options]`, `jlmpc list`.

Each experiment module defines `DESCRIPTION: str`, `add_arguments(parser)` and
`run(args) -> dict`; `run` writes its figures into `args.out` and returns the results, which
this layer completes with `experiment`, `wall_time_s` and `config`, writes to `results.json`,
and prints as a comparison table (ours beside the thesis').
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

from experiments._output import format_comparison, write_json

# name -> module. Add a line here for each new experiment.
EXPERIMENTS: dict[str, str] = {
    "ch3-feasibility": "experiments.ch3_feasibility",
    "ch4-clqr": "experiments.ch4_clqr",
    "ch5-double-integrator": "experiments.ch5_double_integrator",
    "ch5-dubins-racing": "experiments.ch5_dubins_racing",
    "ch5-obstacle": "experiments.ch5_obstacle",
    "ch4-dubins": "experiments.ch4_dubins",
    "car-demo": "experiments.car_demo",
    "ch9-racing-oval": "experiments.ch9_racing_oval",
    "ch9-racing-lshape": "experiments.ch9_racing_lshape",
    "ch6-exploration": "experiments.ch6_exploration",
    "ch6-approximation": "experiments.ch6_approximation",
    "ch6-improvement": "experiments.ch6_improvement",
    "ch6-parking": "experiments.ch6_parking",
}


def _load(name: str):
    if name not in EXPERIMENTS:
        known = ", ".join(sorted(EXPERIMENTS))
        raise SystemExit(f"jlmpc: unknown experiment {name!r}; known experiments: {known}")
    return importlib.import_module(EXPERIMENTS[name])


def _parser_for(name: str, module) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"jlmpc run {name}", description=module.DESCRIPTION)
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


def run_experiment(name: str, argv: list[str]) -> dict:
    """Runs one experiment with command-line arguments `argv`; returns what it wrote."""
    module = _load(name)
    args = _parser_for(name, module).parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    results = module.run(args)
    wall = time.perf_counter() - start
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    payload = {"experiment": name, "wall_time_s": wall, **results,
               "config": {**config, **results.get("config", {})}}
    write_json(args.out / "results.json", payload)
    print(f"== {name}: {module.DESCRIPTION}")
    if results.get("comparison"):
        print(format_comparison(results["comparison"]))
    print(f"wall time {wall:.2f} s; results in {args.out / 'results.json'}")
    return payload


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in {"-h", "--help"}:
        print(__doc__.strip())
        return 0
    if argv[0] == "list":
        for name in sorted(EXPERIMENTS):
            print(f"{name:24s} {_load(name).DESCRIPTION}")
        return 0
    if argv[0] == "run" and len(argv) >= 2:
        run_experiment(argv[1], argv[2:])
        return 0
    print("usage: jlmpc run <experiment> [--out DIR] [options] | jlmpc list", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
