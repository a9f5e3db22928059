"""Clarabel (interior point, Rust, on the host) as a solver object: the reference solver, run
at tight tolerances.

The canonical form `l <= A z <= u` is mapped to Clarabel's `A' z + s = b, s in K`: rows with
`l = u` go to the zero cone, finite upper bounds to `A z + s = u`, finite lower bounds to
`-A z + s = -l` (both nonnegative cones). Duals map back as `y = z_upper - z_lower`.
Matrices may be dense arrays or SciPy sparse matrices (explicit zeros are dropped, so both
give Clarabel the same data).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import clarabel
import numpy as np

from jlmpc.solvers._qp import INF
from jlmpc.solvers._solution import Solution, Stats, Status, usable
from jlmpc.solvers._validate import issparse

if TYPE_CHECKING:
    import scipy.sparse as sp

_STATUS = {
    "Solved": Status.SOLVED,
    "AlmostSolved": Status.SOLVED_INACCURATE,
    "PrimalInfeasible": Status.PRIMAL_INFEASIBLE,
    "AlmostPrimalInfeasible": Status.PRIMAL_INFEASIBLE,
    "DualInfeasible": Status.DUAL_INFEASIBLE,
    "AlmostDualInfeasible": Status.DUAL_INFEASIBLE,
    "MaxIterations": Status.MAX_ITER,
    "MaxTime": Status.MAX_ITER,
}


@dataclass(frozen=True)
class ClarabelSettings:
    """Clarabel settings; the defaults are the tight ones used as the reference."""

    tol_gap_abs: float = 1e-10
    tol_gap_rel: float = 1e-10
    tol_feas: float = 1e-10
    tol_ktratio: float = 1e-8
    max_iter: int = 200

    def build(self) -> clarabel.DefaultSettings:
        s = clarabel.DefaultSettings()
        s.verbose = False
        for k, v in self.__dict__.items():
            setattr(s, k, v)
        return s


def _partition(l, u):
    fin_l, fin_u = l > -INF, u < INF
    eq = fin_l & fin_u & (l == u)
    return eq, fin_u & ~eq, fin_l & ~eq


def dense_csc(M) -> sp.csc_matrix:
    """Dense M [r, c] as CSC with its explicit zeros dropped, built directly from the nonzero
    pattern (a few us; SciPy's generic dense conversion goes through COO and its checks, ~0.3
    ms per matrix, which the SQP pays for each subproblem: docs/NLP.md)."""
    import scipy.sparse as sp

    M = np.asarray(M, dtype=np.float64)
    cols, rows = np.nonzero(M.T)                 # column-major: CSC order
    indptr = np.zeros(M.shape[1] + 1, np.int64)
    np.cumsum(np.bincount(cols, minlength=M.shape[1]), out=indptr[1:])
    return sp.csc_matrix((M[rows, cols], rows, indptr), shape=M.shape)


def _stack_rows(A, eq, up, lo, nz):
    """[A_eq; A_up; -A_lo] as CSC (A dense or sparse)."""
    import scipy.sparse as sp

    if A.shape[0] == 0:
        return sp.csc_matrix((0, nz))
    if issparse(A):
        A = sp.csr_matrix(A, dtype=np.float64)
        A.eliminate_zeros()
        return sp.vstack([A[eq], A[up], -A[lo]], format="csc")
    return dense_csc(np.concatenate([A[eq], A[up], -A[lo]]))


def _dense_or_symmetric(P):
    if issparse(P):
        import scipy.sparse as sp

        Pu = sp.triu(P, format="csr")
        return Pu + sp.triu(Pu, 1, format="csr").T
    return np.asarray(P, dtype=np.float64)


class ClarabelSession:
    """A Clarabel instance (`Clarabel(...).session()`). Set up on the first call; when the next
    call passes the same P and A objects and the same pattern of finite/equal bounds, only q
    and b are updated (`DefaultSolver.update`), skipping the conversion and set-up. Interior
    point methods have no warm start: `x0`, `y0` and `warm_start` are ignored."""

    def __init__(self, settings: ClarabelSettings | None = None):
        self.settings = settings or ClarabelSettings()
        self._solver = None
        self._key = None
        self._P_in = self._A_in = None
        self._pending = None
        self._current = None     # (pattern object, the matrix with its latest values)
        self.setups = 0

    def set_values(self, A, A_data) -> None:
        """New values A_data [nnz] for the pattern of sparse A: the next solve sets up anew."""
        self._pending = (A, np.asarray(A_data, dtype=np.float64))

    def solve(self, P, q, A, l, u, x0=None, y0=None, warm_start: bool = True) -> Solution:
        q = np.asarray(q, dtype=np.float64)
        l = np.asarray(l, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        eq, up, lo = _partition(l, u)
        b = np.concatenate([u[eq], u[up], -l[lo]])
        key = (eq.tobytes(), up.tobytes(), lo.tobytes())
        pending, self._pending = self._pending, None
        if pending is not None and pending[0] is A:
            import scipy.sparse as sp

            self._current = (A, sp.csc_matrix((pending[1], A.indices, A.indptr),
                                              shape=A.shape))
        if self._current is not None and self._current[0] is A:
            A = self._current[1]       # the pattern's latest values
        if (self._solver is not None and P is self._P_in and A is self._A_in
                and key == self._key):
            self._solver.update(q=q, b=b)
        else:
            Pd = _dense_or_symmetric(P)
            Ac = _stack_rows(A if issparse(A) else np.asarray(A, dtype=np.float64),
                             eq, up, lo, q.size)
            cones = []
            if eq.sum():
                cones.append(clarabel.ZeroConeT(int(eq.sum())))
            if up.sum() + lo.sum():
                cones.append(clarabel.NonnegativeConeT(int(up.sum() + lo.sum())))
            if issparse(Pd):
                import scipy.sparse as sp

                Pu = sp.triu(Pd, format="csc")
                Pu.eliminate_zeros()
            else:
                Pu = dense_csc(np.triu(Pd))
            self._solver = clarabel.DefaultSolver(Pu, q, Ac, b, cones, self.settings.build())
            self._P_in, self._A_in, self._P_obj, self._key = P, A, Pd, key
            self.setups += 1
        sol = self._solver.solve()
        status = _STATUS.get(str(sol.status), Status.NUMERICAL_ERROR)
        if usable(status):
            x = np.asarray(sol.x, dtype=np.float64)
            z = np.asarray(sol.z, dtype=np.float64)
            y = np.zeros(l.shape)
            ne, nu = int(eq.sum()), int(up.sum())
            y[eq] = z[:ne]
            y[up] += z[ne:ne + nu]
            y[lo] -= z[ne + nu:]
            obj = float(0.5 * x @ (self._P_obj @ x) + q @ x)
        else:
            x, y, obj = np.full(q.shape, np.nan), np.full(l.shape, np.nan), np.nan
        stats = Stats(int(sol.iterations), float(sol.r_prim), float(sol.r_dual),
                      float(abs(sol.obj_val - sol.obj_val_dual)))
        return Solution(x=x, y=y, obj=obj, status=int(status), stats=stats)


@dataclass(frozen=True)
class Clarabel:
    """The Clarabel solver object (a host solver); `settings` a `ClarabelSettings`."""

    settings: ClarabelSettings = field(default_factory=ClarabelSettings)
    host = True

    def session(self) -> ClarabelSession:
        return ClarabelSession(self.settings)
