"""OSQP (the C library, on the host) as a solver object: `OSQP(settings)`, whose session is a
persistent OSQP instance set up once per problem structure and then only updated with new
numbers (q, l, u, and the values of P and A when their sparsity pattern is unchanged),
warm-started from the previous solution.

Matrices may be dense arrays or SciPy CSC matrices. The fixed-pattern path (a receding
horizon whose matrices change values but not structure, e.g. the racing QP) passes CSC
matrices with the same pattern each time: only `Px`/`Ax` are updated. Passing the very same
P and A objects again skips even the comparison.
"""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from jlmpc.solvers._qp import INF
from jlmpc.solvers._solution import Solution, Stats, Status, usable
from jlmpc.solvers._validate import issparse

if TYPE_CHECKING:
    import scipy.sparse as sp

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


@functools.cache
def _osqp():
    """The `osqp` module, imported on first use (it pulls in jinja2: 0.15 s at start-up)."""
    return importlib.import_module("osqp")


@functools.cache
def _osqp_inf() -> float:
    return float(_osqp().constant("OSQP_INFTY"))


def _clip_bounds(v: np.ndarray) -> np.ndarray:
    """Bounds beyond +-INF become OSQP's own infinity (it treats anything smaller as finite)."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(np.abs(v) >= INF, np.copysign(_osqp_inf(), v), v)  # NaN stays NaN


def _upper_csc(P) -> sp.csc_matrix:
    import scipy.sparse as sp

    if issparse(P):
        return sp.triu(P, format="csc").astype(np.float64)
    return sp.triu(sp.csc_matrix(np.asarray(P, dtype=np.float64)), format="csc")


def _csc(A) -> sp.csc_matrix:
    import scipy.sparse as sp

    if issparse(A):
        return sp.csc_matrix(A, dtype=np.float64)
    return sp.csc_matrix(np.asarray(A, dtype=np.float64))


def _pattern(M: sp.csc_matrix) -> tuple:
    return (M.shape, M.indptr.tobytes(), M.indices.tobytes())


def _symmetric(P):
    """P as used for the objective: dense [nz, nz] (the objective computed here), or the
    sparse P itself (then OSQP's own objective value is used)."""
    return P if issparse(P) else np.asarray(P, dtype=np.float64)


class OSQPSession:
    """A stateful OSQP instance for one problem structure (`OSQP(...).session()`).

    `solve(P, q, A, l, u, x0, y0)` sets OSQP up on the first call and whenever the sparsity
    pattern of P or A changes; otherwise it only updates the changed numbers and warm-starts
    from the last solution, or from (x0, y0) when given. This is what makes a receding-horizon
    loop cheap: at each time step only the initial-state bounds change."""

    def __init__(self, settings: OSQPSettings | None = None):
        self.settings = settings or OSQPSettings()
        self._solver = None
        self._key = None
        self._P = self._A = None
        self._P_in = self._A_in = self._P_obj = None
        self._pending = None
        self.setups = 0

    def set_values(self, A, A_data) -> None:
        """The fixed-pattern path: sparse A (CSC) keeps its pattern and takes the values A_data
        [nnz]; they reach OSQP at the next solve (one `update(Ax=...)` with q, l, u)."""
        self._pending = (A, np.asarray(A_data, dtype=np.float64))

    def _setup(self, P, q, A, l, u):
        self._solver = _osqp().OSQP()
        self._solver.setup(P, q, A, l, u, **self.settings.as_dict())
        self._key = (_pattern(P), _pattern(A))
        self._P, self._A = P, A
        self.setups += 1

    def solve(self, P, q, A, l, u, x0=None, y0=None, warm_start: bool = True) -> Solution:
        """One solve (class docstring). Where OSQP refuses the data (its own validation, a
        failed KKT factorisation: `OSQPException`) the status is NUMERICAL_ERROR, never an
        exception (under jit this runs inside a callback), and the next call sets up anew.
        The front door validates the data first (`_validate`), so this is a safety net."""
        try:
            return self._solve(P, q, A, l, u, x0, y0, warm_start)
        except _osqp().OSQPException:
            self._solver = None
            self._P_in = self._A_in = self._P_obj = None
            nz, nc = np.shape(q)[0], np.shape(l)[0]
            return Solution(np.full(nz, np.nan), np.full(nc, np.nan), np.nan,
                            int(Status.NUMERICAL_ERROR), Stats(0, np.nan, np.nan, np.nan))

    def _solve(self, P, q, A, l, u, x0, y0, warm_start) -> Solution:
        q = np.asarray(q, dtype=np.float64)
        l, u = _clip_bounds(l), _clip_bounds(u)
        pending, self._pending = self._pending, None
        if pending is not None and pending[0] is A and self._solver is not None \
                and P is self._P_in and A is self._A_in:
            # Fixed pattern: the same matrices with new values of A (`set_values`).
            self._solver.update(Ax=pending[1], q=q, l=l, u=u)
            self._A.data = pending[1]
        elif self._solver is not None and P is self._P_in and A is self._A_in:
            # Fast path: the same P and A objects as last time, so only q, l, u change.
            self._solver.update(q=q, l=l, u=u)
        else:
            A_in = A
            if pending is not None and pending[0] is A:
                import scipy.sparse as sp

                A = sp.csc_matrix((pending[1], A.indices, A.indptr), shape=A.shape)
            Pu = self._P if (self._solver is not None and P is self._P_in) else _upper_csc(P)
            Ac = _csc(A)
            if self._solver is None or self._key != (_pattern(Pu), _pattern(Ac)):
                self._setup(Pu, q, Ac, l, u)
            else:
                kwargs = {"q": q, "l": l, "u": u}
                if Pu is not self._P and not np.array_equal(Pu.data, self._P.data):
                    kwargs["Px"] = Pu.data
                if not np.array_equal(Ac.data, self._A.data):
                    kwargs["Ax"] = Ac.data
                self._solver.update(**kwargs)
                self._P, self._A = Pu, Ac
            if P is not self._P_in or self._P_obj is None:
                self._P_obj = _symmetric(P)
            self._P_in, self._A_in = P, A_in
        if x0 is not None and y0 is not None:
            self._solver.warm_start(x=np.asarray(x0, np.float64), y=np.asarray(y0, np.float64))
        elif x0 is not None or y0 is not None:
            self._solver.warm_start(**{k: np.asarray(v, np.float64)
                                       for k, v in (("x", x0), ("y", y0)) if v is not None})
        elif not warm_start:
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
        if not usable(status):
            x = np.full(q.shape, np.nan)
            y = np.full(l.shape, np.nan)
            obj = np.nan
        elif issparse(self._P_obj):       # OSQP's own objective (the same formula)
            obj = float(res.info.obj_val)
        else:
            obj = float(0.5 * x @ (self._P_obj @ x) + q @ x)
        stats = Stats(iters, float(res.info.prim_res), float(res.info.dual_res),
                      float(getattr(res.info, "duality_gap", np.nan)))
        return Solution(x=x, y=y, obj=obj, status=int(status), stats=stats)


@dataclass(frozen=True)
class OSQP:
    """The OSQP solver object (a host solver: runs on the CPU, reached by callback under
    `jit`); `settings` an `OSQPSettings`."""

    settings: OSQPSettings = field(default_factory=OSQPSettings)
    host = True

    def session(self) -> OSQPSession:
        return OSQPSession(self.settings)
