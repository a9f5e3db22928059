"""What every solve returns: a `Solution` with an enumerated `Status`, its message and stats,
and the one rule (`usable`) by which every caller decides whether to use it.

The usable rule, chosen once for the whole project: a solution is usable when its status is
SOLVED or SOLVED_INACCURATE. Those are exactly the statuses for which every solver returns
numbers (x, y, obj are NaN otherwise), so "usable" and "finite" coincide; SOLVED_INACCURATE
means the solver's tolerances were met only to its reduced (about 10x looser) level. Callers
that need more (a certificate at full tolerance) compare with `Status.SOLVED` explicitly and
say so.
"""

from __future__ import annotations

import enum
from typing import NamedTuple

import numpy as np
from jaxtyping import ArrayLike

from jlmpc.shapes import Arr, Float, Int

_MESSAGES: dict[tuple[type, int], str] = {}


class Result(enum.IntEnum):
    """Base of the project's enumerated outcomes (`Status` of a QP/LP solve, `NLPStatus` of an
    SQP solve): int codes (int32 arrays under `vmap`), each with a human-readable message."""

    @property
    def message(self) -> str:
        return _MESSAGES.get((type(self), int(self)), self.name)

    @classmethod
    def describe(cls, messages: dict) -> None:
        """Registers the members' messages (called once, next to the enum)."""
        _MESSAGES.update({(cls, int(k)): v for k, v in messages.items()})


class Status(Result):
    """Outcome of a QP/LP solve (every solver maps its own codes onto these)."""

    SOLVED = 0
    SOLVED_INACCURATE = 1
    PRIMAL_INFEASIBLE = 2
    DUAL_INFEASIBLE = 3
    MAX_ITER = 4
    NUMERICAL_ERROR = 5
    NOT_RUN = 6
    INVALID_INPUT = 7


Status.describe({
    Status.SOLVED: "solved to the requested tolerance",
    Status.SOLVED_INACCURATE: "stopped within the reduced (about 10x looser) tolerance",
    Status.PRIMAL_INFEASIBLE: "the constraints are infeasible (a certificate was found)",
    Status.DUAL_INFEASIBLE: "the objective is unbounded below (a certificate was found)",
    Status.MAX_ITER: "the iteration limit was reached without a solution",
    Status.NUMERICAL_ERROR: "a numerical failure (non-finite iterates, a failed factorisation, "
                            "data the solver refused, or data that changed rows fixed at "
                            "set-up)",
    Status.NOT_RUN: "not solved (e.g. a closed-loop step after arrival)",
    Status.INVALID_INPUT: "not solved: invalid input (NaN, +-inf in P, q or A, l > u, "
                          "l = +inf or u = -inf, or P not symmetric positive semidefinite)",
})


class Stats(NamedTuple):
    """Per solve: iterations, and the final primal residual, dual residual and duality gap as
    the solver measures them (NaN where a solver does not measure one; see its docstring)."""

    iterations: Int[ArrayLike, "*batch"]
    prim_res: Float[ArrayLike, "*batch"]
    dual_res: Float[ArrayLike, "*batch"]
    gap: Float[ArrayLike, "*batch"]


class Solution(NamedTuple):
    """Result of a QP solve: primal x [nz], dual y [nc] (OSQP sign convention: y > 0 where the
    upper bound is active, y < 0 where the lower one is), objective obj, `status` (a `Status`
    code) and `stats`. x, y, obj are NaN unless `usable(status)`. Under `vmap` or a batched
    solve every field gains a leading batch axis."""

    x: Float[Arr, "*batch nz"]
    y: Float[Arr, "*batch nc"]
    obj: Float[ArrayLike, "*batch"]
    status: Int[ArrayLike, "*batch"]
    stats: Stats

    @property
    def iterations(self):
        return self.stats.iterations

    @property
    def message(self) -> str:
        """The status message of an unbatched solve."""
        return Status(int(self.status)).message


def usable(status):
    """True where `status` (an int, a `Status`, or an int array) is SOLVED or SOLVED_INACCURATE:
    the project's one acceptance rule (module docstring). Works on NumPy and JAX values."""
    if isinstance(status, (int, np.integer)):
        return int(status) in (int(Status.SOLVED), int(Status.SOLVED_INACCURATE))
    return (status == int(Status.SOLVED)) | (status == int(Status.SOLVED_INACCURATE))
