"""`Fallback(first, second)`: a host solver that solves with `first` and, where the result is
not `usable`, re-solves the same QP with `second` (e.g. OSQP, then Clarabel: the ADMM stalls
on some degenerate problems that the interior point solves in a few iterations). The
iterations of both count; the session records how many problems fell back."""

from __future__ import annotations

from dataclasses import dataclass

from jlmpc.solvers._solution import Solution, usable


class FallbackSession:
    def __init__(self, first, second, retry=None):
        self.first, self.second = first.session(), second.session()
        self.retry = retry
        self.fallbacks = 0

    @property
    def setups(self) -> int:
        return self.first.setups + self.second.setups

    def set_values(self, A, A_data) -> None:
        self.first.set_values(A, A_data)
        self.second.set_values(A, A_data)

    def solve(self, P, q, A, l, u, x0=None, y0=None, warm_start: bool = True) -> Solution:
        r = self.first.solve(P, q, A, l, u, x0, y0, warm_start)
        if usable(r.status) or (self.retry is not None and int(r.status) not in self.retry):
            return r
        self.fallbacks += 1
        r2 = self.second.solve(P, q, A, l, u, x0, y0, warm_start)
        return r2._replace(stats=r2.stats._replace(
            iterations=int(r.stats.iterations) + int(r2.stats.iterations)))


@dataclass(frozen=True)
class Fallback:
    """Two host solver objects, tried in order (module docstring). retry: the statuses of
    `first` that send the problem to `second` (default None: every status that is not
    usable; e.g. (NUMERICAL_ERROR, MAX_ITER) to trust the first solver's infeasibility
    verdicts)."""

    first: object
    second: object
    retry: tuple | None = None
    host = True

    def __post_init__(self):
        for name in ("first", "second"):
            if not getattr(getattr(self, name), "host", False):
                raise ValueError(f"Fallback: argument {name!r} must be a host solver (OSQP, "
                                 f"Clarabel), got {type(getattr(self, name)).__name__}")

    def session(self) -> FallbackSession:
        return FallbackSession(self.first, self.second,
                               None if self.retry is None else frozenset(map(int, self.retry)))
