"""The FTOCP (4.19) condensed: the states eliminated through the dynamics (NumPy, host-side).

With x_0 = x(t) and x_{k+1} = A x_k + B u_k (4.19b-c), every predicted state is affine in the
stacked inputs u = [u_0, ..., u_{N-1}]:

    x_k = Phi_k x(t) + Gam_k u,     Phi_k = A^k,  Gam_k = [A^{k-1} B, ..., A B, B, 0, ..., 0]

so the stage costs sum_{k<N} h(x_k, u_k) (4.19a) are 1/2 u'H u + (F x(t) + f)'u + const(x(t))
and the state and input sets of (4.19d) are rows C u <= d - D x(t). What is left is the
terminal block (4.19e) and its cost, whose rows act on x_N = Phi_N x(t) + Gam_N u. The
solutions are those of the full QP of `jlmpc.ftocp.build_ftocp` (the same problem in fewer
variables: N m instead of n (N + 1) + m N).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jlmpc.sets import host_rows


class Condensed(NamedTuple):
    """Stage costs and the state/input rows of (4.19) in the inputs u [N m] alone.

    Phi [N+1, n, n], Gam [N+1, n, N m]: x_k = Phi_k x0 + Gam_k u.
    H [N m, N m], F [N m, n], f [N m]: sum_{k<N} h(x_k, u_k) = 1/2 u'Hu + (F x0 + f)'u + c(x0).
    C [r, N m], D [r, n], d [r]: the state rows (k = 1..N-1) and input rows, C u <= d - D x0
    (one-sided; infinite bounds dropped).
    K0 [n, n], k0 [n]: c(x0) = x0'K0 x0 + k0'x0, the part of the stage costs that `build_ftocp`'s
    objective keeps (it drops x_ref'Q x_ref + u_ref'R u_ref per stage)."""

    Phi: np.ndarray
    Gam: np.ndarray
    H: np.ndarray
    F: np.ndarray
    f: np.ndarray
    C: np.ndarray
    D: np.ndarray
    d: np.ndarray
    K0: np.ndarray
    k0: np.ndarray

    def states(self, x0, u) -> np.ndarray:
        """The predicted states [N+1, n] from x0 [n] and u [N m]."""
        return self.Phi @ x0 + self.Gam @ u

    def objective(self, x0, u) -> float:
        """sum_{k<N} h(x_k, u_k) without the constants x_ref'Q x_ref + u_ref'R u_ref."""
        return float(0.5 * u @ self.H @ u + (self.F @ x0 + self.f) @ u + x0 @ self.K0 @ x0
                     + self.k0 @ x0)


def _one_sided(G, lo, hi, S):
    """Rows lo <= G v + S x0 <= hi as [G; -G] v <= [hi; -lo] - [S; -S] x0, finite bounds only."""
    M = np.concatenate([G, -G])
    b = np.concatenate([hi, -lo])
    X = np.concatenate([S, -S])
    keep = np.isfinite(b)
    return M[keep], X[keep], b[keep]


def condense(system, cost, state_set, input_set, N: int) -> Condensed:
    """(4.19a-d) in the inputs only (module docstring): the dynamics x+ = A x + B u, the
    stage cost h = (x - x_ref)'Q(x - x_ref) + (u - u_ref)'R(u - u_ref), X on x_1..x_{N-1}
    (x_0 is given, x_N is in the terminal set) and U on u_0..u_{N-1}, as in `build_ftocp`."""
    A, B = (np.asarray(a, np.float64) for a in (system.A, system.B))
    Q, R = (np.asarray(a, np.float64) for a in (cost.Q, cost.R))
    x_ref, u_ref = (np.asarray(a, np.float64) for a in (cost.x_ref, cost.u_ref))
    n, m = B.shape
    nu = N * m
    Phi = np.empty((N + 1, n, n))
    Phi[0] = np.eye(n)
    for k in range(N):
        Phi[k + 1] = A @ Phi[k]
    Gam = np.zeros((N + 1, n, nu))
    for k in range(N):                       # x_{k+1} = A x_k + B u_k
        Gam[k + 1] = A @ Gam[k]
        Gam[k + 1][:, k * m:(k + 1) * m] = B
    H = 2 * np.einsum("kia,ij,kjb->ab", Gam[:N], Q, Gam[:N]) + 2 * np.kron(np.eye(N), R)
    F = 2 * np.einsum("kia,ij,kjb->ab", Gam[:N], Q, Phi[:N])
    f = -2 * np.einsum("kia,ij,j->a", Gam[:N], Q, x_ref) - 2 * np.tile(R @ u_ref, N)
    rows = []
    Gx, lox, hix = (np.asarray(a, np.float64) for a in host_rows(state_set))
    for k in range(1, N):
        rows.append(_one_sided(Gx @ Gam[k], lox, hix, Gx @ Phi[k]))
    Gu, lou, hiu = (np.asarray(a, np.float64) for a in host_rows(input_set))
    for k in range(N):
        E = np.zeros((Gu.shape[0], nu))
        E[:, k * m:(k + 1) * m] = Gu
        rows.append(_one_sided(E, lou, hiu, np.zeros((Gu.shape[0], n))))
    C, D, d = (np.concatenate(parts) for parts in zip(*rows))
    K0 = np.einsum("kia,ij,kjb->ab", Phi[:N], Q, Phi[:N])
    k0 = -2 * np.einsum("kia,ij,j->a", Phi[:N], Q, x_ref)
    return Condensed(Phi, Gam, H, F, f, C, D, d, K0, k0)
