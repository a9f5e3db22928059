"""DAQP (a dual active-set solver, C, on the host) as a solver object: `DAQP(settings)`.

DAQP solves `min 1/2 z'Hz + f'z s.t. blower <= A z <= bupper` on dense matrices; rows with
`l = u` are equalities (sense 5: active and immutable). An LP (P = 0) is solved by DAQP's
proximal-point iterations (`eps_prox`). Its session is a persistent `daqp.Model`: set up once,
then only the changed data are sent (`update`), and every solve starts from the previous
working set (an active-set warm start), which is what makes a receding-horizon loop cheap when
the active set changes little between steps. It is the fastest solver we measured on the
project's small dense problems (docs/BENCHMARKS.md).

Duals follow OSQP's convention (`Pz + q + A'y = 0`: y > 0 where the upper bound is active).
`x0`/`y0` are ignored (DAQP warm-starts from its own working set).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import daqp
import numpy as np

from jlmpc.solvers._qp import INF
from jlmpc.solvers._solution import Solution, Stats, Status, usable
from jlmpc.solvers._validate import issparse

_INF = 1e30                     # DAQP's infinity (DAQP_INF)
DAQP_INF = _INF
_EQUALITY = 5                   # sense: ACTIVE | IMMUTABLE

_STATUS = {
    1: Status.SOLVED,
    2: Status.SOLVED,            # soft optimal: only with soft constraints (not used)
    4: Status.SOLVED_INACCURATE,
    -1: Status.PRIMAL_INFEASIBLE,
    -2: Status.NUMERICAL_ERROR,  # cycling
    -3: Status.DUAL_INFEASIBLE,  # unbounded
    -4: Status.MAX_ITER,
    -5: Status.INVALID_INPUT,    # non-convex (P not PSD)
    -6: Status.NUMERICAL_ERROR,  # overdetermined initial working set
    -7: Status.MAX_ITER,         # time limit
}


def daqp_status(flag: int) -> Status:
    """The jlmpc Status of a DAQP exit flag (for code that drives a daqp.Model itself)."""
    return _STATUS.get(int(flag), Status.NUMERICAL_ERROR)


@dataclass(frozen=True)
class DAQPSettings:
    """DAQP settings (its defaults, named as in DAQP); `eps_prox < 0` regularises a singular
    P automatically (LPs), `> 0` always."""

    primal_tol: float = 1e-6
    dual_tol: float = 1e-12
    zero_tol: float = 1e-11
    iter_limit: int = 10000
    eps_prox: float = -1e-6

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _dense(M) -> np.ndarray:
    return np.array(M.toarray() if issparse(M) else M, np.float64, order="C")


class DAQPSession:
    """A persistent DAQP model (`DAQP(...).session()`), set up on the first call and again when
    P, A (other objects) or the pattern of equality rows change; otherwise only q, l, u (and the
    values of A passed by `set_values`) are updated."""

    def __init__(self, settings: DAQPSettings | None = None):
        self.settings = settings or DAQPSettings()
        self._model = None
        self._P_in = self._A_in = None
        self._P = None
        self._eq = None
        self._pending = None
        self._last = (None, None, None)
        self.setups = 0

    def set_values(self, A, A_data) -> None:
        """New values A_data [nnz] for the CSC pattern of sparse A (the fixed-pattern path)."""
        self._pending = (A, np.asarray(A_data, np.float64))

    def _values(self, A, data) -> np.ndarray:
        if A.nnz == A.shape[0] * A.shape[1] and A.has_sorted_indices:   # a dense pattern
            return np.ascontiguousarray(data.reshape(A.shape[1], A.shape[0]).T)
        import scipy.sparse as sp

        return _dense(sp.csc_matrix((data, A.indices, A.indptr), shape=A.shape))

    def solve(self, P, q, A, l, u, x0=None, y0=None, warm_start: bool = True) -> Solution:
        q = np.array(q, np.float64)           # DAQP keeps writable buffers (a copy)
        l = np.asarray(l, np.float64)
        u = np.asarray(u, np.float64)
        eq = (l == u) & (np.abs(u) < INF)
        bl = np.clip(np.where(l <= -INF, -_INF, l), -_INF, _INF)
        bu = np.clip(np.where(u >= INF, _INF, u), -_INF, _INF)
        pending, self._pending = self._pending, None
        same = (self._model is not None and P is self._P_in and A is self._A_in
                and np.array_equal(eq, self._eq))
        if same:
            kw = {}
            if pending is not None and pending[0] is A:
                kw["A"] = self._values(A, pending[1])
            if not np.array_equal(q, self._last[0]):
                kw["f"] = q
            if not (np.array_equal(bl, self._last[1]) and np.array_equal(bu, self._last[2])):
                kw["blower"], kw["bupper"] = bl, bu
            if not warm_start:
                kw["sense"] = np.where(eq, _EQUALITY, 0).astype(np.intc)
            if kw:
                self._model.update(**kw)
        else:
            Ad = self._values(A, pending[1]) if (pending is not None and pending[0] is A) \
                else _dense(A)
            self._P = _dense(P)
            self._model = daqp.Model()       # (P = 0: DAQP regularises, eps_prox < 0)
            self._model.settings = self.settings.as_dict()
            flag, _ = self._model.setup(self._P, q, Ad, bu, bl,
                                        np.where(eq, _EQUALITY, 0).astype(np.intc))
            self.setups += 1
            if flag < 0:       # e.g. -6: overdetermined initial working set; no model to solve
                self._model = None
                return Solution(x=np.full(q.shape, np.nan), y=np.full(l.shape, np.nan),
                                obj=np.nan, status=int(daqp_status(flag)),
                                stats=Stats(0, np.nan, np.nan, np.nan))
            self._P_in, self._A_in, self._eq = P, A, eq
        self._last = (q, bl, bu)
        x, _, flag, info = self._model.solve()
        status = _STATUS.get(int(flag), Status.NUMERICAL_ERROR)
        if usable(status):
            x = np.asarray(x, np.float64)
            y = np.asarray(info["lam"], np.float64)
            obj = float(0.5 * x @ (self._P @ x) + q @ x)
        else:
            x, y, obj = np.full(q.shape, np.nan), np.full(l.shape, np.nan), np.nan
        return Solution(x=x, y=y, obj=obj, status=int(status),
                        stats=Stats(int(info["iterations"]), np.nan, np.nan, np.nan))


@dataclass(frozen=True)
class DAQP:
    """The DAQP solver object (a host solver); `settings` a `DAQPSettings`."""

    settings: DAQPSettings = field(default_factory=DAQPSettings)
    host = True

    def session(self) -> DAQPSession:
        return DAQPSession(self.settings)
