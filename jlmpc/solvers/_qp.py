"""The canonical QP of the solver layer (OSQP's form), its shape checks and its row kinds.

    minimise    1/2 z' P z + q' z
    subject to  l <= A z <= u

with `P` symmetric positive semidefinite, `l[i] = u[i]` for an equality and +-inf (or
+-`INF`) for a missing side. An LP is the case `P = 0`. Every problem builder emits this form
and every solver accepts it. What makes the values invalid, and the checks: `_validate`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jlmpc.shapes import Arr, Float

#: Bounds at or beyond this magnitude are treated as infinite by every solver.
INF = 1e20

#: Row kinds (`row_kinds`): inequality, equality (l = u finite), free (both sides infinite).
ROW_INEQ, ROW_EQ, ROW_FREE = 0, 1, 2


class QP(NamedTuple):
    """A QP in canonical form; a pytree, so it can be built under `jit` and batched by `vmap`."""

    P: Float[Arr, "*batch nz nz"]
    q: Float[Arr, "*batch nz"]
    A: Float[Arr, "*batch nc nz"]
    l: Float[Arr, "*batch nc"]
    u: Float[Arr, "*batch nc"]

    @property
    def num_variables(self) -> int:
        return self.q.shape[-1]

    @property
    def num_constraints(self) -> int:
        return self.l.shape[-1]


# ----------------------------------------------------------------------------- shapes

_ARG_NDIM = {"P": 2, "q": 1, "A": 2, "l": 1, "u": 1, "x0": 1, "y0": 1}
_ARG_SHAPE = {"P": "(nz, nz)", "q": "(nz,)", "A": "(nc, nz)", "l": "(nc,)", "u": "(nc,)",
              "x0": "(nz,)", "y0": "(nc,)"}


def _shape_error(name: str, expected: str, got, where: str = "solve_qp") -> ValueError:
    return ValueError(f"{where}: argument {name!r} must have shape {expected}, got {tuple(got)}")


def validate_qp_shapes(P, q, A, l, u, where: str = "solve_qp") -> tuple[int, int]:
    """Checks the shapes of one (unbatched) QP; returns (nz, nc). Raises ValueError naming the
    argument, the expected and the received shape."""
    q_shape, l_shape = np.shape(q), np.shape(l)
    if len(q_shape) != 1:
        raise _shape_error("q", "(nz,)", q_shape, where)
    nz = q_shape[0]
    if np.shape(P) != (nz, nz):
        raise _shape_error("P", f"({nz}, {nz})", np.shape(P), where)
    if len(l_shape) != 1:
        raise _shape_error("l", "(nc,)", l_shape, where)
    nc = l_shape[0]
    if np.shape(A) != (nc, nz):
        raise _shape_error("A", f"({nc}, {nz})", np.shape(A), where)
    if np.shape(u) != (nc,):
        raise _shape_error("u", f"({nc},)", np.shape(u), where)
    return nz, nc


def parse_batch(args: dict, where: str = "solve_qp") -> tuple[dict, int | None]:
    """The one batch-axis parser of the solver layer.

    args: name -> array or None for names in P, q, A, l, u, x0, y0; each may carry ONE
    leading batch axis. Returns ({name: batch size} of the batched arguments, B or None) and
    raises ValueError naming the argument on a wrong rank or disagreeing batch sizes."""
    batch = {}
    for name, v in args.items():
        if v is None:
            continue
        nd = np.ndim(v)
        if nd == _ARG_NDIM[name] + 1:
            batch[name] = np.shape(v)[0]
        elif nd != _ARG_NDIM[name]:
            raise ValueError(f"{where}: argument {name!r} must have shape {_ARG_SHAPE[name]} "
                             f"(or with a leading batch axis), got {tuple(np.shape(v))}")
    sizes = set(batch.values())
    if len(sizes) > 1:
        raise ValueError(f"{where}: batch sizes differ between arguments: {batch}")
    return batch, (sizes.pop() if sizes else None)


# ----------------------------------------------------------------------------- rows

def clip_bounds(v, dt):
    """Bounds v as dtype dt with +-inf and everything beyond +-INF mapped to +-INF (jnp)."""
    v = jnp.asarray(v, dt)
    return jnp.clip(jnp.nan_to_num(v, nan=jnp.nan, posinf=INF, neginf=-INF), -INF, INF)


def row_kinds(l, u) -> np.ndarray:
    """ROW_INEQ, ROW_EQ (l = u finite) or ROW_FREE (both sides infinite) per row; numpy.
    l, u [nc] or [k, nc] (k problems: a row is an equality / free only if it is in all)."""
    l, u = np.atleast_2d(np.asarray(l, float)), np.atleast_2d(np.asarray(u, float))
    fl, fu = l > -INF, u < INF
    kind = np.full(l.shape[1], ROW_INEQ, np.int64)
    kind[(fl & fu & (l == u)).all(0)] = ROW_EQ
    kind[(~fl & ~fu).all(0)] = ROW_FREE
    return kind


def full_row_rank(E) -> bool:
    """Whether concrete E [me, nz] has full row rank (numpy, relative tolerance)."""
    E = np.asarray(E, np.float64)
    if E.shape[0] == 0 or E.shape[0] > E.shape[1]:
        return False
    s = np.linalg.svd(E, compute_uv=False)
    return bool(s[-1] > max(E.shape) * np.finfo(np.float64).eps * 1e3 * s[0])


def float_dtype(*arrays):
    """The floating result dtype of the arrays (the default float for integer input)."""
    dt = jnp.result_type(*arrays)
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.result_type(float)
