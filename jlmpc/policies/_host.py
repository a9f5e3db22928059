"""Host-side FTOCP solving for the CPU backends: the QP is built once (per safe set), kept in
numpy, and at each time step only the initial-state bounds are updated; the persistent OSQP
instance is warm-started from the previous step's solution."""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from jlmpc.ftocp import Layout, with_initial_state
from jlmpc.solvers import QP, Status, make_solver


class FTOCPSolution(NamedTuple):
    """One FTOCP solve: first input `u0` [m], predictions `x_pred` [N+1, n], `u_pred` [N, m],
    terminal multipliers `lam` [K], QP objective `obj`, `status`, `iterations`, `solve_time`."""

    u0: np.ndarray
    x_pred: np.ndarray
    u_pred: np.ndarray
    lam: np.ndarray
    obj: float
    status: int
    iterations: int
    solve_time: float

    @property
    def ok(self) -> bool:
        return self.status == int(Status.SOLVED)


class HostFTOCP:
    """A fixed FTOCP structure solved repeatedly from new initial states on a CPU backend."""

    def __init__(self, qp: QP, layout: Layout, backend: str = "osqp", settings=None):
        self.qp = QP(*(np.array(a, dtype=np.float64) for a in qp))
        self.layout = layout
        self.backend = backend
        self.solver = make_solver(backend, settings)

    def solve(self, x0, l=None, u=None) -> FTOCPSolution:
        """Solves from state x0 [n]; `l`, `u` override the whole bound vectors if given."""
        qp = with_initial_state(self.qp, np.asarray(x0, dtype=np.float64))
        lo = qp.l if l is None else l
        hi = qp.u if u is None else u
        if l is not None or u is not None:
            n = self.layout.n
            lo, hi = lo.copy(), hi.copy()
            lo[:n] = hi[:n] = x0
        t0 = time.perf_counter()
        res = self.solver.solve(self.qp.P, qp.q, self.qp.A, lo, hi)
        dt = time.perf_counter() - t0
        z = res.x
        lay = self.layout
        return FTOCPSolution(
            u0=lay.inputs(z)[0], x_pred=lay.states(z), u_pred=lay.inputs(z),
            lam=lay.multipliers(z), obj=float(res.obj), status=int(res.status),
            iterations=int(res.iterations), solve_time=dt)
