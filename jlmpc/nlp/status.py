"""Outcome of an SQP solve: `NLPStatus`, in the same `Result` family as the QP `Status` (int
codes with messages)."""

from __future__ import annotations

from jlmpc.solvers import Result


class NLPStatus(Result):
    """Status of `solve_ocp` / `solve_ocp_batch`; an int array of these for a batch.

    Only `CONVERGED` certifies a KKT point (step below `tol_step`, constraint violation below
    `tol_feas`). `INFEASIBLE` means the SQP converged to a stationary point of the constraint
    violation that is not feasible (locally infeasible: for a nonconvex problem this is not a
    proof that no feasible point exists). A candidate that is not CONVERGED must not be used.
    """

    CONVERGED = 0
    MAX_ITER = 1
    INFEASIBLE = 2
    QP_FAILED = 3
    LINE_SEARCH_FAILED = 4
    NOT_RUN = 5


NLPStatus.describe({
    NLPStatus.CONVERGED: "a KKT point: step below tol_step and violation below tol_feas",
    NLPStatus.MAX_ITER: "the SQP iteration limit was reached",
    NLPStatus.INFEASIBLE: "converged to an infeasible stationary point of the violation "
                          "(locally infeasible; not a proof for a nonconvex problem)",
    NLPStatus.QP_FAILED: "a QP subproblem (and its elastic relaxation) was not usable",
    NLPStatus.LINE_SEARCH_FAILED: "the merit line search found no acceptable step",
    NLPStatus.NOT_RUN: "not run",
})


def is_converged(status):
    """True where `status` (int or array) is `NLPStatus.CONVERGED`: the acceptance rule for
    SQP results (the NLP counterpart of `jlmpc.solvers.usable`)."""
    return status == int(NLPStatus.CONVERGED)
