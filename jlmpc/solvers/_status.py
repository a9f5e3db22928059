"""Solver statuses shared by every backend."""

from __future__ import annotations

import enum


class Status(enum.IntEnum):
    """Outcome of a QP/LP solve; an int32 array of these under `vmap`.

    Only `SOLVED` certifies a solution at the requested tolerance. Policies must check it
    (`is_solved`) before using `x`.
    """

    SOLVED = 0
    SOLVED_INACCURATE = 1
    PRIMAL_INFEASIBLE = 2
    DUAL_INFEASIBLE = 3
    MAX_ITER = 4
    NUMERICAL_ERROR = 5
    NOT_RUN = 6

    @property
    def ok(self) -> bool:
        return self is Status.SOLVED


def is_solved(status):
    """True where `status` (int or array) is `Status.SOLVED`."""
    return status == int(Status.SOLVED)
