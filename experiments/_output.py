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


def save_figure(fig, out_dir: Path, name: str) -> Path:
    """Saves a matplotlib figure as PNG into the output folder and closes it."""
    import matplotlib.pyplot as plt

    path = out_dir / f"{name}.png"
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
