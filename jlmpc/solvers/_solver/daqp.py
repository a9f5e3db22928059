"""DAQP (a dual active-set solver, C, on the host) as a solver object: `DAQP(settings)`.

DAQP solves `min 1/2 z'Hz + f'z s.t. blower <= A z <= bupper` on dense matrices; rows with
`l = u` are equalities (sense 5: active and immutable). An LP (P = 0) is solved by DAQP's
proximal-point iterations (`eps_prox`). Its session solves a QP with new matrices in one
`daqp.solve` call; matrices passed again become a persistent `daqp.Model`: set up once, then
only the changed data are sent (`update`), and every solve starts from the previous working
set (an active-set warm start), which is what makes a receding-horizon loop cheap when the
active set changes little between steps. It is the fastest solver we measured on the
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


def _sense(eq, lam=None) -> np.ndarray:
    """DAQP's constraint senses: the equality rows (5), and with the duals `lam` of an answer
    its working set (rows active at the upper (1) or lower (3) bound); else 0."""
    rest = 0 if lam is None else np.where(lam > 0, 1, np.where(lam < 0, 3, 0))
    return np.where(eq, _EQUALITY, rest).astype(np.intc)


def _dense(M, copy: bool = True) -> np.ndarray:
    """A C-ordered, writable float64 array of M (dense or sparse; DAQP's buffers must be
    writable, though it does not write them); `copy=False`: M itself where it is one."""
    if issparse(M):
        return np.ascontiguousarray(M.toarray(), np.float64)
    if copy:
        return np.array(M, np.float64, order="C")
    a = np.ascontiguousarray(M, np.float64)
    return a if a.flags.writeable else a.copy()


class DAQPSession:
    """A DAQP session (`DAQP(...).session()`). New P or A (other objects, or another pattern of
    equality rows) are solved by one `daqp.solve` call, which costs less than setting up a
    model (measured on the SQP's QPs: 44 against 87 us): the pattern of an SQP, whose every
    subproblem is new. When the same P and A come again, a persistent `daqp.Model` is set up,
    its working set started from the last answer's active rows, and from then on only q, l, u
    (and the values of A passed by `set_values`) are updated, each solve warm-started from the
    previous working set: the pattern of a receding-horizon loop. `setups` counts the models
    set up, `one_shots` the one-call solves."""

    def __init__(self, settings: DAQPSettings | None = None):
        self.settings = settings or DAQPSettings()
        self._kw = self.settings.as_dict()
        self._model = None
        self._P_in = self._A_in = None
        self._P = self._Ad = None
        self._eq = None
        self._lam = None                # the duals of the last one-shot answer
        self._pending = None
        self._last = (None, None, None)
        self.setups = 0
        self.one_shots = 0

    def set_values(self, A, A_data) -> None:
        """New values A_data [nnz] for the CSC pattern of sparse A (the fixed-pattern path)."""
        self._pending = (A, np.asarray(A_data, np.float64))

    def _values(self, A, data) -> np.ndarray:
        if A.nnz == A.shape[0] * A.shape[1] and A.has_sorted_indices:   # a dense pattern
            return np.ascontiguousarray(data.reshape(A.shape[1], A.shape[0]).T)
        import scipy.sparse as sp

        return _dense(sp.csc_matrix((data, A.indices, A.indptr), shape=A.shape))

    def _one_shot(self, q, bl, bu, sense):
        self.one_shots += 1
        x, _, flag, info = daqp.solve(self._P, q, self._Ad, bu, bl, sense, **self._kw)
        self._lam = np.asarray(info["lam"]) if flag > 0 else None   # > 0: a solution
        return x, flag, info

    def _set_up(self, q, bl, bu, warm_start: bool):
        """A persistent model of the current P and A (`_P`, `_Ad`); None if DAQP refuses it."""
        self._P = self._P.copy()             # the model's own P (the objective below)
        cold = _sense(self._eq)
        sense = _sense(self._eq, self._lam) if warm_start and self._lam is not None else cold
        model = daqp.Model()                 # (P = 0: DAQP regularises, eps_prox < 0)
        model.settings = self._kw
        flag, _ = model.setup(self._P, q, self._Ad.copy(), bu, bl, sense)
        if flag < 0 and sense is not cold:   # the warm working set refused: start cold
            model = daqp.Model()
            model.settings = self._kw
            flag, _ = model.setup(self._P, q, self._Ad.copy(), bu, bl, cold)
        self.setups += 1
        return model if flag >= 0 else None, flag

    def solve(self, P, q, A, l, u, x0=None, y0=None, warm_start: bool = True) -> Solution:
        q = np.array(q, np.float64)           # DAQP keeps writable buffers (a copy)
        l = np.asarray(l, np.float64)
        u = np.asarray(u, np.float64)
        eq = (l == u) & (np.abs(u) < INF)
        bl = np.where(l <= -INF, -_INF, np.minimum(l, _INF))      # DAQP's infinity
        bu = np.where(u >= INF, _INF, np.maximum(u, -_INF))
        pending, self._pending = self._pending, None
        values = pending is not None and pending[0] is A
        same = (self._P_in is not None and P is self._P_in and A is self._A_in
                and np.array_equal(eq, self._eq))
        if not same:                           # new matrices: one daqp.solve call
            self._model = None
            self._P = _dense(P, copy=False)
            self._Ad = self._values(A, pending[1]) if values else _dense(A, copy=False)
            self._P_in, self._A_in, self._eq = P, A, eq
            x, flag, info = self._one_shot(q, bl, bu, _sense(eq))
        else:
            if values:
                self._Ad = self._values(A, pending[1])
            if self._model is None:            # the same matrices again: a persistent model
                self._model, flag = self._set_up(q, bl, bu, warm_start)
                if self._model is None:        # e.g. -6: overdetermined initial working set
                    return self._answer(None, q, l, flag)
            else:
                kw = {}
                if values:
                    kw["A"] = self._Ad.copy()
                if not np.array_equal(q, self._last[0]):
                    kw["f"] = q
                if not (np.array_equal(bl, self._last[1]) and np.array_equal(bu, self._last[2])):
                    kw["blower"], kw["bupper"] = bl, bu
                if not warm_start:
                    kw["sense"] = _sense(eq)
                if kw:
                    self._model.update(**kw)
            x, _, flag, info = self._model.solve()
        self._last = (q, bl, bu)
        return self._answer(x, q, l, flag, info)

    def _answer(self, x, q, l, flag, info=None) -> Solution:
        """The Solution of DAQP's answer (info None: no solve ran, e.g. a refused set-up)."""
        status = _STATUS.get(int(flag), Status.NUMERICAL_ERROR)
        stats = Stats(0 if info is None else int(info["iterations"]), np.nan, np.nan, np.nan)
        if info is None or not usable(status):
            return Solution(x=np.full(q.shape, np.nan), y=np.full(l.shape, np.nan), obj=np.nan,
                            status=int(status), stats=stats)
        x = np.asarray(x, np.float64)
        obj = float(0.5 * x @ (self._P @ x) + q @ x)
        return Solution(x=x, y=np.asarray(info["lam"], np.float64), obj=obj,
                        status=int(status), stats=stats)


@dataclass(frozen=True)
class DAQP:
    """The DAQP solver object (a host solver); `settings` a `DAQPSettings`."""

    settings: DAQPSettings = field(default_factory=DAQPSettings)
    host = True

    def session(self) -> DAQPSession:
        return DAQPSession(self.settings)
