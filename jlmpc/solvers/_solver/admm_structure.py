"""The ADMM's view of a QP's sparsity: the static structure (`QPStructure`, read from concrete
P and A by `detect_structure`), the scaled matrices in structured form (`Mats`) with their
matrix-vector products, and the factor of the ADMM's x-update matrix (`kkt_factor`).

Structure. Rows of A with exactly one nonzero ("bound rows", OSQP-style boxes such as
lambda >= 0) are stored as a value and a column index; the other rows ("general rows") as a
dense block. Variables whose column of P is diagonal and which have a bound row are
"eliminated" (the terminal-hull multipliers lambda, and any diagonally weighted boxed
state/input). With the variables ordered [kept (n1) | eliminated (n2)] and the rows
[general (mg) | bound (mb)], the ADMM matrix

    M = P + sigma I + A' R A = [[H1, 0], [0, D2]] + Ag' Rg Ag,   Ag = [C | B]

is solved through the small SPD matrices  W~ = I + s B D2^-1 B' s  [mg, mg] (s = Rg^1/2)
and  S1 = H1 + C' s W~^-1 s C  [n1, n1], so one iteration costs O(n1^2 + mg^2 + mg nz + mb),
never O(K^2) in the number K of eliminated variables. Every product here also takes a
trailing batch axis (the batch-last layout of `run_compacted`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve

from jlmpc.solvers._qp import ROW_EQ, full_row_rank, row_kinds


@dataclass(frozen=True)
class QPStructure:
    """Static sparsity structure (hashable; safe as a jit static argument).

    var_perm: variable order [kept | eliminated]; row_perm: row order [general | bound];
    bound_cols: for each bound row (in row_perm order), its column in the permuted variable
    order; n1: number of kept variables; mg: number of general rows; row_kind: per original
    row 0 inequality / 1 equality / 2 free, or None to classify from l, u when factorising;
    normal_pairs: for the interior point, the structurally nonzero entries (p <= q) of A'A as
    ((p, ...), (q, ...)), or None for the dense normal matrix (`ipm.normal_pairs`).
    """

    nz: int
    nc: int
    var_perm: tuple
    row_perm: tuple
    bound_cols: tuple
    n1: int
    mg: int
    row_kind: tuple | None = None
    eq_full_rank: bool = False
    normal_pairs: tuple | None = None

    @classmethod
    def dense(cls, nz: int, nc: int) -> QPStructure:
        """No structure assumed: all rows general, all variables kept (always correct)."""
        return cls(nz, nc, tuple(range(nz)), tuple(range(nc)), (), nz, nc, None)

    @property
    def n2(self) -> int:
        return self.nz - self.n1

    @property
    def mb(self) -> int:
        return self.nc - self.mg


def dense_structure(nz: int, nc: int) -> QPStructure:
    """No structure assumed: all rows general, all variables kept (always correct)."""
    return QPStructure.dense(nz, nc)


def detect_structure(P, A, l=None, u=None) -> QPStructure:
    """Reads the structure from concrete P [nz, nz], A [nc, nz] (and optionally l, u [nc],
    which fix the row kinds used by the rho rule). The result holds only for problems with the
    same sparsity pattern (values may differ).

    Layout (gather/scatter-free under vmap): variables are ordered [kept without a bound row
    | kept with one | eliminated], and the bound rows (one per bounded variable; a second
    bound row on the same variable is treated as a general row) follow the bounded variables
    in order, so bound row i acts on variable nz - mb + i: products with the bound block are
    elementwise on a slice."""
    P, A = np.asarray(P), np.asarray(A)
    nz, nc = P.shape[0], A.shape[0]
    nnz_row = (A != 0).sum(axis=1)
    row_col = {}
    general = []
    for i in range(nc):
        if nnz_row[i] == 1:
            c = int(np.nonzero(A[i])[0][0])
            if c not in row_col:
                row_col[c] = i
                continue
        general.append(i)
    offdiag = (P != 0) & ~np.eye(nz, dtype=bool)
    diag_col = ~offdiag.any(axis=0)
    has_bound = np.zeros(nz, bool)
    has_bound[list(row_col)] = True
    elim = diag_col & has_bound
    keep_nb = np.nonzero(~elim & ~has_bound)[0]
    keep_b = np.nonzero(~elim & has_bound)[0]
    elim_i = np.nonzero(elim)[0]
    var_perm = np.concatenate([keep_nb, keep_b, elim_i]).astype(np.int64)
    bound_vars = np.concatenate([keep_b, elim_i]).astype(np.int64)
    bound = [row_col[int(j)] for j in bound_vars]
    mb = len(bound)
    kinds = None if l is None or u is None else tuple(int(k) for k in row_kinds(l, u))
    eq = [] if kinds is None else [i for i, k in enumerate(kinds) if k == ROW_EQ]
    return QPStructure(nz, nc, tuple(int(i) for i in var_perm),
                       tuple(int(i) for i in np.concatenate([general, bound]).astype(np.int64)),
                       tuple(range(nz - mb, nz)), len(keep_nb) + len(keep_b), len(general),
                       kinds, bool(eq) and full_row_rank(A[eq]))


def _bound_slice(st: QPStructure):
    """The bound rows act on the last mb variables in order (detect_structure's layout)."""
    return st.bound_cols == tuple(range(st.nz - st.mb, st.nz))


# ----------------------------------------------------------------------------- matrices

class Mats(NamedTuple):
    """Scaled problem matrices in permuted structured form.

    P11 [n1, n1], p2 [n2] (diagonal of P on eliminated variables), Ag [mg, nz] (= [C | B]),
    ab [mb] (values of the bound rows)."""

    P11: object
    p2: object
    Ag: object
    ab: object


def to_mats(Pp, Ap, st: QPStructure) -> Mats:
    """Pp, Ap: scaled and already permuted dense P [nz, nz], A [nc, nz]."""
    n1, mg = st.n1, st.mg
    bc = np.asarray(st.bound_cols, np.int64)
    ab = Ap[mg + np.arange(st.mb), bc] if st.mb else jnp.zeros((0,), Ap.dtype)
    return Mats(Pp[:n1, :n1], jnp.diagonal(Pp)[n1:], Ap[:mg], ab)


def col(v, like):
    """v [n] shaped to broadcast against like [n, ...] (problems along trailing axes: the
    batch-last layout of `_admm_batched`; a no-op for single problems)."""
    return jnp.reshape(v, jnp.shape(v) + (1,) * (jnp.ndim(like) - 1))


def p_mul(m: Mats, x, st: QPStructure):
    """P x for x [nz] or [nz, B] (every matvec here also takes a trailing batch axis)."""
    n1 = st.n1
    parts = []
    if n1:
        parts.append(m.P11 @ x[:n1])
    if st.n2:
        parts.append(col(m.p2, x) * x[n1:])
    return jnp.concatenate(parts)


def a_mul(m: Mats, x, st: QPStructure):
    parts = []
    if st.mg:
        parts.append(m.Ag @ x)
    if st.mb:
        xb = x[st.nz - st.mb:] if _bound_slice(st) else x[np.asarray(st.bound_cols, np.int64)]
        parts.append(col(m.ab, x) * xb)
    return jnp.concatenate(parts) if parts else jnp.zeros((0,) + x.shape[1:], x.dtype)


def at_mul(m: Mats, y, st: QPStructure):
    out = jnp.zeros((st.nz,) + y.shape[1:], y.dtype)
    if st.mg:
        out = out + m.Ag.T @ y[:st.mg]
    if st.mb:
        out = out + _bound_scatter(col(m.ab, y) * y[st.mg:], st)
    return out


def _bound_scatter(v, st: QPStructure):
    """v [mb] (per bound row) -> [nz] on the rows' variables (a pad, not a scatter, in the
    detect_structure layout)."""
    rest = v.shape[1:]
    if _bound_slice(st):
        return jnp.concatenate([jnp.zeros((st.nz - st.mb,) + rest, v.dtype), v])
    return jnp.zeros((st.nz,) + rest, v.dtype).at[np.asarray(st.bound_cols, np.int64)].add(v)


def bound_diag(m: Mats, w, st: QPStructure):
    """diag(Ab' diag(w_b) Ab) [nz] for row weights w [nc]."""
    if st.mb:
        return _bound_scatter(w[st.mg:] * m.ab ** 2, st)
    return jnp.zeros((st.nz,), m.ab.dtype)


# ----------------------------------------------------------------------------- KKT factor

class KKTFactor(NamedTuple):
    """Factor of M = P + sigma I + A' diag(w) A (w >= 0 allowed, zero rows drop out).

    L1 [n1, n1] Cholesky of S1, Lw [mg, mg] Cholesky of W~ (identity-sized dummies when a
    block is absent), d2 [n2], s [mg] = sqrt(w_general)."""

    L1: object
    Lw: object
    d2: object
    s: object


def kkt_factor(m: Mats, sigma, w, st: QPStructure) -> KKTFactor:
    n1, mg = st.n1, st.mg
    dt = m.Ag.dtype
    bd = bound_diag(m, w, st)
    s = jnp.sqrt(w[:mg])
    d2 = m.p2 + sigma + bd[n1:]
    C, B = m.Ag[:, :n1], m.Ag[:, n1:]
    sC = s[:, None] * C
    if st.n2 and mg:
        sB = s[:, None] * B
        Wt = jnp.eye(mg, dtype=dt) + (sB / d2[None, :]) @ sB.T
        Lw = jnp.linalg.cholesky(Wt)
    else:
        Lw = jnp.eye(mg, dtype=dt)
    if n1:
        S1 = m.P11 + jnp.diag(sigma + bd[:n1])
        if mg:
            Z = cho_solve((Lw, True), sC) if st.n2 else sC
            S1 = S1 + sC.T @ Z
        S1 = 0.5 * (S1 + S1.T)
        L1 = jnp.linalg.cholesky(S1)
    else:
        L1 = jnp.zeros((0, 0), dt)
    return KKTFactor(L1, Lw, d2, s)


def kkt_solve(m: Mats, f: KKTFactor, r, st: QPStructure):
    """Solves M x = r with the factor (see the module docstring)."""
    n1, n2, mg = st.n1, st.n2, st.mg
    C, B = m.Ag[:, :n1], m.Ag[:, n1:]
    r1, r2 = r[:n1], r[n1:]

    def winv(v):  # W^-1 v = s W~^-1 s v
        return f.s * cho_solve((f.Lw, True), f.s * v) if n2 else f.s * (f.s * v)

    if n2 and mg:
        t = B @ (r2 / f.d2)
    else:
        t = jnp.zeros((mg,), r.dtype)
    parts = []
    if n1:
        rhs1 = r1 - C.T @ winv(t) if (mg and n2) else r1
        x1 = cho_solve((f.L1, True), rhs1)
        parts.append(x1)
        Cx1 = C @ x1 if mg else t
    else:
        Cx1 = jnp.zeros((mg,), r.dtype)
    if n2:
        nu = winv(Cx1 + t) if mg else jnp.zeros((0,), r.dtype)
        x2 = (r2 - (B.T @ nu if mg else 0.0)) / f.d2
        parts.append(x2)
    return jnp.concatenate(parts)
