"""Benchmark: the authors' public code (urosolia/LMPC) run beside ours, interleaved.

Given a path to YOUR OWN clone of https://github.com/urosolia/LMPC, this script copies the
workload's folder into a temporary directory, applies the few edits the 2019 code needs under
Python 3 and today's libraries to that copy (listed below; nothing of it is vendored here),
and runs, alternating, `runs` times each:

* `clqr`: the authors' `LinearLMPC/main.py` (CVXPY + ECOS, 20 iterations from
  x0 = [-15, 0]) beside `jlmpc run ch4-clqr` (both x0 of Section 4.6.1, 20 iterations each, a
  third timed run, the CLQR optimum, figures): whole command, and the learning loop alone
  (theirs timed by two inserted `perf_counter` prints around their iteration loop, ours
  `learning_wall_time_warm_s` of results.json, the loop after compilation);
* `dubins`: the authors' `NonlinearLMPC/DubinsObstacleAvoidance_SampledSafeSet/main.py`
  (CasADi + IPOPT, 6 iterations) beside `jlmpc run ch4-dubins` (10 iterations, Table 4.1):
  whole command, closed-loop steps, and time per step (theirs: the LMPC solve times the
  script itself stores in storedData/meanTimeLMPC_P_40.txt; ours: step_time_s);
* `obstacle`: the same `main.py` of the authors (it is Section 5.6.1's time-varying LMPC:
  `safeSetOption='timeVarying'`, P = 40 data points of the last l = 3 iterations, 6
  iterations) beside `jlmpc run ch5-obstacle` (the three policies of Figures 5.5-5.6,
  (P, i) = (8, 1), (10, 2), (40, 3), 8 iterations each): whole command, steps, and time per
  step (theirs as for `dubins`; ours: the mean over the steps of our P = 40, i = 3 policy,
  their configuration, from results.json's per-iteration `mean_step_ms` weighted by T^j, as
  ch5-obstacle stores no per-step times; "steps" are that policy's, the whole command's
  per-step time divides by the steps of all three);
* `racing` (needs `--racing`, a clone of https://github.com/urosolia/RacingLMPC): their
  `src/main.py` (PID, MPC, TV-MPC laps, then `--racing-laps` LMPC laps; OSQP) with its
  `LMPC.solve` timed (sys-ID + QP build + solve, one control step) beside
  `python -m experiments.bench.racing_step --backends osqp` (the same three parts of our
  racing LMPC step, replayed from a recorded race on the bicycle plant): median per step.

Edits to the copy (each must apply, else the script stops and names it):

* LinearLMPC/main.py: `matplotlib.use('TkAgg')` -> `'Agg'` (no display); the two timing
  prints (measurement only);
* the Dubins folder (`dubins` and `obstacle`): Python 2 `print x` statements -> `print(x)`;
  tabs expanded to 8 columns (Python 2's rule, so the indentation means what it meant;
  Python 3 rejects the mix); nothing else (its `main.py` sets no matplotlib backend, draws
  nothing, and times each `lmpc.solve` itself);
* RacingLMPC's src: a dataclass field default `np.array((n, n))` -> None (Python 3.11
  rejects mutable defaults; the field is always set), NumPy 2's `int()` of a 1-element array
  (`[0]` -> `[0][0]`) and `array == []` (-> `len(...) == 0`); `Laps = 40 + numSS_it` ->
  `--racing-laps` + numSS_it (measurement length); a timer around `LMPC.solve` and a
  `return` before the plots and animation (measurement only).

Both sides run as separate processes (`subprocess`, wall time around each), warnings off
(`PYTHONWARNINGS=ignore`: CVXPY warns on each `*` matmul, 5000 times), with Python's
bytecode cache on for both (`PYTHONDONTWRITEBYTECODE` removed: each side's own source files
are compiled once, on its first run, and read back after, as pip's installed packages already
are; `--no-bytecode-cache` keeps the caller's setting). Ours first runs once
with an empty JAX compilation cache (cold, reported apart) that the timed runs then reuse
(experiments/_jaxcache.py), as a user's second run does. Ratio = ours / theirs (median);
below 1 is faster.

    python -m experiments.bench.reference --lmpc /path/to/LMPC \\
        --python /path/to/venv-with-cvxpy-ecos-casadi/bin/python [--only clqr dubins obstacle]

The reference interpreter needs numpy, scipy, matplotlib, cvxpy, ecos, casadi and dill.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CLQR_DIR = "LinearLMPC"
DUBINS_DIR = "NonlinearLMPC/DubinsObstacleAvoidance_SampledSafeSet"
#: The configuration of the authors' Dubins main.py (LMPC(ftocp, l=3, P=40)): our ch5-obstacle
#: policy compared with it per step.
OBSTACLE_POLICY = (40, 3)
LOOP_TAG = "JLMPC_BENCH loop_s"

CLQR_EDITS = [
    ("main.py", "matplotlib.use('TkAgg')", "matplotlib.use('Agg')"),
    ("main.py", 'print("Starting LMPC")',
     'print("Starting LMPC"); import time as _jt; _jt0 = _jt.perf_counter()'),
    ("main.py", "N = 100 # Set a very long horizon",
     f"print('{LOOP_TAG}', _jt.perf_counter() - _jt0); N = 100 # Set a very long horizon"),
]


RACING_TAG = "JLMPC_BENCH lmpc_step_s"
RACING_TIMER = '''import time as _jt
_jt_times = []
_jt_solve = LMPC.solve
def _jt_timed(self, *a, **k):
    _t = _jt.perf_counter()
    _r = _jt_solve(self, *a, **k)
    _jt_times.append(_jt.perf_counter() - _t)
    return _r
LMPC.solve = _jt_timed

def main():'''


def racing_edits(laps: int):
    """(file, old, new) edits of RacingLMPC's src (module docstring)."""
    ctrl = "fnc/controller/PredictiveControllers.py"
    return [
        (ctrl, "Q: np.array = field(default=np.array((n, n)))",
         "Q: np.array = field(default=None)"),
        (ctrl, "if self.xPred == []:", "if len(self.xPred) == 0:"),
        ("initControllerParameters.py", "Laps       = 40+numSS_it", f"Laps = {laps}+numSS_it"),
        ("main.py", "def main():", RACING_TIMER),
        ("main.py", '    print("===== Start Plotting")',
         f'    print("{RACING_TAG}", float(np.median(_jt_times)), float(np.mean(_jt_times)), '
         'len(_jt_times)); return'),
    ]


class EditError(RuntimeError):
    """A compatibility edit did not apply to the user's clone (another version of it)."""


def _replace(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    if text.count(old) != 1:
        raise EditError(f"{path}: expected exactly one {old!r} (found {text.count(old)}); "
                        "is this urosolia/LMPC?")
    path.write_text(text.replace(old, new))


def python3_prints(text: str) -> str:
    """Python 2 `print x` statements as `print(x)` (one statement per line, as in this code);
    tabs expanded to 8 columns."""
    out = []
    for line in text.expandtabs(8).splitlines():
        m = re.match(r"^(\s*)print(\s+(.*))?$", line)
        if m and not (m.group(3) or "").startswith("("):
            line = f"{m.group(1)}print({m.group(3) or ''})"
        out.append(line)
    return "\n".join(out) + "\n"


def prepare(clone: Path, tmp: Path, which: str, racing_laps: int = 3) -> Path:
    """A patched copy of the workload's folder of the clone; returns the folder to run in."""
    sub = {"clqr": CLQR_DIR, "dubins": DUBINS_DIR, "obstacle": DUBINS_DIR,
           "racing": "src"}[which]
    src = clone / sub
    if not (src / "main.py").is_file():
        repo = "RacingLMPC" if which == "racing" else "LMPC"
        arg = "--racing" if which == "racing" else "--lmpc"
        raise SystemExit(f"reference: argument {arg}: {src / 'main.py'} not found "
                         f"(expected a clone of https://github.com/urosolia/{repo})")
    dst = tmp / which
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("*.png", "*.gif", ".git"))
    if which == "clqr":
        for fname, old, new in CLQR_EDITS:
            _replace(dst / fname, old, new)
    elif which == "racing":
        for fname, old, new in racing_edits(racing_laps):
            _replace(dst / fname, old, new)
        track = dst / "fnc" / "simulator" / "Track.py"
        text = track.read_text()
        old = "i = int(np.where(np.squeeze(index))[0])"
        if old not in text:
            raise EditError(f"{track}: expected {old!r}; is this urosolia/RacingLMPC?")
        track.write_text(text.replace(old, "i = int(np.where(np.squeeze(index))[0][0])"))
    else:                                                # dubins, obstacle
        for f in dst.glob("*.py"):
            f.write_text(python3_prints(f.read_text()))
    return dst


def _run(cmd, cwd, env, timeout) -> tuple[float, str]:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    if p.returncode:
        raise RuntimeError(f"{' '.join(map(str, cmd))} (in {cwd}) failed with status "
                           f"{p.returncode}:\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}")
    return wall, p.stdout


def reference_run(which: str, folder: Path, python: str, env, timeout) -> dict:
    shutil.rmtree(folder / "storedData", ignore_errors=True)
    wall, out = _run([python, "main.py"], folder, env, timeout)
    r = {"wall_s": wall}
    if which == "clqr":
        m = re.search(rf"{LOOP_TAG} ([0-9.eE+-]+)", out)
        r["loop_s"] = float(m.group(1)) if m else None
    elif which == "racing":
        m = re.search(rf"{RACING_TAG} ([0-9.eE+-]+) ([0-9.eE+-]+) ([0-9]+)", out)
        if m:
            r.update(step_s=float(m.group(1)), mean_step_s=float(m.group(2)),
                     steps=int(m.group(3)))
    else:                                                # dubins, obstacle
        steps = out.count("State trajectory at time")
        rows = [list(map(float, ln.split())) for ln in
                (folder / "storedData" / "meanTimeLMPC_P_40.txt").read_text().splitlines()
                if ln.strip()]
        solve = sum(mean * cost for mean, cost in rows)   # their mean time per step x steps
        r.update(steps=steps, durations=[int(c) for _, c in rows],
                 solve_s=solve, per_step_s=solve / steps if steps else None,
                 wall_per_step_s=wall / steps if steps else None)
    return r


def ours_run(which: str, out: Path, env, timeout, extra) -> dict:
    if which == "racing":
        out.mkdir(parents=True, exist_ok=True)
        wall, _ = _run([sys.executable, "-m", "experiments.bench.racing_step", "--backends",
                        "osqp", "--out", str(out / "racing_step.json"), *extra], ROOT, env,
                       timeout)
        osqp = json.loads((out / "racing_step.json").read_text())["backends"]["osqp"]
        return {"wall_s": wall, "step_s": osqp["total"]["median_ms"] / 1e3,
                "mean_step_s": osqp["total"]["mean_ms"] / 1e3,
                "steps": osqp["total"]["n"]}
    name = {"clqr": "ch4-clqr", "dubins": "ch4-dubins", "obstacle": "ch5-obstacle"}[which]
    wall, _ = _run([sys.executable, "-m", "experiments.cli", "run", name, "--out", str(out),
                    "--quiet", *extra], ROOT, env, timeout)
    res = json.loads((out / "results.json").read_text())
    r = {"wall_s": wall}
    if which == "clqr":
        r["loop_s"] = res["learning_wall_time_warm_s"]
    elif which == "obstacle":
        r.update(tv_steps(res["runs"]))
        r["wall_per_step_s"] = wall / r["steps_all"] if r["steps_all"] else None
    else:
        st = res["step_time_s"]
        r.update(steps=len(st), durations=res["iteration_durations"],
                 per_step_s=statistics.mean(st), median_step_s=statistics.median(st),
                 wall_per_step_s=wall / len(st))
    return r


def _tv_solve_s(run) -> tuple[float, int]:
    """(seconds of policy evaluation, steps) of one ch5 configuration of results.json: the
    per-iteration mean step time times T^j (iterations 1..; run["steps"][0] is the first
    feasible trajectory)."""
    steps = run["steps"][1:]
    return sum(m * 1e-3 * T for m, T in zip(run["mean_step_ms"], steps) if m is not None), \
        sum(steps)


def tv_steps(runs) -> dict:
    """Steps and time per step of ch5-obstacle's results.json `runs`: of the configuration
    of the authors' main.py (OBSTACLE_POLICY, else the last one), and of all of them."""
    match = next((r for r in runs if (r["P"], r["i"]) == OBSTACLE_POLICY), runs[-1])
    solve, steps = _tv_solve_s(match)
    both = [_tv_solve_s(r) for r in runs]
    solve_all, steps_all = sum(s for s, _ in both), sum(n for _, n in both)
    last = match["median_step_ms"][-1] if match["median_step_ms"] else None
    return {"policy": [match["P"], match["i"]], "steps": steps,
            "durations": match["steps"][1:], "solve_s": solve,
            "per_step_s": solve / steps if steps else None,
            "last_median_step_s": None if last is None else last * 1e-3,
            "learn_s": match["wall_s"], "steps_all": steps_all,
            "per_step_all_s": solve_all / steps_all if steps_all else None,
            "durations_by_policy": {f"P={r['P']} i={r['i']}": r["steps"] for r in runs}}


def _median(runs, key):
    v = [r[key] for r in runs if r.get(key) is not None]
    return statistics.median(v) if v else None


def environments(base, jax_cache: Path, bytecode_cache: bool = True,
                 single_thread: bool = False) -> tuple[dict, dict]:
    """(theirs, ours): the environment of each side's processes, from `base`: warnings off,
    matplotlib's Agg backend, ours with its own JAX compilation cache; with `bytecode_cache`
    Python's default (a sandbox's PYTHONDONTWRITEBYTECODE removed: the installed packages
    have their bytecode already, each side's own files get theirs on its first run)."""
    ref_env = {**base, "PYTHONWARNINGS": "ignore", "MPLBACKEND": "Agg"}
    ours_env = {**base, "PYTHONWARNINGS": "ignore", "MPLBACKEND": "Agg",
                "JLMPC_JAX_CACHE": str(jax_cache)}
    ours_env.pop("JAX_COMPILATION_CACHE_DIR", None)
    for e in (ref_env, ours_env):
        if bytecode_cache:
            e.pop("PYTHONDONTWRITEBYTECODE", None)
        if single_thread:
            e["OPENBLAS_NUM_THREADS"] = e["OMP_NUM_THREADS"] = "1"
    return ref_env, ours_env


def compare(which: str, args, tmp: Path) -> dict:
    if which == "racing" and args.racing is None:
        raise SystemExit("reference: the racing workload needs --racing PATH (a clone of "
                         "https://github.com/urosolia/RacingLMPC)")
    clone = args.racing if which == "racing" else args.lmpc
    folder = prepare(clone, tmp, which, args.racing_laps)
    ref_env, ours_env = environments(os.environ, tmp / f"jax-cache-{which}",
                                     args.bytecode_cache, args.single_thread)
    extra = {"clqr": args.clqr_args, "dubins": args.dubins_args,
             "obstacle": args.obstacle_args, "racing": args.racing_args}[which]
    print(f"[{which}] ours, cold compilation cache ...", flush=True)
    cold = ours_run(which, tmp / f"ours-{which}", ours_env, args.timeout, extra)
    ref, ours = [], []
    for k in range(args.runs):                           # interleaved
        ref.append(reference_run(which, folder, args.python, ref_env, args.timeout))
        ours.append(ours_run(which, tmp / f"ours-{which}", ours_env, args.timeout, extra))
        print(f"[{which}] run {k + 1}/{args.runs}: authors {ref[-1]['wall_s']:.2f} s, ours "
              f"{ours[-1]['wall_s']:.2f} s", flush=True)
    keys = {"clqr": ["wall_s", "loop_s"],
            "dubins": ["wall_s", "per_step_s", "wall_per_step_s", "steps"],
            "obstacle": ["wall_s", "per_step_s", "wall_per_step_s", "steps"],
            "racing": ["step_s", "mean_step_s"]}[which]
    summary = {}
    for key in keys:
        a, b = _median(ref, key), _median(ours, key)
        summary[key] = {"authors": a, "ours": b,
                        "ratio": (b / a) if a and b is not None else None}
    return {"authors_runs": ref, "ours_runs": ours, "ours_cold_cache": cold,
            "median": summary}


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.4g}"


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--lmpc", type=Path, required=True,
                   help="path to your clone of https://github.com/urosolia/LMPC")
    p.add_argument("--python", default=sys.executable,
                   help="interpreter for the authors' code (needs cvxpy, ecos, casadi, dill)")
    p.add_argument("--racing", type=Path, default=None,
                   help="path to your clone of https://github.com/urosolia/RacingLMPC (adds "
                        "the racing workload; its interpreter needs cvxopt and osqp)")
    p.add_argument("--racing-laps", type=int, default=3,
                   help="LMPC laps of the authors' racing main (theirs: 40)")
    p.add_argument("--racing-args", type=shlex.split, default=[],
                   help="extra arguments of experiments.bench.racing_step, one string")
    p.add_argument("--only", nargs="+", choices=["clqr", "dubins", "obstacle", "racing"],
                   default=None, help="default: clqr, dubins and obstacle, and racing when "
                                      "--racing is given")
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per run")
    p.add_argument("--no-bytecode-cache", dest="bytecode_cache", action="store_false",
                   help="keep the caller's PYTHONDONTWRITEBYTECODE (the default removes it for "
                        "both sides: each compiles its modules once, as an installed package "
                        "has; a sandbox setting it makes every run recompile ~100 modules "
                        "of ours, ~0.6 s, and the few of theirs)")
    p.add_argument("--single-thread", action="store_true",
                   help="OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=1 for both sides")
    p.add_argument("--clqr-args", type=shlex.split, default=[],
                   help="extra arguments of jlmpc run ch4-clqr, one string")
    p.add_argument("--dubins-args", type=shlex.split, default=[],
                   help="extra arguments of jlmpc run ch4-dubins, one string")
    p.add_argument("--obstacle-args", type=shlex.split, default=[],
                   help="extra arguments of jlmpc run ch5-obstacle, one string")
    p.add_argument("--out", type=Path, default=Path("results/bench/reference.json"))
    args = p.parse_args(argv)
    args.lmpc = args.lmpc.expanduser().resolve()
    if args.racing is not None:
        args.racing = args.racing.expanduser().resolve()
    if args.only is None:
        args.only = ["clqr", "dubins", "obstacle"] + (["racing"] if args.racing is not None
                                                      else [])
    from experiments.bench._machine import machine

    out = {"machine": machine(), "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
           "command": " ".join(sys.argv), "lmpc_clone": str(args.lmpc),
           "bytecode_cache": args.bytecode_cache, "workloads": {}}
    with tempfile.TemporaryDirectory(prefix="jlmpc-reference-") as tmp:
        for which in args.only:
            out["workloads"][which] = compare(which, args, Path(tmp))
    print(f"\n{'workload':34s} {'authors':>10s} {'ours':>10s} {'ratio':>8s}")
    labels = {"wall_s": "whole command (s)", "loop_s": "learning loop, warm (s)",
              "per_step_s": "time per step (s, solve)", "wall_per_step_s":
              "whole command per step (s)", "steps": "closed-loop steps",
              "step_s": "control step, median (s)", "mean_step_s": "control step, mean (s)"}
    for which, res in out["workloads"].items():
        for key, v in res["median"].items():
            a, b, r = v["authors"], v["ours"], v["ratio"]
            print(f"{which + ': ' + labels[key]:34s} {_fmt(a):>10s} {_fmt(b):>10s} {_fmt(r):>8s}")
        print(f"{which + ': ours, cold JAX cache (s)':34s} {'':>10s} "
              f"{res['ours_cold_cache']['wall_s']:>10.4g}")
        if which == "obstacle":
            a, b = res["authors_runs"][-1], res["ours_runs"][-1]
            print(f"  T^j, last run: authors {a['durations']}; ours, P={b['policy'][0]} "
                  f"i={b['policy'][1]}: {b['durations']} (all: {b['durations_by_policy']})")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
