"""Clarabel backend (interior point): the reference solver, run at tight tolerances.

The canonical form `l <= A z <= u` is mapped to Clarabel's `A' z + s = b, s in K`: rows with
`l = u` go to the zero cone, finite upper bounds to `A z + s = u`, finite lower bounds to
`-A z + s = -l` (both nonnegative cones). Duals map back as `y = z_upper - z_lower`.
"""

from __future__ import annotations

from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp

from jlmpc.solvers._qp import INF, QPResult
from jlmpc.solvers._status import Status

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


class ClarabelSolver:
    """Same interface as OSQPSolver. Set up on the first call; when the next call passes the
    same P and A objects (unchanged arrays) and the same pattern of finite/equal bounds, only
    q and b are updated (`DefaultSolver.update`), skipping the conversion and set-up. Interior
    point methods have no warm start, so `warm_start` is ignored."""

    def __init__(self, settings: ClarabelSettings | None = None):
        self.settings = settings or ClarabelSettings()
        self._solver = None
        self._key = None
        self._P_in = self._A_in = None
        self.setups = 0

    def _partition(self, l, u):
        fin_l, fin_u = l > -INF, u < INF
        eq = fin_l & fin_u & (l == u)
        return eq, fin_u & ~eq, fin_l & ~eq

    def solve(self, P, q, A, l, u, warm_start: bool = True) -> QPResult:
        q = np.asarray(q, dtype=np.float64)
        l = np.asarray(l, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        eq, up, lo = self._partition(l, u)
        b = np.concatenate([u[eq], u[up], -l[lo]])
        key = (eq.tobytes(), up.tobytes(), lo.tobytes())
        if (self._solver is not None and P is self._P_in and A is self._A_in
                and key == self._key):
            self._solver.update(q=q, b=b)
        else:
            Pd = np.asarray(P, dtype=np.float64)
            Ad = np.asarray(A, dtype=np.float64)
            Ac = (sp.csc_matrix(np.vstack([Ad[eq], Ad[up], -Ad[lo]])) if Ad.shape[0]
                  else sp.csc_matrix((0, q.size)))
            cones = []
            if eq.sum():
                cones.append(clarabel.ZeroConeT(int(eq.sum())))
            if up.sum() + lo.sum():
                cones.append(clarabel.NonnegativeConeT(int(up.sum() + lo.sum())))
            Pu = sp.triu(sp.csc_matrix(Pd), format="csc")
            self._solver = clarabel.DefaultSolver(Pu, q, Ac, b, cones, self.settings.build())
            self._P_in, self._A_in, self._P_dense, self._key = P, A, Pd, key
            self.setups += 1
        sol = self._solver.solve()
        status = _STATUS.get(str(sol.status), Status.NUMERICAL_ERROR)
        if status in (Status.SOLVED, Status.SOLVED_INACCURATE):
            x = np.asarray(sol.x, dtype=np.float64)
            z = np.asarray(sol.z, dtype=np.float64)
            y = np.zeros(l.shape)
            ne, nu = int(eq.sum()), int(up.sum())
            y[eq] = z[:ne]
            y[up] += z[ne:ne + nu]
            y[lo] -= z[ne + nu:]
            obj = float(0.5 * x @ (self._P_dense @ x) + q @ x)
        else:
            x, y, obj = np.full(q.shape, np.nan), np.full(l.shape, np.nan), np.nan
        return QPResult(x=x, y=y, obj=obj, status=int(status), iterations=int(sol.iterations))
