"""What makes a QP invalid, and the cheap tests for it: concrete data get a message naming the
argument (NumPy), traced data a flag folded into the status (`Status.INVALID_INPUT`, jnp).

A QP (P, q, A, l, u) in the canonical form (`_qp.QP`) is invalid when

* P, q or A has a NaN or +-inf entry, or l or u a NaN;
* a row has l > u, l = +inf or u = -inf (+-inf or beyond +-`INF`: bounds at or beyond `INF`
  are infinite, so l = `INF` is an infinite lower bound);
* P is not symmetric: max|P - P'| > tol * max|P_ij| (a SciPy sparse P with no entry below
  the diagonal stands for its upper triangle, as both host solvers read it);
* P is not positive semidefinite: P + tol * max|P_ij| * I has no Cholesky factor, i.e. the
  smallest eigenvalue of P is below -tol * max|P_ij| (up to round-off);

tol = max(1e-9, 100 eps) of P's dtype (1e-9 in float64, 1.2e-5 in float32), relative to the
largest entry of P (P = 0, an LP, is valid).

NumPy (concrete data): `p_error(P)` (square, finite, symmetric, PSD: a Cholesky per
connected block of P's sparsity pattern, none for a diagonal P; done once per P: at `init` /
`update` of a host state, once per `solve_qp` call), `a_error(A)` and `vector_error(q, l, u)`
(after the one vectorised test `vectors_ok`, the only per-solve cost on the host hot path)
return a message or None. jnp (traced data): `invalid_matrices(P, A)` (once per state, at
`init`: a few reductions and one Cholesky of P, skipped for a diagonal P; cheaper than the
set-up it guards: the ADMM's KKT factor, one of the interior point's ~50 factorisations)
and `invalid_vectors(q, l, u)` (per solve: a few reductions) return a bool.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.solvers._linalg.precision import highest
from jlmpc.solvers._qp import INF
from jlmpc.solvers._solution import Solution, Stats, Status

#: Relative tolerance of the symmetry and PSD tests (at least 100 eps of P's dtype).
RTOL = 1e-9

#: Above this block size the PSD error message omits the smallest eigenvalue (cost).
_EIG_REPORT_MAX = 1000

#: A dense P up to this size is factorised whole: one small Cholesky (~0.1 ms) costs less than
#: finding the blocks of its pattern (~0.8 ms: SciPy COO + connected components), e.g. per
#: subproblem of the SQP (jlmpc.nlp.sqp).
_DENSE_MAX = 64


def issparse(a) -> bool:
    """`scipy.sparse.issparse` without importing SciPy's sparse package (0.15 s at start-up,
    for a dense user who never needs it): nothing is a sparse matrix before it is imported."""
    sp = sys.modules.get("scipy.sparse")
    return sp is not None and sp.issparse(a)


def tolerance(dtype) -> float:
    """The relative tolerance of the symmetry and PSD tests for P of this dtype."""
    dt = np.dtype(dtype)
    eps = np.finfo(dt if np.issubdtype(dt, np.floating) else np.float64).eps
    return max(RTOL, 100.0 * float(eps))


# ----------------------------------------------------------------------------- NumPy

def _num(v) -> str:
    return repr(float(v))


def _entry(name, idx) -> str:
    return f"{name}[{', '.join(str(int(i)) for i in idx)}]"


def nonfinite_error(name, M, expected="finite numbers") -> str | None:
    """Message for the first NaN/inf of dense or sparse M, or None."""
    if issparse(M):
        import scipy.sparse as sp

        C = sp.coo_matrix(M)
        bad = ~np.isfinite(C.data)
        if not bad.any():
            return None
        k = int(np.argmax(bad))
        idx, v = (C.row[k], C.col[k]), C.data[k]
    else:
        M = np.asarray(M)
        bad = ~np.isfinite(M)
        if not bad.any():
            return None
        idx = np.argwhere(bad)[0]
        v = M[tuple(idx)]
    return f"argument {name!r} has {_entry(name, idx)} = {_num(v)}: expected {expected}"


def _as_symmetric(P, tol):
    """(P as a symmetric dense or sparse matrix, None) or (None, message)."""
    s = abs(P).max() if P.shape[0] else 0.0
    if issparse(P):
        import scipy.sparse as sp

        if sp.tril(P, -1).count_nonzero() == 0:   # upper triangle (OSQP's convention)
            U = sp.triu(P, format="csr")
            return (U + sp.triu(U, 1).T).tocsr(), None
        D = sp.coo_matrix(P - P.T)
        if D.nnz == 0 or abs(D.data).max() <= tol * s:
            return P.tocsr(), None
        k = int(np.argmax(abs(D.data)))
        i, j = int(D.row[k]), int(D.col[k])
        Pc = P.tocsr()
        a, b = Pc[i, j], Pc[j, i]
    else:
        D = np.abs(P - P.T)
        if D.size == 0 or D.max() <= tol * s:
            return P, None
        i, j = (int(v) for v in np.unravel_index(np.argmax(D), D.shape))
        a, b = P[i, j], P[j, i]
    return None, (f"argument 'P' must be symmetric: P[{i}, {j}] = {_num(a)} but P[{j}, {i}] = "
                  f"{_num(b)} (tolerance {tol:.3g} max|P_ij|)")


def _psd_message(lam: float | None, tol: float) -> str:
    got = "" if lam is None else f", got a smallest eigenvalue of {_num(lam)}"
    return (f"argument 'P' must be positive semidefinite (a convex objective): expected "
            f"eigenvalues >= -{tol:.3g} max|P_ij|{got}")


def _cholesky_error(blocks, scale, tol) -> str | None:
    """None if every block [k, b, b] (already divided by scale) + tol I has a Cholesky factor."""
    try:
        np.linalg.cholesky(blocks + tol * np.eye(blocks.shape[-1]))
        return None
    except np.linalg.LinAlgError:
        lam = None
        if blocks.shape[-1] <= _EIG_REPORT_MAX:
            lam = scale * float(np.linalg.eigvalsh(blocks).min())
        return _psd_message(lam, tol)


def _psd_error(S, tol) -> str | None:
    """None if symmetric S (dense or sparse) is PSD within tol (module docstring): the
    diagonal test, then one batched Cholesky per block size of the connected blocks of S's
    pattern (MPC costs: small blocks, or a diagonal and no factorisation at all); a dense S
    with more than 10% nonzeros, or of size <= `_DENSE_MAX`, is factorised whole."""
    n = S.shape[0]
    if n == 0:
        return None
    if not issparse(S) and (n <= _DENSE_MAX or np.count_nonzero(S) > 0.1 * n * n):
        scale = float(np.abs(S).max())
        if scale == 0.0:                   # P = 0 (an LP)
            return None
        d = np.diagonal(S)
        if d.min() < -tol * scale:
            i = int(np.argmin(d))
            return _psd_message(None, tol) + f", got P[{i}, {i}] = {_num(d[i])}"
        return _cholesky_error((S / scale)[None], scale, tol)
    import scipy.sparse as sp
    from scipy.sparse import csgraph

    C = sp.coo_matrix(S)
    nonzero = C.data != 0
    C = sp.coo_matrix((C.data[nonzero], (C.row[nonzero], C.col[nonzero])), shape=S.shape)
    if C.nnz == 0:
        return None
    scale = float(np.abs(C.data).max())
    d = np.asarray(C.diagonal(), np.float64)
    if d.min() < -tol * scale:
        i = int(np.argmin(d))
        return _psd_message(None, tol) + f", got P[{i}, {i}] = {_num(d[i])}"
    off = C.row != C.col
    if not off.any():                  # diagonal: the diagonal test decides
        return None
    G = sp.coo_matrix((np.ones(int(off.sum())), (C.row[off], C.col[off])), shape=S.shape)
    _, labels = csgraph.connected_components(G.tocsr(), directed=False)
    sizes = np.bincount(labels)
    order = np.argsort(labels, kind="stable")
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    pos = np.empty(n, np.int64)
    pos[order] = np.arange(n) - starts[labels[order]]   # rank inside its block
    for b in np.unique(sizes[sizes > 1]):
        comps = np.nonzero(sizes == b)[0]
        slot = np.full(sizes.size, -1, np.int64)
        slot[comps] = np.arange(comps.size)
        k = slot[labels[C.row]]
        keep = k >= 0
        blocks = np.zeros((comps.size, b, b))
        blocks[k[keep], pos[C.row[keep]], pos[C.col[keep]]] = C.data[keep] / scale
        msg = _cholesky_error(blocks, scale, tol)
        if msg:
            return msg
    return None


def p_error(P, dtype=None, psd: bool = True) -> str | None:
    """The first problem with P [nz, nz] (dense or SciPy sparse), or None: not square,
    non-finite, not symmetric, or (psd) not PSD, with the tolerance of `dtype` (default P's
    own; module docstring)."""
    if len(P.shape) != 2 or P.shape[0] != P.shape[1]:
        return f"argument 'P' must be square, got shape {tuple(P.shape)}"
    msg = nonfinite_error("P", P)
    if msg:
        return msg
    tol = tolerance(P.dtype if dtype is None else dtype)
    S, msg = _as_symmetric(P if issparse(P) else np.asarray(P, np.float64), tol)
    if msg or not psd:
        return msg
    return _psd_error(S, tol)


def a_error(A) -> str | None:
    """The first non-finite entry of A [nc, nz] (dense or SciPy sparse), or None."""
    return nonfinite_error("A", A)


def matrix_error(P, A, dtype=None) -> str | None:
    """`p_error(P, dtype)` or `a_error(A)`."""
    return p_error(P, dtype) or a_error(A)


def vectors_ok(q, l, u) -> bool:
    """The one cheap per-solve test of q [nz], l, u [nc] (any leading batch axes)."""
    return bool(np.isfinite(q).all() and ((l <= u) & (l < INF) & (u > -INF)).all())


def vector_error(q, l, u) -> str | None:
    """The first problem with q [nz], l, u [nc] (module docstring), or None."""
    q, l, u = np.asarray(q), np.asarray(l), np.asarray(u)
    if vectors_ok(q, l, u):
        return None
    msg = nonfinite_error("q", q)
    if msg:
        return msg
    for name, v, side in (("l", l, "-inf for a missing lower bound"),
                          ("u", u, "+inf for a missing upper bound")):
        if np.isnan(v).any():
            i = np.argwhere(np.isnan(v))[0]
            return f"argument {name!r} has {_entry(name, i)} = nan: expected a number ({side})"
    if (l >= INF).any():
        i = tuple(np.argwhere(l >= INF)[0])
        return (f"argument 'l' has {_entry('l', i)} = {_num(l[i])}: a lower bound must be "
                f"below +INF ({INF:g}); a row without a lower bound has l = -inf")
    if (u <= -INF).any():
        i = tuple(np.argwhere(u <= -INF)[0])
        return (f"argument 'u' has {_entry('u', i)} = {_num(u[i])}: an upper bound must be "
                f"above -INF (-{INF:g}); a row without an upper bound has u = +inf")
    i = tuple(np.argwhere(l > u)[0])
    return (f"arguments 'l' and 'u' have {_entry('l', i)} = {_num(l[i])} > {_entry('u', i)} = "
            f"{_num(u[i])}: each lower bound must not exceed its upper bound (l <= u)")


def raise_if(msg: str | None, where: str, problem: int | None = None) -> None:
    """ValueError `where: [problem b of the batch: ]msg` when msg is not None."""
    if msg is not None:
        batch = "" if problem is None else f"problem {problem} of the batch: "
        raise ValueError(f"{where}: {batch}{msg}")


def invalid_solution(nz: int, nc: int) -> Solution:
    """The host solvers' result for an invalid problem (NumPy; never solved)."""
    return Solution(np.full(nz, np.nan), np.full(nc, np.nan), np.nan,
                    int(Status.INVALID_INPUT), Stats(0, np.nan, np.nan, np.nan))


# ----------------------------------------------------------------------------- jnp

def invalid_vectors(q, l, u):
    """bool []: q [nz], l, u [nc] invalid (one problem; jnp, traceable)."""
    return ~(jnp.all(jnp.isfinite(q)) & jnp.all((l <= u) & (l < INF) & (u > -INF)))


def _cholesky_ok(Pn, tol):
    """bool []: Pn + tol I has a Cholesky factor (jnp: NaN entries where it has none)."""
    L = jnp.linalg.cholesky(Pn + tol * jnp.eye(Pn.shape[0], dtype=Pn.dtype))
    return jnp.all(jnp.isfinite(L))


@highest
def invalid_matrices(P, A):
    """bool []: P [nz, nz], A [nc, nz] invalid (module docstring; jnp, traceable): the same
    tests as for concrete data, P's PSD test as one Cholesky of P / max|P_ij| + tol I
    (skipped by a `cond` when P is diagonal)."""
    P, A = jax.lax.stop_gradient(P), jax.lax.stop_gradient(A)
    tol = tolerance(P.dtype)
    finite = jnp.all(jnp.isfinite(P)) & jnp.all(jnp.isfinite(A))
    Pf = jnp.where(jnp.isfinite(P), P, 0.0)
    s = jnp.max(jnp.abs(Pf), initial=0.0)
    Pn = Pf / jnp.where(s > 0, s, 1.0)
    sym = jnp.max(jnp.abs(Pn - Pn.T), initial=0.0) <= tol
    ok = finite & sym & jnp.all(jnp.diag(Pn) >= -tol)
    if P.shape[0] == 0:
        return ~ok
    coupled = jnp.any((Pn != 0) & ~jnp.eye(P.shape[0], dtype=bool))
    psd = jax.lax.cond(coupled, lambda M: _cholesky_ok(M, tol), lambda M: jnp.array(True), Pn)
    return ~(ok & psd)


def benign(bad, *vs):
    """vs (q, l, u, warm starts; [n] or [B, n] for bad [] or [B]) with a bad problem's rows
    zeroed: q = 0, l = u = 0 is solved by z = 0 at once, so an invalid problem costs no
    iterations and poisons no batch (its result is discarded by `mark_invalid`)."""
    def zero(v):
        b = jnp.reshape(bad, bad.shape + (1,) * (v.ndim - bad.ndim))
        return jnp.where(b, jnp.zeros_like(v), v)

    return tuple(zero(v) for v in vs)


def benign_matrices(bad, P, A):
    """P, A of an invalid state replaced by finite ones (P = I where P is invalid, A's
    non-finite entries 0): the solves then cost little; their results are discarded."""
    P = jnp.where(bad, jnp.eye(P.shape[0], dtype=P.dtype), P)
    return P, jnp.where(jnp.isfinite(A), A, 0.0)


def valid_calibration(Q, L, U):
    """Calibration problems Q [k, nz], L, U [k, nc] with the invalid ones replaced by the first
    valid one (by zeros if none is), so one bad problem does not set rho or the row kinds."""
    bad = jax.vmap(invalid_vectors)(Q, L, U)
    first = jnp.argmin(bad)
    none = jnp.all(bad)

    def fix(V):
        rep = jnp.where(none, jnp.zeros_like(V[first]), V[first])
        return jnp.where(bad[:, None], rep[None], V)

    return fix(Q), fix(L), fix(U)


def mark_invalid(sol: Solution, bad) -> Solution:
    """sol with status INVALID_INPUT, x, y, obj NaN, iterations 0 and NaN residuals where
    `bad` (bool [] or [B], jnp)."""
    nan = jnp.asarray(jnp.nan, sol.x.dtype)
    bx = bad[..., None]
    st = sol.stats
    stats = Stats(jnp.where(bad, 0, st.iterations), jnp.where(bad, nan, st.prim_res),
                  jnp.where(bad, nan, st.dual_res), jnp.where(bad, nan, st.gap))
    return Solution(jnp.where(bx, nan, sol.x), jnp.where(bx, nan, sol.y),
                    jnp.where(bad, nan, sol.obj),
                    jnp.where(bad, jnp.int32(Status.INVALID_INPUT), sol.status), stats)
