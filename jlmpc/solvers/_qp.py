"""The canonical QP of the solver bridge (OSQP's form).

    minimise    1/2 z' P z + q' z
    subject to  l <= A z <= u

with `P` symmetric positive semidefinite, `l[i] = u[i]` for an equality and +-inf (or
+-`INF`) for a missing side. An LP is the case `P = 0`. Every problem builder emits this form
and every backend accepts it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: Bounds at or beyond this magnitude are treated as infinite by every backend.
INF = 1e20


class QP(NamedTuple):
    """A QP in canonical form; a pytree, so it can be built under `jit` and batched by `vmap`.

    Shapes: P [nz, nz], q [nz], A [nc, nz], l [nc], u [nc].
    """

    P: object
    q: object
    A: object
    l: object
    u: object

    @property
    def num_variables(self) -> int:
        return self.q.shape[-1]

    @property
    def num_constraints(self) -> int:
        return self.l.shape[-1]


class QPResult(NamedTuple):
    """Result of a solve: primal `x` [nz], dual `y` [nc] (OSQP sign convention: y > 0 where
    the upper bound is active, y < 0 where the lower bound is), objective `obj`, `status`
    (a `Status` code) and `iterations`. Under `vmap` every field gains a leading batch axis.
    """

    x: object
    y: object
    obj: object
    status: object
    iterations: object


def _shape_error(name: str, expected: str, got) -> ValueError:
    return ValueError(f"solve_qp: argument {name!r} must have shape {expected}, got {tuple(got)}")


def validate_qp_shapes(P, q, A, l, u) -> tuple[int, int]:
    """Checks the shapes of one (unbatched) QP; returns (nz, nc). Raises ValueError naming the
    argument, the expected and the received shape."""
    q_shape, l_shape = np.shape(q), np.shape(l)
    if len(q_shape) != 1:
        raise _shape_error("q", "(nz,)", q_shape)
    nz = q_shape[0]
    if np.shape(P) != (nz, nz):
        raise _shape_error("P", f"({nz}, {nz})", np.shape(P))
    if len(l_shape) != 1:
        raise _shape_error("l", "(nc,)", l_shape)
    nc = l_shape[0]
    if np.shape(A) != (nc, nz):
        raise _shape_error("A", f"({nc}, {nz})", np.shape(A))
    if np.shape(u) != (nc,):
        raise _shape_error("u", f"({nc},)", np.shape(u))
    return nz, nc


def check_qp_values(P, l, u) -> None:
    """Value checks done on concrete (numpy) data: P symmetric PSD, l <= u, no NaN."""
    P = np.asarray(P, dtype=float)
    l, u = np.asarray(l, dtype=float), np.asarray(u, dtype=float)
    for name, arr in (("P", P), ("l", l), ("u", u)):
        if np.isnan(arr).any():
            raise ValueError(f"solve_qp: argument {name!r} contains NaN")
    if not np.isfinite(P).all():
        raise ValueError("solve_qp: argument 'P' must be finite")
    if not np.allclose(P, P.T, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(P).max(initial=0.0))):
        raise ValueError("solve_qp: argument 'P' must be symmetric")
    if P.size:
        lam_min = np.linalg.eigvalsh(P).min()
        scale = max(1.0, np.abs(P).max())
        if lam_min < -1e-9 * scale:
            raise ValueError(
                f"solve_qp: argument 'P' must be positive semidefinite, smallest eigenvalue "
                f"{lam_min:.3g}")
    bad = np.nonzero(l > u)[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"solve_qp: arguments 'l' and 'u' must satisfy l <= u, but l[{i}] = {l[i]:.6g} > "
            f"u[{i}] = {u[i]:.6g}")
