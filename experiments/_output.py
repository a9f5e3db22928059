"""Writing an experiment's outputs: `results.json`, figures, and the comparison table.

The schema of `results.json` is documented in `docs/RESULTS.md`.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def to_jsonable(value: Any) -> Any:
    """Converts numpy/JAX scalars and arrays (nested in dicts/lists) to plain JSON values.

    Non-finite floats become None: JSON has no inf/nan, and a reader must not mistake them.
    """
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if hasattr(value, "__array__") and not isinstance(value, (str, bytes)):
        arr = np.asarray(value)
        if arr.ndim == 0:
            return to_jsonable(arr.item())
        return [to_jsonable(v) for v in arr.tolist()]
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return to_jsonable(float(value))
    return value


def write_json(path: Path, payload: dict) -> None:
    """Writes JSON atomically (temporary file then rename; mode 0644), so a crash never leaves
    half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(to_jsonable(payload), f, indent=2)
            f.write("\n")
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; results are for everyone to read
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def format_comparison(rows: list[dict]) -> str:
    """A fixed-width table of `quantity | ours | thesis | verdict | criterion | note` rows
    (`experiments/_compare.py`); a missing value prints as `-`."""
    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.6g}"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        return str(v)

    head = ("quantity", "ours", "thesis", "verdict", "criterion", "note")
    table = [head] + [tuple(fmt(r.get(k)) if k != "note" else r.get("note") or ""
                            for k in head) for r in rows]
    widths = [min(cap, max(len(row[i]) for row in table))
              for i, cap in enumerate((60, 40, 40, 16, 40))]

    def cell(text, w):
        return text if len(text) <= w else text[:w - 3] + "..."

    lines = []
    for k, row in enumerate(table):
        cells = [cell(row[i], widths[i]).ljust(widths[i]) for i in range(5)] + [row[5]]
        lines.append("  ".join(cells).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths) + "  ----")
    return "\n".join(lines)


FIGURES_JSON = "figures.json"

#: Where `save_figure` sends each figure's figures.json entry (out_dir, file, metadata):
#: None for `record_figure`; the figure worker's forked children set a function that keeps the
#: entries, which the worker then records in submission order (`experiments._figworker`).
figure_recorder = None


def integer_ticks(ax, which: str = "x") -> None:
    """Integer major ticks on the x and/or y axis of `ax` (`which` in "x", "y", "xy"): for
    iteration, lap and time-step axes."""
    from matplotlib.ticker import MaxNLocator

    for w in which:
        (ax.xaxis if w == "x" else ax.yaxis).set_major_locator(
            MaxNLocator(integer=True, min_n_ticks=1))


def log_scale(ax, which: str = "y") -> None:
    """A log scale on the x and/or y axis of `ax` whose tick labels are plain numbers (0.5, 1,
    10; minor ticks labelled on a range under about two decades), not 5x10^-1."""
    from matplotlib.ticker import LogFormatter

    class Plain(LogFormatter):
        def __call__(self, x, pos=None):
            return f"{x:g}" if super().__call__(x, pos) else ""

    for w in which:
        axis = ax.xaxis if w == "x" else ax.yaxis
        (ax.set_xscale if w == "x" else ax.set_yscale)("log")
        axis.set_major_formatter(Plain(labelOnlyBase=False))
        axis.set_minor_formatter(Plain(labelOnlyBase=False, minor_thresholds=(2, 0.5)))


def _axis_label(ax, which: str) -> str:
    """The x or y label of `ax`; for an inner axes of shared subplots, which has none of its
    own, that of the axes it shares the axis with (the label the reader sees)."""
    label = ax.get_xlabel() if which == "x" else ax.get_ylabel()
    if label:
        return label
    shared = ax.get_shared_x_axes() if which == "x" else ax.get_shared_y_axes()
    for other in shared.get_siblings(ax):
        other_label = other.get_xlabel() if which == "x" else other.get_ylabel()
        if other is not ax and other_label:
            return other_label
    return ""


def _ticks(ax, which: str) -> list[float]:
    """The major tick locations inside the axes' view limits."""
    ticks = ax.get_xticks() if which == "x" else ax.get_yticks()
    lo, hi = sorted(ax.get_xlim() if which == "x" else ax.get_ylim())
    span = 1e-9 * max(abs(lo), abs(hi), 1e-300)
    return [float(t) for t in ticks if lo - span <= t <= hi + span]


def figure_metadata(fig) -> dict:
    """What `figures.json` records of a (drawn) figure (schema: docs/RESULTS.md): `title` (a
    caption: the suptitle, else the axes' titles joined by " | "), `suptitle` and, per axes
    (colour bars included, flagged), `title`, `xlabel` and `ylabel` as matplotlib strings
    (mathtext between $...$), `xticks` and `yticks` (the major ticks shown), `legend` (the
    legend's entries) and `has_data`."""
    axes = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        legend = ax.get_legend()
        axes.append({"title": ax.get_title() or ax.get_title(loc="left")
                     or ax.get_title(loc="right"),
                     "xlabel": _axis_label(ax, "x"), "ylabel": _axis_label(ax, "y"),
                     "colorbar": ax.get_label() == "<colorbar>"
                     or getattr(ax, "_colorbar", None) is not None,
                     "xticks": _ticks(ax, "x"), "yticks": _ticks(ax, "y"),
                     "legend": [t.get_text() for t in legend.get_texts()] if legend else [],
                     "has_data": bool(ax.has_data())})
    sup = fig.get_suptitle()
    titles = [a["title"] for a in axes if a["title"] and not a["colorbar"]]
    return {"title": sup or " | ".join(dict.fromkeys(titles)), "suptitle": sup, "axes": axes}


def record_figure(out_dir: Path, file: str, meta: dict) -> Path:
    """Adds the entry of figure `file` (`figure_metadata`) to `<out_dir>/figures.json`,
    replacing an entry of the same file and keeping the others in saving order (written
    atomically, mode 0644)."""
    path = Path(out_dir) / FIGURES_JSON
    try:
        entries = json.loads(path.read_text())["figures"]
        entries = [e for e in entries if isinstance(e, dict) and "file" in e]
    except (OSError, ValueError, KeyError, TypeError):
        entries = []
    entry = {"file": file, **meta}
    files = [e["file"] for e in entries]
    if file in files:
        entries[files.index(file)] = entry
    else:
        entries.append(entry)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(to_jsonable({"figures": entries}), f, indent=2)
            f.write("\n")
        os.chmod(tmp, 0o644)  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def save_figure(fig, out_dir: Path, name: str, tight: bool = True) -> Path:
    """Saves a matplotlib figure as PNG into the output folder, records its titles and axis
    labels in `<out_dir>/figures.json` (see `figure_metadata`), and closes it. `tight`: crop
    to the drawn artists (one more draw of the figure); False for a figure whose margins are
    set (`fig.subplots_adjust`)."""
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.png"
    fig.savefig(path, dpi=120, **({"bbox_inches": "tight"} if tight else {}))
    meta = figure_metadata(fig)  # after drawing: the limits and ticks the PNG shows
    plt.close(fig)
    (figure_recorder or record_figure)(out_dir, path.name, meta)
    return path
