"""The convex LMPC (4.19) on the host in facet form, condensed, solved exactly by an active set.

The terminal block (4.19e) with the cost (4.14) is, exactly, x_N in conv{x_i} = {H x <= h} and
the cost max_f (G_f x_N - g_f) over the lower facets of the lifted points (x_i, J_i)
(`jlmpc.terminals.facet_form`); with the states eliminated (`jlmpc.condensed`) the QP is, in
w = (u [N m], t):

    min 1/2 u'H u + (F x(t) + f)'u + t
    s.t. C u <= d - D x(t)                          (state and input sets, (4.19d))
         H_T Gam_N u <= h - H_T Phi_N x(t)          (x_N in CS^{j-1}, (4.19e))
         G Gam_N u - t <= g - G Phi_N x(t)          (t >= Q^{j-1}(x_N), (4.14))

N m + 1 variables instead of n (N + 1) + m N + K. DAQP (a dual active-set method; the
singular t-direction by its proximal iterations) finds the optimal working set W; the point
is then *polished*: the KKT system of W solved exactly, [H_w C_W'; C_W 0] [w; mu] = [-g_w; b_W],
and accepted only if it is primal feasible (to 1e-9 of the data's scale, `polish`) and dual
feasible (mu >= 0 to 1e-10): the exact optimum of (4.19), to rounding. Anything else (a DAQP
failure, a singular or non-optimal working set) falls back to the full QP with Clarabel
(`ConvexLMPC.host`) for that solve; a qhull failure on degenerate data, for the hull.
"""

from __future__ import annotations

import time

import daqp
import numpy as np

from jlmpc.condensed import Condensed
from jlmpc.policies._host import FTOCPSolution
from jlmpc.solvers import DAQP_INF, Status

_TOL = 1e-10
_PRIMAL_TOL = 1e-9   # relative to |b|_inf, as Clarabel's primal residual (there: 1e-8)


def facet_qp(cd: Condensed, H_T, h_T, G, g):
    """The rows and cost of the condensed facet-form QP (module docstring): (Hw [nw, nw],
    Fw [nw, n], fw [nw], M [r, nw], Bx [r, n], b0 [r]) with cost 1/2 w'Hw w + (Fw x + fw)'w and
    rows M w <= b0 - Bx x; nw = N m + 1 (the last variable is t)."""
    nu = cd.H.shape[0]
    n = cd.Phi.shape[-1]
    Hw = np.zeros((nu + 1, nu + 1))
    Hw[:nu, :nu] = cd.H
    Fw = np.vstack([cd.F, np.zeros((1, n))])
    fw = np.append(cd.f, 1.0)
    GN, PN = cd.Gam[-1], cd.Phi[-1]
    M = np.zeros((cd.C.shape[0] + len(h_T) + len(g), nu + 1))
    r1, r2 = cd.C.shape[0], cd.C.shape[0] + len(h_T)
    M[:r1, :nu] = cd.C
    M[r1:r2, :nu] = H_T @ GN
    M[r2:, :nu] = G @ GN
    M[r2:, nu] = -1.0
    Bx = np.vstack([cd.D, H_T @ PN, G @ PN])
    b0 = np.concatenate([cd.d, h_T, g])
    return Hw, Fw, fw, M, Bx, b0


def polish(Hw, gw, M, b, W):
    """The KKT point of the working set W (indices of rows held as equalities): (w, mu), or
    None when its KKT matrix is singular or the point is not optimal: a row violated by more
    than 1e-9 (1 + |b|_inf) (Clarabel's primal residual test, 10x tighter: nearly coplanar
    lower facets near x_F leave violations of ~1e-9 that are rounding, not a wrong working
    set), or a multiplier below -1e-10 of their largest."""
    nw, k = Hw.shape[0], len(W)
    MW = M[W]
    K = np.zeros((nw + k, nw + k))
    K[:nw, :nw] = Hw
    K[:nw, nw:] = MW.T
    K[nw:, :nw] = MW
    try:
        sol = np.linalg.solve(K, np.concatenate([-gw, b[W]]))
    except np.linalg.LinAlgError:
        return None
    w, mu = sol[:nw], sol[nw:]
    if not np.all(np.isfinite(sol)):
        return None
    if mu.size and mu.min() < -_TOL * max(1.0, np.abs(mu).max()):
        return None
    if np.any(M @ w - b > _PRIMAL_TOL * (1.0 + np.abs(b).max(initial=0.0))):
        return None
    return w, mu


class HostFacetLMPC:
    """(4.19) with one safe set (module docstring), solved from new initial states. `fallback()`
    returns the full-QP host solver (`HostFTOCP`, built on first use)."""

    def __init__(self, cd: Condensed, H_T, h_T, G, g, m: int, fallback):
        self.cd = cd
        self.Hw, self.Fw, self.fw, self.M, self.Bx, self.b0 = facet_qp(cd, H_T, h_T, G, g)
        self.N, self.m = cd.Phi.shape[0] - 1, m
        self._fallback, self._host = fallback, None
        self.model = None
        self.fallbacks = 0

    def _daqp(self, gw, b):
        if self.model is None:
            self.model = daqp.Model()
            self.model.settings = {"primal_tol": 1e-9}
            flag, _ = self.model.setup(self.Hw, gw, self.M, b, np.full(b.shape, -DAQP_INF),
                                       np.zeros(b.shape, np.intc))
            if flag < 0:
                self.model = None
                return None, 0
        else:
            self.model.update(f=gw, bupper=b)
        w, _, flag, info = self.model.solve()
        if flag <= 0:
            return None, int(info["iterations"])
        return np.nonzero(np.asarray(info["lam"]))[0], int(info["iterations"])

    def solve(self, x0) -> FTOCPSolution:
        """(4.19) from state x0 [n]; `lam` is empty (the facet form has no hull multipliers)."""
        t0 = time.perf_counter()
        x0 = np.asarray(x0, dtype=np.float64)
        gw = self.Fw @ x0 + self.fw
        b = self.b0 - self.Bx @ x0
        W, iters = self._daqp(gw, b)
        sol = None if W is None else polish(self.Hw, gw, self.M, b, W)
        if sol is None:
            self.fallbacks += 1
            if self._host is None:
                self._host = self._fallback()
            res = self._host.solve(x0)
            return res._replace(iterations=res.iterations + iters,
                                solve_time=time.perf_counter() - t0)
        w = sol[0]
        u = w[:-1]
        obj = self.cd.objective(x0, u) + float(w[-1])
        return FTOCPSolution(u0=u[:self.m].copy(), x_pred=self.cd.states(x0, u),
                             u_pred=u.reshape(self.N, self.m), lam=np.zeros(0), obj=obj,
                             status=int(Status.SOLVED), iterations=iters,
                             solve_time=time.perf_counter() - t0)
