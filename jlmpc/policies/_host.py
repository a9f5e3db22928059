"""Host-side FTOCP solving for the host solvers: the QP is built once (per safe set), kept in
numpy, and at each time step only the initial-state bounds are updated; the solver's session
(`jlmpc.solvers.init`) is set up once and warm-started from the previous step's solution."""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from jlmpc.ftocp import Layout, set_initial_state
from jlmpc.solvers import QP, init, solve, usable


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
        """`usable(status)`: the project's acceptance rule (jlmpc.solvers.usable)."""
        return bool(usable(self.status))


class HostFTOCP:
    """A fixed FTOCP structure solved repeatedly from new initial states on a CPU backend."""

    def __init__(self, qp: QP, layout: Layout, backend="osqp", settings=None):
        self.qp = QP(*(np.array(a, dtype=np.float64) for a in qp))
        self.layout = layout
        self.backend = backend
        self.state = init(backend, self.qp.P, self.qp.A, settings=settings)

    def solve(self, x0, l=None, u=None) -> FTOCPSolution:
        """Solves from state x0 [n]; `l`, `u` override the whole bound vectors if given."""
        x0 = np.asarray(x0, dtype=np.float64)
        lo, hi = set_initial_state(self.qp.l if l is None else np.asarray(l),
                                   self.qp.u if u is None else np.asarray(u), x0)
        t0 = time.perf_counter()
        res = solve(self.state, self.qp.q, lo, hi)
        dt = time.perf_counter() - t0
        z = res.x
        lay = self.layout
        return FTOCPSolution(
            u0=lay.inputs(z)[0], x_pred=lay.states(z), u_pred=lay.inputs(z),
            lam=lay.multipliers(z), obj=float(res.obj), status=int(res.status),
            iterations=int(res.iterations), solve_time=dt)
