"""The MPC policy (3.2)-(3.3), with optional terminal set and cost."""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from jlmpc.costs import QuadraticCost
from jlmpc.ftocp import Layout, NoTerminal, Terminal, build_ftocp
from jlmpc.policies._host import HostFTOCP
from jlmpc.sets import Box, Polytope
from jlmpc.solvers import QP, solve_qp
from jlmpc.systems import LinearSystem


@dataclass(frozen=True)
class MPC:
    """pi^MPC(x) = u_0^*(x) (3.3), the first input of the FTOCP (3.2).

    `terminal` is `NoTerminal()` (as in Section 3.3.1) or `TerminalSet(region, P)`.
    """

    system: LinearSystem
    cost: QuadraticCost
    state_set: Box | Polytope
    input_set: Box | Polytope
    N: int
    terminal: Terminal = NoTerminal()

    def qp(self, x, host: bool = False) -> tuple[QP, Layout]:
        """The FTOCP from state x [n] as a canonical QP (pure; `jit`/`vmap` friendly; `host`:
        NumPy arrays, built without JAX, `build_ftocp`)."""
        return build_ftocp(self.system, self.cost, self.state_set, self.input_set, self.N,
                           x, self.terminal, host=host)

    def host(self, backend: str = "osqp", settings=None) -> HostFTOCP:
        """A CPU solver for this FTOCP, set up once, updated per state."""
        qp, lay = self.qp(np.zeros(self.system.n), host=True)
        return HostFTOCP(qp, lay, backend, settings)

    def __call__(self, x, backend: str = "osqp", settings=None):
        """Pure policy: x [n] -> (u [m], info) where info = (status, x_pred, u_pred, obj).

        Works eagerly and under `jit`/`vmap`/`lax.scan` (CPU backends through a callback)."""
        qp, lay = self.qp(x)
        res = solve_qp(*qp, backend=backend, settings=settings)
        z = jnp.asarray(res.x)
        return lay.inputs(z)[0], (res.status, lay.states(z), lay.inputs(z), res.obj)


