"""OSQP backend: a persistent solver that is set up once per problem structure and then only
updated with new numbers (q, l, u, and the values of P and A when their sparsity is unchanged),
warm-started from the previous solution."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from jlmpc.solvers._qp import INF, QPResult
from jlmpc.solvers._status import Status

_STATUS = {
    1: Status.SOLVED,
    2: Status.SOLVED_INACCURATE,
    3: Status.PRIMAL_INFEASIBLE,
    4: Status.PRIMAL_INFEASIBLE,
    5: Status.DUAL_INFEASIBLE,
    6: Status.DUAL_INFEASIBLE,
    7: Status.MAX_ITER,
    8: Status.MAX_ITER,
    9: Status.NUMERICAL_ERROR,
}


@dataclass(frozen=True)
class OSQPSettings:
    """OSQP settings.

    Accuracy comes from polishing: ADMM runs to a loose tolerance (1e-3, tens to hundreds of
    iterations) to identify the active set, then OSQP solves the reduced KKT system on it,
    which is exact up to round-off. Where polishing fails (a degenerate active set), the
    solver re-solves warm-started at `refine_eps`; if that does not converge either, the
    status is SOLVED_INACCURATE or MAX_ITER, never SOLVED. `refine_eps=None` disables the
    fallback (then an unpolished solution is SOLVED at the ADMM tolerance).
    """

    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    eps_prim_inf: float = 1e-6
    eps_dual_inf: float = 1e-6
    max_iter: int = 20000
    polishing: bool = True
    polish_refine_iter: int = 10
    adaptive_rho: bool = True
    warm_starting: bool = True
    time_limit: float | None = None  # seconds; None = no limit
    refine_eps: float | None = 1e-8

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if v is not None and k != "refine_eps"}
        return {**d, "verbose": False}


_OSQP_INF = float(osqp.constant("OSQP_INFTY"))


def _clip_bounds(v: np.ndarray) -> np.ndarray:
    """Bounds beyond +-INF become OSQP's own infinity (it treats anything smaller as finite)."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(np.abs(v) >= INF, np.sign(v) * _OSQP_INF, v)


def _upper_csc(P) -> sp.csc_matrix:
    return sp.triu(sp.csc_matrix(np.asarray(P, dtype=np.float64)), format="csc")


def _pattern(M: sp.csc_matrix) -> tuple:
    return (M.shape, M.indptr.tobytes(), M.indices.tobytes())


class OSQPSolver:
    """A stateful OSQP instance for one problem structure.

    `solve(P, q, A, l, u)` sets OSQP up on the first call and whenever the sparsity pattern of
    P or A changes; otherwise it only updates the changed numbers and warm-starts from the last
    solution. This is what makes a receding-horizon loop cheap: at each time step only the
    initial-state bounds change.
    """

    def __init__(self, settings: OSQPSettings | None = None):
        self.settings = settings or OSQPSettings()
        self._solver = None
        self._key = None
        self._P = self._A = None
        self._P_in = self._A_in = self._P_dense = None
        self.setups = 0

    def _setup(self, P, q, A, l, u):
        self._solver = osqp.OSQP()
        self._solver.setup(P, q, A, l, u, **self.settings.as_dict())
        self._key = (_pattern(P), _pattern(A))
        self._P, self._A = P, A
        self.setups += 1

    def solve(self, P, q, A, l, u, warm_start: bool = True) -> QPResult:
        q = np.asarray(q, dtype=np.float64)
        l, u = _clip_bounds(l), _clip_bounds(u)
        if self._solver is not None and P is self._P_in and A is self._A_in:
            # Fast path: the same P and A objects as last time, so only q, l, u change.
            self._solver.update(q=q, l=l, u=u)
        else:
            Pu = _upper_csc(P)
            Ac = sp.csc_matrix(np.asarray(A, dtype=np.float64))
            if self._solver is None or self._key != (_pattern(Pu), _pattern(Ac)):
                self._setup(Pu, q, Ac, l, u)
            else:
                kwargs = {"q": q, "l": l, "u": u}
                if not np.array_equal(Pu.data, self._P.data):
                    kwargs["Px"] = Pu.data
                if not np.array_equal(Ac.data, self._A.data):
                    kwargs["Ax"] = Ac.data
                self._solver.update(**kwargs)
                self._P, self._A = Pu, Ac
            self._P_in, self._A_in = P, A
            self._P_dense = np.asarray(P, dtype=np.float64)
        if not warm_start:
            self._solver.warm_start(x=np.zeros(q.shape), y=np.zeros(l.shape))
        res = self._solver.solve(raise_error=False)
        iters = int(res.info.iter)
        polish_failed = (self.settings.polishing and int(res.info.status_val) == 1
                         and int(res.info.status_polish) != 1)
        if polish_failed and self.settings.refine_eps is not None:
            eps = self.settings.refine_eps
            self._solver.update_settings(eps_abs=eps, eps_rel=eps)
            res = self._solver.solve(raise_error=False)
            iters += int(res.info.iter)
            self._solver.update_settings(eps_abs=self.settings.eps_abs,
                                         eps_rel=self.settings.eps_rel)
        status = _STATUS.get(int(res.info.status_val), Status.NUMERICAL_ERROR)
        x = np.asarray(res.x, dtype=np.float64)
        y = np.asarray(res.y, dtype=np.float64)
        if status not in (Status.SOLVED, Status.SOLVED_INACCURATE):
            x = np.full(q.shape, np.nan)
            y = np.full(l.shape, np.nan)
            obj = np.nan
        else:
            obj = float(0.5 * x @ (self._P_dense @ x) + q @ x)
        return QPResult(x=x, y=y, obj=obj, status=int(status), iterations=iters)
