"""Comparison rows with verdicts: ours beside the thesis', the criterion used, and a verdict.

Every row of an experiment's `comparison` is built by `row(quantity, ours, thesis, check,
note)`. `check` is a criterion (below) that turns (ours, thesis) into one of the verdicts

    "match"            equal (numbers to 1e-9 relative, the printed precision), or a stated
                       bound / property holds
    "within tolerance" not equal, but inside the stated tolerance or interval
    "differs"          outside it; the row's note says why
    None               nothing to compare (no thesis value, or an informational row)

Missing values are `None` in results.json and `-` in the printed table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

MATCH, WITHIN, DIFFERS = "match", "within tolerance", "differs"
VERDICTS = (MATCH, WITHIN, DIFFERS)
_EXACT_RTOL = 1e-9


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _seq(v):
    return list(v) if isinstance(v, (list, tuple)) else None


def _close(a, b, rtol, atol) -> bool:
    return abs(a - b) <= atol + rtol * abs(b)


@dataclass(frozen=True)
class Equal:
    """ours == thesis: exact for bools, ints, strings; numbers to 1e-9 relative; lists
    element-wise."""

    def text(self, thesis) -> str:
        return "equal"

    def verdict(self, ours, thesis) -> str:
        a, b = _seq(ours), _seq(thesis)
        if a is not None and b is not None:
            if len(a) != len(b):
                return DIFFERS
            return MATCH if all(self.verdict(x, y) == MATCH for x, y in zip(a, b)) else DIFFERS
        if _is_num(ours) and _is_num(thesis):
            return MATCH if _close(ours, thesis, _EXACT_RTOL, 0.0) else DIFFERS
        return MATCH if ours == thesis else DIFFERS


@dataclass(frozen=True)
class Close:
    """|ours - thesis| <= atol + rtol |thesis| (element-wise for lists): "within tolerance"
    (or "match" when equal to 1e-9 relative)."""

    rtol: float = 0.0
    atol: float = 0.0

    def text(self, thesis) -> str:
        parts = [f"rtol {self.rtol:g}" if self.rtol else "", f"atol {self.atol:g}"
                 if self.atol else ""]
        return "|ours - thesis| <= " + (" + ".join(p for p in parts if p) or "0")

    def verdict(self, ours, thesis) -> str:
        a, b = _seq(ours), _seq(thesis)
        if a is None or b is None:
            a, b = [ours], [thesis]
        if len(a) != len(b) or not all(_is_num(x) and _is_num(y) for x, y in zip(a, b)):
            return DIFFERS
        if all(_close(x, y, _EXACT_RTOL, 0.0) for x, y in zip(a, b)):
            return MATCH
        ok = all(_close(x, y, self.rtol, self.atol) for x, y in zip(a, b))
        return WITHIN if ok else DIFFERS


@dataclass(frozen=True)
class AtMost:
    """The thesis states a bound (a tolerance reached, a time budget): ours <= bound."""

    bound: float | None = None  # default: the thesis value

    def text(self, thesis) -> str:
        return f"ours <= {self.bound if self.bound is not None else thesis:g}"

    def verdict(self, ours, thesis) -> str:
        b = self.bound if self.bound is not None else thesis
        return MATCH if _is_num(ours) and ours <= b else DIFFERS


@dataclass(frozen=True)
class AtLeast:
    """ours >= bound (default: the thesis value)."""

    bound: float | None = None

    def text(self, thesis) -> str:
        return f"ours >= {self.bound if self.bound is not None else thesis:g}"

    def verdict(self, ours, thesis) -> str:
        b = self.bound if self.bound is not None else thesis
        return MATCH if _is_num(ours) and ours >= b else DIFFERS


@dataclass(frozen=True)
class InInterval:
    """The thesis value lies in an interval of ours (e.g. our 95% confidence interval):
    "within tolerance" inside, "match" if also equal to our estimate."""

    low: float
    high: float
    name: str = "our 95% CI"

    def text(self, thesis) -> str:
        return f"thesis in {self.name} [{self.low:.4g}, {self.high:.4g}]"

    def verdict(self, ours, thesis) -> str:
        if not _is_num(thesis):
            return DIFFERS
        if _is_num(ours) and _close(ours, thesis, _EXACT_RTOL, 0.0):
            return MATCH
        return WITHIN if self.low <= thesis <= self.high else DIFFERS


@dataclass(frozen=True)
class Holds:
    """A property checked by the experiment itself (the thesis states it in words):
    "match" if `ok`, else "differs"; `criterion` says what was checked."""

    ok: bool
    criterion: str

    def text(self, thesis) -> str:
        return self.criterion

    def verdict(self, ours, thesis) -> str:
        return MATCH if bool(self.ok) else DIFFERS


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and not math.isfinite(v)) or v == "-"


def row(quantity: str, ours: Any, thesis: Any = None, check=None, note: str = "") -> dict:
    """One comparison row {quantity, ours, thesis, criterion, verdict, note}. Without a thesis
    value or a check the row is informational (criterion and verdict None)."""
    ours = None if _missing(ours) else ours
    thesis = None if _missing(thesis) else thesis
    if check is None or (thesis is None and not isinstance(check, Holds)) or ours is None:
        return {"quantity": quantity, "ours": ours, "thesis": thesis, "criterion": None,
                "verdict": None, "note": note}
    return {"quantity": quantity, "ours": ours, "thesis": thesis,
            "criterion": check.text(thesis), "verdict": check.verdict(ours, thesis),
            "note": note}


def tally(rows: list[dict]) -> dict:
    """Counts of each verdict (and of informational rows) in a comparison."""
    out = {v: 0 for v in VERDICTS}
    out["informational"] = 0
    for r in rows:
        out[r.get("verdict") or "informational"] += 1
    return out


def check_rows(rows: list[dict]) -> None:
    """Every row has the keys of `row`, a known verdict, and a note where it differs."""
    for r in rows:
        missing = {"quantity", "ours", "thesis", "criterion", "verdict", "note"} - set(r)
        if missing:
            raise ValueError(f"comparison row {r.get('quantity')!r} lacks {sorted(missing)}")
        if r["verdict"] not in (*VERDICTS, None):
            raise ValueError(f"comparison row {r['quantity']!r}: unknown verdict "
                             f"{r['verdict']!r}")
        if r["verdict"] == DIFFERS and not r["note"]:
            raise ValueError(f"comparison row {r['quantity']!r} differs from the thesis "
                             "without a note saying why")
