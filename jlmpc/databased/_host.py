"""The data-based policy on the host, one state at a time: `HostDataPolicy`.

The dual of (10.8) (`_policy.py`) is set up once in a persistent solver; a call sends only the
state (the dual's cost -(x, 1)), and `set_data` only the values of the sample rows [x_k' 1]
and bounds J_k (the local policy (10.11): new nearest samples every step, same K).

With the default solver (DAQP, with Clarabel where DAQP fails) the model is driven directly
(`_DualModel`): one `daqp.Model.update` of the changed arrays and one solve per step, written
into preallocated buffers. This is the per-step path of the racing loop, where the solver
layer's generic checks and copies (~40 us a step) cost more than DAQP's solve (~15 us); the
inputs are checked here instead (shape; non-finite data or state give INVALID_INPUT). Other
host solvers (Clarabel, OSQP, `Fallback`s without DAQP first) go through the solver layer.
"""

from __future__ import annotations

import daqp
import numpy as np

from jlmpc.databased._data import PolicyData
from jlmpc.databased._policy import (
    HOST_SOLVER,
    DataStep,
    _solver,
    _step,
    envelope_cost,
    envelope_lp,
)
from jlmpc.solvers import (
    DAQP,
    DAQP_INF,
    INF,
    Fallback,
    Solution,
    Stats,
    Status,
    daqp_status,
    init,
    solve,
    solve_qp,
    update,
)


def _bound(v):
    """jlmpc's bounds (|v| >= INF: none) as DAQP's (+-1e30); v itself where all are finite
    (copy before writing into the result)."""
    v = np.asarray(v, np.float64)
    if np.abs(v).max() < INF:                   # all finite bounds (and no NaN): as they are
        return v
    return np.where(v >= INF, DAQP_INF, np.where(v <= -INF, -DAQP_INF, v))


#: a DAQP answer is kept when |A' lam + f|_inf <= this * max(1, |f|_inf) (`_DualModel`); the
#: correct answers of the racing tests meet it to ~5e-8
STATIONARITY_RTOL = 1e-6


class _DualModel:
    """A persistent daqp.Model of the dual LP: min -(x,1)'z s.t. lo <= A z <= hi, A = [x_k' 1]
    (+ the penalty rows), P = 0 (DAQP's proximal iterations). Every solve starts from the
    previous working set; where that ends in a status of `retry` (DAQP cycles on some
    warm starts of these degenerate LPs: integer costs-to-go put many samples on one facet),
    the same LP is solved again from a fresh model (cold), and only then by `second` (a host
    solver object or None)."""

    def __init__(self, A, lo, hi, settings, second, retry):
        self.A = np.ascontiguousarray(A, np.float64)
        self.lo, self.hi = _bound(lo).copy(), _bound(hi).copy()    # `rows` writes hi
        self.f = np.zeros(self.A.shape[1])
        self.f[-1] = -1.0                           # the dual's cost -(x, 1): x set per solve
        self.settings, self.second, self.retry = settings.as_dict(), second, retry
        self.cold_restarts = self.fallbacks = 0
        self._setup()

    def _setup(self) -> None:
        self._model = daqp.Model()
        self._model.settings = self.settings
        self._model.setup(np.zeros((self.A.shape[1],) * 2), self.f.copy(), self.A.copy(),
                          self.hi.copy(), self.lo.copy(), np.zeros(len(self.hi), np.intc))
        self._dirty = self._cold = False

    def rows(self, X, J) -> None:
        """New sample rows: X [K, n] into A's first K rows, J [K] (INF: a free row) as bounds."""
        K, n = X.shape
        self.A[:K, :n] = X
        self.hi[:K] = _bound(J)
        self._dirty = True

    def _solve(self):
        z, _, flag, info = self._model.solve()
        status = int(daqp_status(flag))
        if status in (int(Status.SOLVED), int(Status.SOLVED_INACCURATE)):
            # the certificate of the answer: the dual's stationarity A' lam = -f, i.e. the
            # primal (10.8)'s sum lam_k (x_k, 1) = (x, 1). A warm-started solve of an unbounded
            # dual (x outside the hull) was seen to stop SOLVED with sum lam = 0.97 and
            # |x - sum lam x_k| = 0.38: such an answer is a NUMERICAL_ERROR (retried cold,
            # then by the second solver), never a usable step
            err = float(np.abs(info["lam"] @ self.A + self.f).max())
            if not err <= STATIONARITY_RTOL * max(1.0, float(np.abs(self.f).max())):
                status = int(Status.NUMERICAL_ERROR)
        self._cold = status not in (int(Status.SOLVED), int(Status.SOLVED_INACCURATE))
        return z, status, info

    def solve(self, x) -> Solution:
        n = len(x)
        np.negative(x, out=self.f[:n])
        kw = {"f": self.f.copy()}
        if self._dirty:
            kw.update(A=self.A.copy(), bupper=self.hi.copy())
            self._dirty = False
        if self._cold:           # no warm start from the working set of an unbounded problem
            kw["sense"] = np.zeros(len(self.hi), np.intc)
        self._model.update(**kw)
        z, status, info = self._solve()
        if status in self.retry:                        # a cold start of the same LP
            self.cold_restarts += 1
            self._setup()
            z, status, info = self._solve()
        if status in self.retry and self.second is not None:
            self.fallbacks += 1
            return solve_qp(np.zeros((n + 1, n + 1)), self.f.copy(), self.A, self.lo, self.hi,
                            backend=self.second, check=False)
        if status not in (int(Status.SOLVED), int(Status.SOLVED_INACCURATE)):
            return Solution(np.full(n + 1, np.nan), np.full(len(self.hi), np.nan), np.nan,
                            status, Stats(int(info["iterations"]), np.nan, np.nan, np.nan))
        return Solution(np.asarray(z), np.asarray(info["lam"]), float(self.f @ z), status,
                        Stats(int(info["iterations"]), np.nan, np.nan, np.nan))


def _direct(solver):
    """(DAQP settings, second solver or None, retry statuses) where the model can be driven
    directly: DAQP, or a Fallback whose first solver is DAQP; else None."""
    if isinstance(solver, DAQP):
        return solver.settings, None, frozenset()
    if isinstance(solver, Fallback) and isinstance(solver.first, DAQP):
        retry = frozenset(map(int, solver.retry)) if solver.retry is not None else \
            frozenset(int(s) for s in Status) - {int(Status.SOLVED), int(Status.SOLVED_INACCURATE),
                                                 int(Status.PRIMAL_INFEASIBLE),
                                                 int(Status.DUAL_INFEASIBLE)}
        return solver.first.settings, solver.second, retry
    return None


def _invalid(K: int, m: int) -> DataStep:
    return DataStep(np.full(m, np.nan), np.inf, np.zeros(K), np.int32(Status.INVALID_INPUT),
                    np.inf)


class HostDataPolicy:
    """The policy on the host, one state at a time, with a persistent solver (default DAQP:
    dual active set, warm-started from the previous step's working set; Clarabel where it
    fails). The data are set up once; a call passes only the state (the dual's cost vector);
    `penalty` as in `envelope_lp`. `set_data(data)` replaces the samples' values keeping their
    number K (the local policy (10.11): new nearest samples at every step, no new set-up).

        policy = HostDataPolicy(data)
        step = policy(x)          # DataStep of NumPy arrays
    """

    def __init__(self, data: PolicyData, backend=HOST_SOLVER, settings=None, penalty=None):
        solver = _solver(backend, settings)
        if not getattr(solver, "host", False):
            raise ValueError(f"HostDataPolicy: argument 'backend' must be a host solver "
                             f"(daqp, clarabel, osqp), got {backend!r}; for the JAX solvers "
                             f"use data_policy / data_policy_batch")
        self.data = PolicyData(*(np.asarray(v) for v in data))
        self.penalty = None if penalty is None else np.asarray(penalty, np.float64)
        P, self._A, self._l, self._u = envelope_lp(self.data, self.penalty)
        self._finite = bool(all(np.isfinite(v).all() for v in self.data[:3]))
        self._all = bool(self.data.mask.all())
        direct = _direct(solver)
        if direct is not None:
            self._model = _DualModel(self._A, self._l, self._u, *direct)
            self.state = None
        else:
            import scipy.sparse as sp

            self._model = None
            self._pattern = sp.csc_matrix(np.ones(self._A.shape))
            self.state = update(init(solver, P, self._pattern), A_data=self._A.T.ravel())

    @property
    def fallbacks(self) -> int:
        """Steps DAQP left to the second solver (the direct path; 0 otherwise)."""
        return 0 if self._model is None else self._model.fallbacks

    @property
    def cold_restarts(self) -> int:
        """Steps whose warm-started DAQP solve failed and were solved again cold."""
        return 0 if self._model is None else self._model.cold_restarts

    def set_data(self, data: PolicyData, finite: bool = False) -> None:
        """New samples (same K and n): their values go to the persistent solver. finite=True:
        the caller has checked that they are finite (e.g. once for all the data they are
        selected from; the check is skipped); otherwise non-finite samples make every step
        INVALID_INPUT."""
        x, u, cost, mask = (v if isinstance(v, np.ndarray) else np.asarray(v) for v in data)
        if x.shape != self.data.x.shape or u.shape != self.data.u.shape:
            raise ValueError(f"HostDataPolicy.set_data: argument 'data' must hold "
                             f"{self.data.x.shape[0]} samples of states {self.data.x.shape[1:]}"
                             f" and inputs {self.data.u.shape[1:]}, got {x.shape} and "
                             f"{u.shape}")
        K, n = x.shape
        self.data = PolicyData(x, u, cost, mask)
        self._finite = finite or bool(np.isfinite(x).all() and np.isfinite(u).all()
                                      and np.isfinite(cost).all())
        self._all = bool(mask.all())
        J = cost if self._all else np.where(mask, cost, INF)
        if self._model is not None:
            self._model.rows(x, J)
            return
        self._A[:K, :n] = x                   # the dual's matrix [x_k' 1] (+ the penalty rows)
        self._u[:K] = J
        self.state = update(self.state, A_data=self._A.T.ravel())

    def __call__(self, x) -> DataStep:
        x = np.asarray(x, np.float64)
        if x.shape != (self.data.x.shape[1],):
            raise ValueError(f"HostDataPolicy: argument 'x' must have shape "
                             f"({self.data.x.shape[1]},), got {x.shape}")
        if self._model is None:
            return _step(self.data, x, solve(self.state, envelope_cost(x), self._l, self._u),
                         self.penalty is not None)
        if not (self._finite and np.isfinite(x).all()):
            return _invalid(self.data.size, self.data.u.shape[1])
        sol = self._model.solve(x)
        if sol.status not in (int(Status.SOLVED), int(Status.SOLVED_INACCURATE)):
            return _step(self.data, x, sol, self.penalty is not None)
        K = self.data.size
        lam = sol.y[:K] if self._all else np.where(self.data.mask, sol.y[:K], 0.0)
        value = -sol.obj if self.penalty is not None else lam @ self.data.cost    # `_step`
        return DataStep(lam @ self.data.u, value, lam, np.int32(sol.status),
                        np.abs(x - lam @ self.data.x).max())

    def step(self, state, x, t):
        """The policy in `rollouts.host_rollout`'s form: (u, state, info); u None (the loop
        stops) where the step is not usable, e.g. x outside CS^M. info: status, value."""
        s = self(x)
        ok = s.status in (int(Status.SOLVED), int(Status.SOLVED_INACCURATE))
        return (s.u if ok else None), state, {"status": s.status, "value": s.value}
