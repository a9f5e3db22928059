"""Monte Carlo statistics for batched closed loops."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Proportion(NamedTuple):
    """An estimated probability with its Wilson score confidence interval."""

    estimate: float
    low: float
    high: float
    count: int
    total: int


def proportion(events, confidence: float = 0.95) -> Proportion:
    """The fraction of True in `events` (e.g. eps: closed loops leaving a set) with a Wilson
    interval, which stays inside [0, 1] and behaves for counts near 0."""
    e = np.asarray(events, dtype=bool).ravel()
    n, k = e.size, int(e.sum())
    if n == 0:
        raise ValueError("proportion: argument 'events' is empty")
    from scipy import stats  # imported on use (0.3 s at start-up)

    z = stats.norm.ppf(0.5 + confidence / 2)
    p = k / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    low = 0.0 if k == 0 else max(0.0, centre - half)      # exact ends (no round-off)
    high = 1.0 if k == n else min(1.0, centre + half)
    return Proportion(p, float(low), float(high), k, n)


class Summary(NamedTuple):
    mean: float
    std: float
    low: float   # confidence interval of the mean (Student t)
    high: float
    min: float
    max: float
    count: int


def summary(values, confidence: float = 0.95) -> Summary:
    """Mean with a t-interval, std, min and max of finite `values`."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise ValueError("summary: argument 'values' has no finite entry")
    m = float(v.mean())
    s = float(v.std(ddof=1)) if v.size > 1 else 0.0
    from scipy import stats

    half = float(stats.t.ppf(0.5 + confidence / 2, max(1, v.size - 1)) * s / np.sqrt(v.size))
    return Summary(m, s, m - half, m + half, float(v.min()), float(v.max()), int(v.size))


def bootstrap_interval(values, statistic=np.max, confidence: float = 0.95, reps: int = 2000,
                       seed: int = 0) -> tuple[float, float]:
    """The percentile bootstrap interval of `statistic` over the finite `values` (resampled
    with replacement `reps` times). For the sample max (e.g. the worst-case realised cost
    (6.27)) the upper end is the sample max itself: the interval says how much lower a
    resample's worst case can come out, not how far the true worst case lies above."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise ValueError("bootstrap_interval: argument 'values' has no finite entry")
    rng = np.random.default_rng(seed)
    stats_ = statistic(v[rng.integers(0, v.size, (reps, v.size))], axis=1)
    a = (1 - confidence) / 2
    return float(np.quantile(stats_, a)), float(np.quantile(stats_, 1 - a))


def exceedance_bound(samples: int, confidence: float = 0.95) -> float:
    """p such that, with probability `confidence`, a fresh sample exceeds the max of
    `samples` i.i.d. ones with probability at most p: 1 - (1 - confidence)^(1/samples)
    (distribution-free; 0.3% for 1000 samples at 95%)."""
    if samples < 1:
        raise ValueError(f"exceedance_bound: argument 'samples' must be >= 1, got {samples}")
    return float(1.0 - (1.0 - confidence) ** (1.0 / samples))
