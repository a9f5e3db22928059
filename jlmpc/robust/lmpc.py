"""Robust LMPC (6.12)-(6.16) for x+ = A x + B u + w, w in W = conv(W_vertices).

The min over feedback policies / max over disturbances of (6.12) is solved exactly by
enumerating the disturbance vertices over the horizon (Scokaert and Mayne 1998; thesis
reference [80]): a scenario tree with one input per node (causal: u_{k} depends on
w_0..w_{k-1}), V^N leaves, the terminal constraint x_N in CS~^{j-1} and the terminal cost
Q~^{j-1} at every leaf, and an epigraph variable t >= cost of every root-to-leaf path. With a
convex stage cost and linear dynamics, interpolating the vertex inputs gives a policy for
every disturbance in W with no larger cost, so the vertex LP is exact.

Stage cost h(x, u) = w_x |x|_O + w_u |u|_KO (Section 6.6.1) enters through max-affine
epigraphs (`jlmpc.robust.pwa`), CS~ and Q~ in facet form (`PolyhedralTerminal`): the whole
problem is ONE LP in the canonical form of the solver bridge,

    z = [x_0 (n) | u (N_u m) | c_x (N_u) | c_u (N_u) | q (V^(N-1)) | t],
    N_u = (V^N - 1)/(V - 1),

with the states condensed (x_node affine in x_0 and the inputs on its path). Only the first
n rows (x_0 = x(t)) depend on the state: the matrices are set up once per iteration. The
terminal block is shared by the V leaves of each last input node (`RobustLMPC.lp`: exact, V
times fewer rows than one copy per leaf; `collapse=False` keeps the leaf form). The
domain (6.15) is the set of x_0 where this LP is feasible; the exploration rule (6.16) is the
same LP with x_0 free on the line {a_perp x = 0} and objective max a'x_0.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.ftocp import with_initial_state
from jlmpc.sets import Box, Polytope
from jlmpc.solvers import INF, QP, Status, solve_qp, usable
from jlmpc.terminals import MaxAffine, PolyhedralTerminal


class RobustInfo(NamedTuple):
    """Per solve: status [] int32 (`Status`), objective [] (the worst-case cost of (6.12))."""

    status: jax.Array
    obj: jax.Array


def _rows(S: Box | Polytope):
    G, lo, hi = S.rows()
    lo = np.where(np.isfinite(np.asarray(lo)), np.asarray(lo, dtype=float), -INF)
    hi = np.where(np.isfinite(np.asarray(hi)), np.asarray(hi, dtype=float), INF)
    return np.asarray(G, dtype=float), lo, hi


@dataclass(frozen=True, eq=False)
class RobustLMPC:
    """(6.12) on a vertex scenario tree. A [n, n], B [n, m], W_vertices [V, n]; X, U the
    constraint sets; N the horizon; cost_x = |.|_O and cost_u = |.|_KO as `MaxAffine`, with
    weights w_x, w_u (h = w_x |x|_O + w_u |u|_KO). collapse: the terminal block per last input
    node for the worst last disturbance (V^(N-1) copies, exact) instead of per leaf (V^N)."""

    A: np.ndarray
    B: np.ndarray
    W_vertices: np.ndarray
    X: Box | Polytope
    U: Box | Polytope
    N: int
    cost_x: MaxAffine
    cost_u: MaxAffine
    w_x: float = 1.0
    w_u: float = 1.0
    collapse: bool = True

    def __post_init__(self):
        A, B = np.atleast_2d(self.A), np.atleast_2d(self.B)
        n = A.shape[0]
        if A.shape != (n, n) or B.shape[0] != n:
            raise ValueError(f"RobustLMPC: arguments 'A' [n, n] and 'B' [n, m] expected, got "
                             f"{A.shape} and {B.shape}")
        Wv = np.atleast_2d(np.asarray(self.W_vertices, dtype=float))
        if Wv.shape[1] != n:
            raise ValueError(f"RobustLMPC: argument 'W_vertices' must have shape (V, {n}), "
                             f"got {Wv.shape}")
        if not isinstance(self.N, int) or self.N < 1:
            raise ValueError(f"RobustLMPC: argument 'N' must be a positive int, got {self.N!r}")
        if Wv.shape[0] ** self.N > 4096:
            raise ValueError(f"RobustLMPC: V^N = {Wv.shape[0]}^{self.N} scenario leaves is "
                             f"too many (at most 4096)")
        if self.X.dim != n or self.U.dim != B.shape[1]:
            raise ValueError(f"RobustLMPC: arguments 'X' and 'U' must have dimensions {n} and "
                             f"{B.shape[1]}, got {self.X.dim} and {self.U.dim}")
        object.__setattr__(self, "A", A.astype(float))
        object.__setattr__(self, "B", B.astype(float))
        object.__setattr__(self, "W_vertices", Wv)

    # --- sizes -------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def V(self) -> int:
        return self.W_vertices.shape[0]

    @property
    def num_nodes(self) -> int:
        """Input nodes (depths 0..N-1)."""
        return sum(self.V ** k for k in range(self.N))

    @property
    def num_leaves(self) -> int:
        return self.V ** self.N

    @property
    def num_terminal(self) -> int:
        """Copies of the terminal block (CS~ facets, Q~ pieces): V^(N-1) with `collapse`, else
        V^N."""
        return self.V ** (self.N - 1) if self.collapse else self.num_leaves

    def _offset(self, k: int) -> int:
        return sum(self.V ** j for j in range(k))

    # --- the condensed tree --------------------------------------------------------------
    @functools.cached_property
    def tree(self):
        """S[k] [V^k, n, n + N_u m], c[k] [V^k, n]: x_(k, i) = S[k][i] [x0; u] + c[k][i]."""
        n, m, V, N = self.n, self.m, self.V, self.N
        nu = self.num_nodes * m
        S, c = [np.zeros((1, n, n + nu))], [np.zeros((1, n))]
        S[0][0, :, :n] = np.eye(n)
        for k in range(N):
            Sk = np.einsum("ab,ibz->iaz", self.A, np.repeat(S[k], V, axis=0))
            ck = np.repeat(c[k], V, axis=0) @ self.A.T + np.tile(self.W_vertices, (V ** k, 1))
            for i in range(V ** k):
                col = n + (self._offset(k) + i) * m
                Sk[i * V:(i + 1) * V, :, col:col + m] += self.B
            S.append(Sk)
            c.append(ck)
        return S, c

    @functools.cached_property
    def predecessors(self):
        """S [V^(N-1), n, n + N_u m], c [V^(N-1), n]: y_i = A x_(N-1, i) + B u_(N-1, i) =
        S[i] [x0; u] + c[i], the leaf states before the last disturbance."""
        n, m, N = self.n, self.m, self.N
        S, c = self.tree
        Sy = np.einsum("ab,ibz->iaz", self.A, S[N - 1])
        for i in range(self.V ** (N - 1)):
            col = n + (self._offset(N - 1) + i) * m
            Sy[i, :, col:col + m] += self.B
        return Sy, c[N - 1] @ self.A.T

    def lp(self, terminal: PolyhedralTerminal, dtype=jnp.float64) -> QP:
        """The LP (6.12) for CS~, Q~ = `terminal` as a canonical `QP` (P = 0; rows 0..n-1 fix
        x_0, set to 0 here: `ftocp.with_initial_state(lp, x)`).

        With `collapse` the V leaves below a last input node, x_N = y + w_v, share one copy of
        the terminal block: for every v, H (y + w_v) <= h is H y <= h - max_v H w_v row by row,
        and max_v max_p (G_p (y + w_v) - g_p) = max_p (G_p y - g_p + max_v G_p w_v): y in
        CS~ (-) W and q >= Q~ (.+ w) at its worst. The same feasible set and optimum as the
        leaf form, with V times fewer terminal rows."""
        n, m, N, V = self.n, self.m, self.N, self.V
        S, c = self.tree
        Nu, L = self.num_nodes, self.num_terminal
        nz = n + Nu * m + 2 * Nu + L + 1
        iu, icx, icu, iq, it = n, n + Nu * m, n + Nu * m + Nu, n + Nu * m + 2 * Nu, nz - 1
        nxu = n + Nu * m
        blocks, lo, hi = [], [], []

        def add(M, a, b):
            blocks.append(M)
            lo.append(a)
            hi.append(b)

        # x_0 = x(t)
        M = np.zeros((n, nz))
        M[:, :n] = np.eye(n)
        add(M, np.zeros(n), np.zeros(n))
        # inputs in U at every node
        Gu, lu_, hu_ = _rows(self.U)
        for j in range(Nu):
            M = np.zeros((Gu.shape[0], nz))
            M[:, iu + j * m: iu + (j + 1) * m] = Gu
            add(M, lu_, hu_)
        # states in X at depths 0..N-1; stage-cost epigraphs c_x >= Yx x - gx
        Gx, lx_, hx_ = _rows(self.X)
        Yx, gx = np.asarray(self.cost_x.G, float), np.asarray(self.cost_x.g, float)
        Yu, gu = np.asarray(self.cost_u.G, float), np.asarray(self.cost_u.g, float)
        for k in range(N):
            for i in range(V ** k):
                node = self._offset(k) + i
                M = np.zeros((Gx.shape[0], nz))
                M[:, :nxu] = Gx @ S[k][i]
                off = Gx @ c[k][i]
                add(M, lx_ - off, hx_ - off)
                M = np.zeros((len(gx), nz))
                M[:, :nxu] = -Yx @ S[k][i]
                M[:, icx + node] = 1.0
                add(M, -gx + Yx @ c[k][i], np.full(len(gx), INF))
                M = np.zeros((len(gu), nz))
                M[:, iu + node * m: iu + (node + 1) * m] = -Yu
                M[:, icu + node] = 1.0
                add(M, -gu, np.full(len(gu), INF))
        # terminal block: x_N in CS~, q >= G x_N - g, t >= path cost + q, per leaf; or, with
        # `collapse`, per last input node for the worst last disturbance (exact, see `lp`)
        H, h = np.asarray(terminal.H, float), np.asarray(terminal.h, float)
        G, g = np.asarray(terminal.G, float), np.asarray(terminal.g, float)
        hm, gm = np.asarray(terminal.h_mask, bool), np.asarray(terminal.g_mask, bool)
        if self.collapse:
            Wv = self.W_vertices
            ST, cT = self.predecessors
            hW, gW = np.max(H @ Wv.T, axis=1), np.max(G @ Wv.T, axis=1)   # support of W
        else:
            ST, cT = S[N], c[N]
            hW, gW = np.zeros(len(h)), np.zeros(len(g))
        depth = N - 1 if self.collapse else N                            # of the block's node
        for i in range(self.num_terminal):
            M = np.zeros((len(h), nz))
            M[:, :nxu] = H @ ST[i]
            add(M, np.full(len(h), -INF), np.where(hm, h - hW - H @ cT[i], INF))
            M = np.zeros((len(g), nz))
            M[:, :nxu] = -G @ ST[i]
            M[:, iq + i] = 1.0
            add(M, np.where(gm, -g + gW + G @ cT[i], -INF), np.full(len(g), INF))
            M = np.zeros((1, nz))
            M[0, it] = 1.0
            M[0, iq + i] = -1.0
            for k in range(N):
                node = self._offset(k) + i // V ** (depth - k)
                M[0, icx + node] -= self.w_x
                M[0, icu + node] -= self.w_u
            add(M, np.zeros(1), np.full(1, INF))
        A = np.vstack(blocks)
        q = np.zeros(nz)
        q[it] = 1.0
        cast = lambda a: jnp.asarray(a, dtype)  # noqa: E731
        return QP(cast(np.zeros((nz, nz))), cast(q), cast(A), cast(np.concatenate(lo)),
                  cast(np.concatenate(hi)))

    # --- using the LP ------------------------------------------------------------------
    def first_input(self, z):
        """u_{t|t} (6.14) from a solution z [nz] -> [m]."""
        return z[self.n:self.n + self.m]

    def node_inputs(self, z):
        """All tree inputs [N_u, m] (node order: depth by depth, child = parent * V + v)."""
        return z[self.n:self.n + self.num_nodes * self.m].reshape(self.num_nodes, self.m)

    def policy(self, lp: QP, backend="clarabel"):
        """x [n] -> (u [m], RobustInfo): the LMPC law (6.14), pure (jit/vmap/scan). u is NaN
        when the LP's status is not `usable` (e.g. a state outside the domain (6.15))."""

        def pi(x):
            res = solve_qp(*with_initial_state(lp, x), backend=backend)
            u = jnp.where(usable(res.status), self.first_input(res.x), jnp.nan)
            return u, RobustInfo(res.status, res.obj)

        return pi

    def explore(self, lp: QP, direction, margin: float = 0.0
                ) -> tuple[np.ndarray, Status]:
        """(6.16): x_0 = argmax a'x over the domain (6.15) with a_perp x = 0 (Clarabel), moved
        `margin` back along -a (the argmax lies on the boundary of the domain, where a later
        LP of the closed loop may be solved only inaccurately). Returns (x_0 [n], status)."""
        n = self.n
        a = np.asarray(direction, dtype=float)
        if a.shape != (n,) or not np.linalg.norm(a) > 0:
            raise ValueError(f"explore: argument 'direction' must be a nonzero vector of "
                             f"length {n}, got {a!r}")
        import scipy.linalg

        perp = scipy.linalg.null_space(a[None])      # [n, n-1]
        A = np.asarray(lp.A).copy()
        E = np.vstack([perp.T, a[None]])             # rows: a_perp x = 0, a'x free
        A[:n] = 0.0
        A[:n, :n] = E
        l, u = np.asarray(lp.l).copy(), np.asarray(lp.u).copy()
        l[:n - 1], u[:n - 1] = 0.0, 0.0
        l[n - 1], u[n - 1] = -INF, INF
        q = np.zeros_like(np.asarray(lp.q))
        q[:n] = -a
        res = solve_qp(np.asarray(lp.P), q, A, l, u, backend="clarabel")
        if not usable(res.status):
            return np.full(n, np.nan), Status(int(res.status))
        x0 = np.asarray(res.x[:n]) - margin * a / np.linalg.norm(a)
        return x0, Status(int(res.status))
