"""rollouts.monte_carlo's intervals against their definitions, by simulation."""

from __future__ import annotations

import numpy as np
import pytest

from rollouts.monte_carlo import bootstrap_interval, exceedance_bound, proportion, summary


def test_exceedance_bound_has_its_coverage():
    """P(1 - F(max of R)) <= p) = 0.95 for i.i.d. uniform samples, by simulation."""
    R, reps = 100, 20000
    p = exceedance_bound(R)
    assert p == pytest.approx(1 - 0.05 ** (1 / R))
    rng = np.random.default_rng(0)
    tail = 1.0 - rng.uniform(size=(reps, R)).max(axis=1)     # P(fresh > max) given the max
    cover = proportion(tail <= p)
    assert cover.low <= 0.95 <= cover.high
    with pytest.raises(ValueError, match="samples"):
        exceedance_bound(0)


def test_bootstrap_interval_of_the_max_and_the_mean():
    rng = np.random.default_rng(1)
    v = rng.normal(3.0, 1.0, 400)
    lo, hi = bootstrap_interval(v)
    assert lo < hi == pytest.approx(v.max())                  # a resample's max <= the max
    m = summary(v)
    lo, hi = bootstrap_interval(np.append(v, np.nan), np.mean)  # NaN ignored
    assert lo == pytest.approx(m.low, abs=0.02) and hi == pytest.approx(m.high, abs=0.02)
    with pytest.raises(ValueError, match="values"):
        bootstrap_interval([np.nan])
