"""The data-based policy (10.8)-(10.10) precomputed: Q^M as the max of the lower facets of the
lifted data (x_k, J_k) and lambda* as barycentric coordinates in the facet that attains it.

Q^M is the lower convex envelope of the data over CS^M (the dual of (10.8), `_policy.py`), a
piecewise-affine function whose pieces are the lower facets of conv{(x_k, J_k)}: on CS^M,
Q^M(x) = max_f (G_f x - g_f), and an optimal lambda* of (10.8) is the barycentric coordinates
of x in the n + 1 stored states spanning the maximising facet (a simplex of qhull's
triangulation). The facets are computed once on the host (scipy's qhull); evaluating a batch
of states is then a matrix product, an argmax and one small linear map per state: the fast
batched path for fixed data (a policy whose data change every step, as the local policy
(10.11), uses the LP instead). States outside CS^M (the hull's H-form, `tol`) are
PRIMAL_INFEASIBLE, with u NaN and value +inf, as the LP path returns them.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jlmpc.databased._data import PolicyData
from jlmpc.databased._policy import DataStep
from jlmpc.shapes import Arr, Float, Int
from jlmpc.solvers import Status
from jlmpc.terminals import lower_facets


class Envelope(NamedTuple):
    """F lower facets: G [F, n], g [F] (Q^M(x) = max_f G_f x - g_f on CS^M); per facet the
    map from (x, 1) to the barycentric coordinates of its n + 1 stored states, B [F, n+1, n+1],
    their inputs U [F, n+1, m] and sample indices vertex [F, n+1]; CS^M = {x: H x <= h}
    (H [c, n], h [c])."""

    G: Float[Arr, "F n"]
    g: Float[Arr, " F"]
    B: Float[Arr, "F n1 n1"]
    U: Float[Arr, "F n1 m"]
    vertex: Int[Arr, "F n1"]
    H: Float[Arr, "c n"]
    h: Float[Arr, " c"]


def envelope(data: PolicyData, tol: float = 1e-9) -> Envelope:
    """The lower facets of the lifted stored samples (host, qhull). The samples' states must
    span R^n (a full-dimensional CS^M); raises ValueError otherwise."""
    mask = np.asarray(data.mask, bool)
    X, J, U = (np.asarray(v, float)[mask] for v in (data.x, data.cost, data.u))
    K, n = X.shape
    G, g, simp = lower_facets(X, J, tol, where="envelope")   # simp [F, n+1]: sample indices
    from scipy.spatial import ConvexHull, QhullError

    try:
        cs = ConvexHull(X)
    except QhullError as e:
        raise ValueError(f"envelope: qhull failed on the stored states ({str(e)[:200]}); they "
                         f"must span R^{n}") from e
    M = np.concatenate([np.transpose(X[simp], (0, 2, 1)), np.ones((len(simp), 1, n + 1))],
                       axis=1)              # [F, n+1, n+1]: columns (x_v, 1)
    B = np.linalg.inv(M)
    idx = np.nonzero(mask)[0][simp]
    return Envelope(G, g, B, U[simp], idx, cs.equations[:, :n], -cs.equations[:, n])


def envelope_policy(env: Envelope, X: Float[Arr, "B n"], tol: float = 1e-9) -> DataStep:
    """(10.8)-(10.10) at B states X [B, n] from the precomputed facets: pure jnp (jit, vmap).
    lam [B, n+1] holds the barycentric coordinates of the maximising facet's states
    (`env.vertex[facet]`), not the K-vector of the LP path."""
    X = jnp.asarray(X)
    r = X @ jnp.asarray(env.G, X.dtype).T - jnp.asarray(env.g, X.dtype)[None, :]   # [B, F]
    f = jnp.argmax(r, axis=-1)
    value = jnp.take_along_axis(r, f[:, None], axis=-1)[:, 0]
    inside = jnp.all(X @ jnp.asarray(env.H, X.dtype).T
                     <= (jnp.asarray(env.h, X.dtype) + tol)[None, :], axis=-1)
    xh = jnp.concatenate([X, jnp.ones(X.shape[:-1] + (1,), X.dtype)], axis=-1)
    lam = jnp.einsum("bij,bj->bi", jnp.asarray(env.B, X.dtype)[f], xh)     # [B, n+1]
    u = jnp.einsum("bi,bim->bm", lam, jnp.asarray(env.U, X.dtype)[f])
    status = jnp.where(inside, int(Status.SOLVED), int(Status.PRIMAL_INFEASIBLE))
    return DataStep(jnp.where(inside[:, None], u, jnp.nan), jnp.where(inside, value, jnp.inf),
                    lam, status.astype(jnp.int32), jnp.where(inside, 0.0, jnp.inf))
