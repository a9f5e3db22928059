"""The robust (certainty equivalent) LMPC (8.14)-(8.16) with Algorithm 2, as ONE QP
structure whose bounds alone depend on the measured state and the previous nominal pair.

Decision vector (Chapter 4's FTOCP layout, `ftocp.Layout`, plus the re-chosen input):

    z = [xbar_0 .. xbar_N, ubar_0 .. ubar_{N-1}, terminal variables, ubar_{-1}]

Rows, in order (built from `ConvexLMPC(system, cost, X_bar, U_bar, N).qp`, whose x_0 rows
are replaced):

    (8.15f)  xbar_0 - B ubar_{-1} = A xbar_{t-1}           n rows   free at t = 0 (8.14)
    (8.15b-d) Chapter 4's dynamics, X_bar on xbar_1..xbar_{N-1}, U_bar, the terminal block
    (8.15c)  X_bar on xbar_0
    (8.15e)  x_t - xbar_0 in E:  H_E xbar_0 >= H_E x_t - h_E
             U_bar on ubar_{-1} (the stored input (8.18) must be nominally feasible)
    (8.15g)  |ubar_{-1,i} - u_ref,i| <= |ubar_{t-1|t-1,i} - u_ref,i|   m rows  (= 0 at t = 0)

(8.15g) reads h(xbar_{t-1}, ubar_{-1}) <= h(xbar_{t-1}, ubar_{t-1|t-1}), i.e. (ubar_{-1} -
u_ref)' R (ubar_{-1} - u_ref) <= the same at ubar_{t-1|t-1}: for one input (m = 1, the thesis'
example) it is exactly the box above; for m > 1 with a diagonal R the box is a sufficient
(inner) version that still contains ubar_{t-1|t-1} (so recursive feasibility is kept); a
non-diagonal R is refused. The objective is (8.15a) (ubar_{-1} is not in it).

Algorithm 2: at t = 0 solve (8.14) (rows (8.15f) free, ubar_{-1} = 0), later (8.15) from
(x_t, xbar_{t-1}, ubar_{t-1|t-1}); apply u_t = -K (x_t - xbar_{t|t}) + ubar_{t|t} (8.16);
store xbar_t = xbar_{t|t} (8.17) and ubar_{t-1} = ubar_{t-1|t} (8.18).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jlmpc.costs import QuadraticCost
from jlmpc.ftocp import Layout
from jlmpc.policies import ConvexLMPC
from jlmpc.polytopes import as_h
from jlmpc.solvers import INF, QP
from jlmpc.systems import LinearSystem
from jlmpc.terminals import TerminalEpigraph, TerminalHull
from jlmpc.tube.tightening import TubeSets

__all__ = ["TubeBounds", "TubeLMPC", "TubeLayout", "feedback", "tube_bounds"]


class TubeLayout(NamedTuple):
    """Static sizes: `base` (Chapter 4's Layout of the first base.num_variables entries), the
    number of rows of each state-dependent block and where they start."""

    base: Layout
    n_mid: int          # rows of Chapter 4's FTOCP after its x_0 rows
    n_xbar: int         # rows of X_bar on xbar_0
    n_e: int            # rows of E

    @property
    def num_variables(self) -> int:
        return self.base.num_variables + self.base.m

    def states(self, z):
        """z [..., nz] -> xbar_{t..t+N|t} [..., N+1, n]."""
        return self.base.states(z[..., : self.base.num_variables])

    def inputs(self, z):
        """z [..., nz] -> ubar_{t..t+N-1|t} [..., N, m]."""
        return self.base.inputs(z[..., : self.base.num_variables])

    def previous_input(self, z):
        """z [..., nz] -> ubar_{t-1|t} [..., m] (8.15f)."""
        return z[..., self.base.num_variables:]


class TubeBounds(NamedTuple):
    """The fixed parts of l, u and the matrices that make the state-dependent ones."""

    l_mid: np.ndarray
    u_mid: np.ndarray
    l_xbar: np.ndarray
    u_xbar: np.ndarray
    H_E: np.ndarray
    h_E: np.ndarray
    l_ubar: np.ndarray
    u_ubar: np.ndarray
    A: np.ndarray
    u_ref: np.ndarray


def tube_bounds(tb: TubeBounds, x, xbar_prev, ubar_prev, first, xp=jnp):
    """(l, u) of the tube QP from the measured state x [n], the previous nominal state
    xbar_prev [n] and input ubar_prev [m] (ignored where `first`: problem (8.14)). Pure and
    elementwise (xp = numpy on the host, jax.numpy under jit; vmap it for a batch)."""
    dt = x.dtype
    inf = xp.asarray(INF, dt)
    Axp = xbar_prev @ tb.A.T.astype(dt)
    l_f = xp.where(first, -inf, Axp)
    u_f = xp.where(first, inf, Axp)
    l_e = x @ tb.H_E.T.astype(dt) - tb.h_E.astype(dt)
    r = xp.abs(ubar_prev - tb.u_ref.astype(dt))
    l_g = xp.where(first, 0.0, tb.u_ref.astype(dt) - r)
    u_g = xp.where(first, 0.0, tb.u_ref.astype(dt) + r)
    l = xp.concatenate([l_f, tb.l_mid.astype(dt), tb.l_xbar.astype(dt), l_e,
                        tb.l_ubar.astype(dt), l_g.astype(dt)])
    u = xp.concatenate([u_f, tb.u_mid.astype(dt), tb.u_xbar.astype(dt),
                        xp.full(l_e.shape, inf, dt), tb.u_ubar.astype(dt), u_g.astype(dt)])
    return l, u


def feedback(K, x, xbar, ubar):
    """(8.16): u = -K (x - xbar) + ubar; x, xbar [..., n], ubar [..., m]."""
    return ubar - (x - xbar) @ K.T


def _rows(S):
    H, h = as_h(S)
    return H, np.full(h.shape, -INF), np.minimum(h, INF)


@dataclass(frozen=True)
class TubeLMPC:
    """(8.14)-(8.15) for x+ = A x + B u + w with the tube `sets` (8.6), stage cost `cost`
    (8.15a), horizon N."""

    system: LinearSystem
    cost: QuadraticCost
    sets: TubeSets
    N: int

    def __post_init__(self):
        R = np.asarray(self.cost.R)
        if R.shape[0] > 1 and np.any(np.abs(R - np.diag(np.diag(R))) > 0):
            raise ValueError("TubeLMPC: argument 'cost.R' must be diagonal for m > 1 (constraint "
                             "(8.15g) is written as a box, see the module docstring)")
        if not isinstance(self.N, int) or self.N < 1:
            raise ValueError(f"TubeLMPC: argument 'N' must be a positive int, got {self.N!r}")

    def qp(self, terminal: TerminalHull | TerminalEpigraph) -> tuple[QP, TubeLayout, TubeBounds]:
        """The QP (NumPy, float64) of (8.14)/(8.15) with the terminal block CS^j, Q^j, its
        layout and the bound pieces for `tube_bounds`."""
        n, m = self.system.n, self.system.m
        base = ConvexLMPC(self.system, self.cost, self.sets.X_bar, self.sets.U_bar, self.N)
        qp0, lay = base.qp(jnp.zeros(n), terminal)
        P0, q0, A0, l0, u0 = (np.asarray(a, dtype=np.float64) for a in qp0)
        nz0 = P0.shape[0]
        nz = nz0 + m
        B = np.asarray(self.system.B, dtype=np.float64)
        P = np.zeros((nz, nz))
        P[:nz0, :nz0] = P0
        q = np.concatenate([q0, np.zeros(m)])

        def cols(M0, at0=None, at_prev=None):
            """Rows of the new A: M0 [r, nz0] on the old variables; at0 [r, n] on xbar_0;
            at_prev [r, m] on ubar_{-1}."""
            r = (M0 if M0 is not None else at0 if at0 is not None else at_prev).shape[0]
            out = np.zeros((r, nz))
            if M0 is not None:
                out[:, :nz0] = M0
            if at0 is not None:
                out[:, :n] += at0
            if at_prev is not None:
                out[:, nz0:] += at_prev
            return out

        HX, lX, uX = _rows(self.sets.X_bar)
        HU, lU, uU = _rows(self.sets.U_bar)
        HE, hE = as_h(self.sets.E)
        blocks = [cols(None, at0=np.eye(n), at_prev=-B),     # (8.15f)
                  cols(A0[n:]),                               # Chapter 4's rows after x_0
                  cols(None, at0=HX),                         # (8.15c) on xbar_0
                  cols(None, at0=HE),                         # (8.15e)
                  cols(None, at_prev=HU),                     # ubar_{-1} in U_bar
                  cols(None, at_prev=np.eye(m))]              # (8.15g)
        A = np.vstack(blocks)
        tl = TubeLayout(lay, A0.shape[0] - n, HX.shape[0], HE.shape[0])
        tb = TubeBounds(l0[n:], u0[n:], lX, uX, HE, hE, lU, uU,
                        np.asarray(self.system.A, dtype=np.float64),
                        np.asarray(self.cost.u_ref, dtype=np.float64))
        l, u = tube_bounds(tb, np.zeros(n), np.zeros(n), np.zeros(m), True, xp=np)
        return QP(P, q, A, l, u), tl, tb
