"""Helpers shared by the tests (no test functions here)."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import jax


class _Counter(logging.Handler):
    def __init__(self):
        super().__init__()
        self.count = 0

    def emit(self, record):
        if "Finished XLA compilation" in record.getMessage():
            self.count += 1


def compilations(fn, *args, **kwargs) -> int:
    """How many XLA compilations one call of fn(*args, **kwargs) triggers (jax.log_compiles)."""
    handler = _Counter()
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    try:
        with jax.log_compiles():
            jax.block_until_ready(fn(*args, **kwargs))
    finally:
        logger.removeHandler(handler)
    return handler.count


def random_memory(seed=0, iterations=3, steps=12):
    """A Memory of `iterations` random double-integrator-sized trajectories (n = 2, m = 1,
    cost |x|^2 + |u|^2) and the trajectories [(x [L, 2], u [L-1, 1])]."""
    import numpy as np

    from jlmpc.costs import quadratic_cost
    from jlmpc.memory import add_iteration, empty_memory

    cost = quadratic_cost(np.eye(2), np.eye(1))
    rng = np.random.default_rng(seed)
    mem = empty_memory(iterations + 1, steps, 2, 1)
    trajs = []
    for _ in range(iterations):
        L = int(rng.integers(4, steps + 1))
        x = rng.normal(size=(L, 2)) * 3
        u = rng.normal(size=(L - 1, 1))
        mem = add_iteration(mem, cost, x, u)
        trajs.append((x, u))
    return mem, trajs


# --- figures.json (written by experiments/_output.py::save_figure; docs/RESULTS.md) --------

# an axis of integers: "iteration $j$", "lap", "time step $t$", "$T^j$ (steps to reach ...)"
_INDEX_AXIS = re.compile(r"^(iteration|lap|time step|lmpc step)( \$[^$]*\$)?$|steps to",
                         re.IGNORECASE)
_RAW_MATH = re.compile(r"[\^_~\\]|\b(mu|theta|lambda|gamma|eps)\b|\b[a-zA-Z]\d\b")


def _outside_mathtext(text: str) -> str:
    return re.sub(r"\$[^$]*\$", "", text)


def figure_problems(entry: dict) -> list[str]:
    """What is wrong with one figure of figures.json: an axes without an x or y label (a
    colour bar without its label), an empty axes, fractional ticks on an iteration, lap or
    time-step axis, or math written as plain text outside $...$ in a title, label or legend
    entry (T^j, R~_t, a_y, mu g, x0, ...), or no caption (`title`). Empty when the figure
    is fine."""
    bad = [] if entry.get("title") else ["no title (suptitle or axes title): no caption"]
    axes = entry.get("axes", [])
    if not axes:
        bad.append("no axes")
    texts = [("suptitle", entry.get("suptitle", ""))]
    for k, ax in enumerate(axes):
        where = f"axes {k} ({ax.get('title') or 'untitled'})"
        if ax.get("colorbar"):
            if not (ax.get("xlabel") or ax.get("ylabel")):
                bad.append(f"{where}: colour bar without a label")
        else:
            if not ax.get("has_data"):
                bad.append(f"{where}: empty axes")
            for which in ("x", "y"):
                label = ax.get(f"{which}label", "")
                if not label:
                    bad.append(f"{where}: no {which} label")
                elif _INDEX_AXIS.search(label):
                    ticks = ax.get(f"{which}ticks", [])
                    if any(abs(t - round(t)) > 1e-9 for t in ticks):
                        bad.append(f"{where}: fractional ticks {ticks} on the {which} axis "
                                   f"{label!r}")
        texts += [(f"{where} {key}", ax.get(key, "")) for key in ("title", "xlabel", "ylabel")]
        texts += [(f"{where} legend", t) for t in ax.get("legend", [])]
    for where, text in texts:
        if text and _RAW_MATH.search(_outside_mathtext(text)):
            bad.append(f"{where}: math as plain text in {text!r} (use mathtext $...$)")
    return bad


def figures_problems(out_dir) -> list[str]:
    """`figure_problems` of every figure an experiment wrote into `out_dir`, each prefixed by
    its file name, and what is wrong with `out_dir/figures.json` itself: missing, not mode
    0644, a PNG without an entry, an entry listed twice. Empty when all is fine."""
    out_dir = Path(out_dir)
    index = out_dir / "figures.json"
    if not index.is_file():
        return [f"{index}: missing"]
    bad = []
    if index.stat().st_mode & 0o777 != 0o644:
        bad.append(f"figures.json: mode {oct(index.stat().st_mode & 0o777)}, not 0o644")
    entries = json.loads(index.read_text())["figures"]
    files = [e["file"] for e in entries]
    bad += [f"{f}: listed {files.count(f)} times" for f in sorted(set(files))
            if files.count(f) > 1]
    bad += [f"{p.name}: not in figures.json" for p in sorted(out_dir.glob("*.png"))
            if p.name not in files]
    for e in entries:
        if (out_dir / e["file"]).is_file():   # entries of other runs' figures are kept
            bad += [f"{e['file']}: {b}" for b in figure_problems(e)]
    return bad
