"""argparse types for the experiments' options: a bad value is a one-line usage error (exit
code 2) before any work, naming the option, what was expected and what came."""

from __future__ import annotations

import argparse
import math


def _typed(kind, ok, expected: str):
    """An argparse type: kind(text), finite for floats, accepted by ok(v)."""
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
        if kind is float and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if not ok(v):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return v
    parse.__name__ = expected
    return parse


positive_int = _typed(int, lambda v: v >= 1, "a positive integer")
nonneg_int = _typed(int, lambda v: v >= 0, "an integer >= 0")
finite_float = _typed(float, lambda v: True, "a finite number")
positive_float = _typed(float, lambda v: v > 0, "a number > 0")
nonneg_float = _typed(float, lambda v: v >= 0, "a number >= 0")
probability = _typed(float, lambda v: 0.0 < v < 1.0, "a probability in (0, 1)")
