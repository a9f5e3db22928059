"""Sensitivity of the robust closed loops of Chapter 6 (issue 17): the gradient of the realised
iteration cost with respect to the disturbance bound and the initial state, through the LP
(6.12) solved by a JAX solver (implicit KKT adjoint, `jlmpc.solvers.ImplicitKKT`).

What is differentiated. At one iteration j, with CS~^{j-1}, Q~^{j-1} (the terminal), the goal
set O and the stage cost h = w_x |x|_O + w_u |u|_KO held fixed, and W(wbar) = wbar W_1 (W_1 the
disturbance set of bound 1, e.g. the unit box), loop i of R is

    x_{t+1} = A x_t + B u_t + wbar xi_{i,t},   u_t = the first input (6.14) of the LP
                                               (6.12) on the vertices of W(wbar),
    J_i(wbar, x_0) = sum_{t<T} h(x_t, u_t)     (the realised cost (6.21) over a fixed T steps),

with the unit samples xi [R, T, n] fixed (common random numbers). wbar enters twice: in the
realised disturbances and in the LP's bounds (the tree's state offsets are linear in the
vertices, so l(wbar) = l_0 + wbar dl, u(wbar) = u_0 + wbar du exactly; `BoundLP`). J_i is
piecewise smooth: its kinks are changes of the LP's active set and of the max-affine piece of h.

Validity (the semantics of the closed-loop gradient API): a loop with any LP status that is not
`usable` is invalid; its cost and gradients are set to zero and it is counted (`valid`,
`n_valid`), never averaged in. Means are over valid loops.

The LP (6.12) is degenerate: only the worst path is pinned down, so after the first steps the
optimal first input is often not unique and the closed loop follows whichever point of the
optimal face the solver returns (the interior point: near the analytic centre). The implicit
adjoint differentiates the solution on the solver's active set (a minimum-norm-like element
where the KKT matrix is singular), not the interior point's path through the face, so the
gradient and finite differences can disagree there. `regularisation = rho > 0` adds
rho/2 |z|^2 over every variable but x_0, which makes the solution unique (a QP; the loop's
cost moves by O(rho)) and the gradient the derivative of the loop that is run (docs/ROBUST.md).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.ftocp import with_initial_state
from jlmpc.robust.iteration import RobustProblem
from jlmpc.shapes import Arr, Bool, Float, Int
from jlmpc.solvers import ADMM, INF, IPM, QP, EqualityEliminated, solve_qp, usable
from jlmpc.terminals import MaxAffine, PolyhedralTerminal

#: Backends through which `loop_cost` is differentiable (the JAX solvers: ImplicitKKT).
_DIFFERENTIABLE_BACKENDS = ("jax-ipm", "jax")


class BoundLP(NamedTuple):
    """The LP (6.12) as an affine function of the disturbance bound: `lp` at wbar = 0 (rows
    0..n-1 fix x_0, set per step), l(wbar) = lp.l + wbar dl, u(wbar) = lp.u + wbar du (dl, du
    zero on infinite bounds)."""

    lp: QP
    dl: Float[Arr, " nc"]
    du: Float[Arr, " nc"]

    def at(self, wbar) -> QP:
        """The LP for the bound wbar [] (traceable)."""
        return self.lp._replace(l=self.lp.l + wbar * self.dl, u=self.lp.u + wbar * self.du)


class LoopModel(NamedTuple):
    """The arrays of a robust closed loop (a pytree: a jit argument): A [n, n], B [n, m], the
    stage cost's pieces (|.|_O, |.|_KO as `MaxAffine`) and weights, and the LP (`BoundLP`)."""

    A: Float[Arr, "n n"]
    B: Float[Arr, "n m"]
    cost_x: MaxAffine
    cost_u: MaxAffine
    w_x: Float[Arr, ""]
    w_u: Float[Arr, ""]
    blp: BoundLP

    def stage_cost(self, x, u):
        """h(x, u) = w_x |x|_O + w_u |u|_KO (Section 6.6.1)."""
        return self.w_x * self.cost_x(x) + self.w_u * self.cost_u(u)


def loop_model(problem: RobustProblem, terminal: PolyhedralTerminal, bound: float,
               regularisation: float = 0.0, dtype=jnp.float64) -> LoopModel:
    """The `LoopModel` of `problem` with CS~, Q~ = `terminal`, where the problem's disturbance
    vertices are those of W(bound) (so W_1 = W_vertices / bound). `regularisation` rho >= 0:
    P = rho diag(0 on x_0, 1 elsewhere) (module docstring; 0 is the LP (6.12) itself)."""
    if not (np.isfinite(bound) and bound > 0):
        raise ValueError(f"loop_model: argument 'bound' must be a finite positive float (the "
                         f"bound of the problem's W), got {bound!r}")
    if not (np.isfinite(regularisation) and regularisation >= 0):
        raise ValueError(f"loop_model: argument 'regularisation' must be a finite float >= 0, "
                         f"got {regularisation!r}")
    ctrl = problem.ctrl
    unit = np.asarray(ctrl.W_vertices, float) / float(bound)
    lp1 = dataclasses.replace(ctrl, W_vertices=unit).lp(terminal, dtype)
    lp0 = dataclasses.replace(ctrl, W_vertices=0.0 * unit).lp(terminal, dtype)
    if not np.array_equal(np.asarray(lp0.A), np.asarray(lp1.A)):
        raise AssertionError("loop_model: the LP's matrix depends on W (it must not)")

    def slope(b0, b1):
        b0, b1 = np.asarray(b0), np.asarray(b1)
        fin = (np.abs(b0) < INF) & (np.abs(b1) < INF)
        return jnp.asarray(np.where(fin, b1 - b0, 0.0), dtype)

    n, nz = ctrl.n, int(lp0.q.shape[0])
    P = jnp.diag(jnp.concatenate([jnp.zeros(n, dtype), jnp.full(nz - n, regularisation, dtype)]))
    blp = BoundLP(lp0._replace(P=P), slope(lp0.l, lp1.l), slope(lp0.u, lp1.u))
    cast = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    pieces = lambda f: MaxAffine(cast(f.G), cast(f.g))  # noqa: E731
    return LoopModel(cast(ctrl.A), cast(ctrl.B), pieces(ctrl.cost_x), pieces(ctrl.cost_u),
                     cast(ctrl.w_x), cast(ctrl.w_u), blp)


class LoopInfo(NamedTuple):
    """Per loop: valid [] (every LP usable), status [T] of each LP, active [T, nc] int8 (+1
    upper / -1 lower active row, the interior point's rule), piece [T, 2] (argmax piece of
    |x|_O and |u|_KO), x [T+1, n], u [T, m]."""

    valid: Bool[Arr, "*batch"]
    status: Int[Arr, "*batch T"]
    active: Int[Arr, "*batch T nc"]
    piece: Int[Arr, "*batch T 2"]
    x: Float[Arr, "*batch T1 n"]
    u: Float[Arr, "*batch T m"]


def _check_backend(backend, where: str):
    if isinstance(backend, str) and backend in _DIFFERENTIABLE_BACKENDS:
        return
    if isinstance(backend, (IPM, ADMM, EqualityEliminated)):
        return
    raise ValueError(f"{where}: argument 'backend' must be a differentiable JAX backend "
                     f"({', '.join(map(repr, _DIFFERENTIABLE_BACKENDS))} or a JAX solver "
                     f"object); got "
                     f"{backend!r} (host solvers such as OSQP and Clarabel have no derivative)")


def loop_cost(model: LoopModel, wbar, x0, xi, backend="jax-ipm"):
    """One closed loop (module docstring): wbar [], x0 [n], xi [T, n] -> (J [], LoopInfo).
    Pure; differentiable in wbar and x0 by reverse mode (the solver's custom VJP; no `jvp`).
    (model.A, model.B enter the simulated dynamics only: the LP's matrix is fixed when the
    model is built.) A step whose LP is not usable applies u = 0 (the loop is then invalid;
    the value keeps the arithmetic finite, it is never used). Use a tight interior point
    (e.g. `IPM(IPMSettings(eps=1e-10))`): the adjoint uses the solver's active set, which is
    only as sharp as the solution (docs/ROBUST.md)."""
    lp = model.blp.at(wbar)
    n, m = model.A.shape[0], model.B.shape[1]

    def step(x, xi_t):
        qp = with_initial_state(lp, x)
        res = solve_qp(*qp, backend=backend, check=False)
        ok = usable(res.status)
        z = jnp.where(ok, res.x, 0.0)
        y = jnp.where(ok, res.y, 0.0)
        u = z[n:n + m]
        Az = qp.A @ z
        up = (qp.u - Az) < y
        lo = ((Az - qp.l) < -y) & ~up
        active = up.astype(jnp.int8) - lo.astype(jnp.int8)
        piece = jnp.stack([jnp.argmax(model.cost_x.G @ x - model.cost_x.g),
                           jnp.argmax(model.cost_u.G @ u - model.cost_u.g)]).astype(jnp.int32)
        h = model.stage_cost(x, u)
        return model.A @ x + model.B @ u + wbar * xi_t, (h, x, u, res.status, active, piece)

    xT, (h, xs, us, status, active, piece) = jax.lax.scan(step, x0, xi)
    valid = jnp.all(usable(status))
    J = jnp.where(valid, jnp.sum(h), 0.0)
    return J, LoopInfo(valid, status, active, piece, jnp.concatenate([xs, xT[None]]), us)


class Sensitivity(NamedTuple):
    """R loops: cost [R] (J_i, 0 where invalid), grad_wbar [R] = dJ_i/dwbar, grad_x0 [R, n]
    = dJ_i/dx0 (0 where invalid), valid [R], n_valid [], info (`LoopInfo`, batched)."""

    cost: Float[Arr, " R"]
    grad_wbar: Float[Arr, " R"]
    grad_x0: Float[Arr, "R n"]
    valid: Bool[Arr, " R"]
    n_valid: Int[Arr, ""]
    info: LoopInfo

    def mean(self):
        """(mean J, d mean J / d wbar, d mean J / d x0 [n]) over the valid loops (NaN if none)."""
        k = jnp.where(self.n_valid > 0, self.n_valid.astype(self.cost.dtype), jnp.nan)
        return (self.cost.sum() / k, self.grad_wbar.sum() / k, self.grad_x0.sum(0) / k)


def _check_inputs(model, wbar, x0, xi, where):
    if not isinstance(model, LoopModel):
        raise TypeError(f"{where}: argument 'model' must be a LoopModel (loop_model(...)), got "
                        f"{type(model).__name__}")
    n = model.A.shape[0]
    xi = jnp.asarray(xi)
    if xi.ndim != 3 or xi.shape[2] != n:
        raise ValueError(f"{where}: argument 'xi' must have shape (R, T, {n}), got {xi.shape}")
    R = xi.shape[0]
    wbar = jnp.asarray(wbar, xi.dtype)
    if wbar.shape not in ((), (R,)):
        raise ValueError(f"{where}: argument 'wbar' must be a scalar or shape ({R},), got "
                         f"{wbar.shape}")
    x0 = jnp.asarray(x0, xi.dtype)
    if x0.shape not in ((n,), (R, n)):
        raise ValueError(f"{where}: argument 'x0' must have shape ({n},) or ({R}, {n}), got "
                         f"{x0.shape}")
    return jnp.broadcast_to(wbar, (R,)), jnp.broadcast_to(x0, (R, n)), xi


@functools.partial(jax.jit, static_argnames=("backend",))
def _sensitivity(model, wbar, x0, xi, backend):
    vg = jax.value_and_grad(loop_cost, argnums=(1, 2), has_aux=True)
    (J, info), (gw, gx) = jax.vmap(vg, in_axes=(None, 0, 0, 0, None))(model, wbar, x0, xi,
                                                                       backend)
    v = info.valid
    zero = lambda g: jnp.where(v.reshape(v.shape + (1,) * (g.ndim - 1)), g, 0.0)  # noqa: E731
    return Sensitivity(J, zero(gw), zero(gx), v, v.sum(), info)


def sensitivity(model: LoopModel, wbar, x0, xi, backend="jax-ipm") -> Sensitivity:
    """Per-loop costs and gradients of R loops (one jitted vmap of `jax.value_and_grad` of
    `loop_cost`): wbar [] or [R], x0 [n] or [R, n], xi [R, T, n]. Invalid loops get zeros and
    are counted (`Sensitivity.valid`, `n_valid`)."""
    _check_backend(backend, "sensitivity")
    wbar, x0, xi = _check_inputs(model, wbar, x0, xi, "sensitivity")
    return _sensitivity(model, wbar, x0, xi, backend)


@functools.partial(jax.jit, static_argnames=("backend",))
def _costs(model, wbar, x0, xi, backend):
    return jax.vmap(loop_cost, in_axes=(None, 0, 0, 0, None))(model, wbar, x0, xi, backend)


def closed_loop_costs(model: LoopModel, wbar, x0, xi, backend="jax-ipm"):
    """(J [R], LoopInfo) of R loops, forward only (one jitted vmap of `loop_cost`)."""
    wbar, x0, xi = _check_inputs(model, wbar, x0, xi, "closed_loop_costs")
    return _costs(model, wbar, x0, xi, backend)


class FiniteDifferences(NamedTuple):
    """Central differences on the same samples: fd_wbar [R], fd_x0 [R, n]; valid [R] (every
    one of the 2 (1 + n) evaluations valid); changed_wbar [R], changed_x0 [R, n]: the active
    set or the cost piece differs between the + and - evaluation at some step (a kink between
    them: the difference quotient need not equal a derivative)."""

    fd_wbar: Float[Arr, " R"]
    fd_x0: Float[Arr, "R n"]
    valid: Bool[Arr, " R"]
    changed_wbar: Bool[Arr, " R"]
    changed_x0: Bool[Arr, "R n"]


def finite_differences(model: LoopModel, wbar, x0, xi, step_wbar: float, step_x0: float,
                       backend="jax-ipm") -> FiniteDifferences:
    """Central differences of every J_i in wbar and in each coordinate of x0, all 2 (1 + n)
    perturbed copies of the R loops in ONE batched evaluation (common random numbers)."""
    if not (step_wbar > 0 and step_x0 > 0):
        raise ValueError(f"finite_differences: arguments 'step_wbar' and 'step_x0' must be > 0, "
                         f"got {step_wbar!r} and {step_x0!r}")
    wbar, x0, xi = _check_inputs(model, wbar, x0, xi, "finite_differences")
    R, n = x0.shape
    E = np.vstack([np.zeros((1, n)), step_x0 * np.eye(n)])          # [1 + n, n]
    Dw = np.concatenate([[step_wbar], np.zeros(n)])                  # [1 + n]
    sign = np.array([1.0, -1.0])
    W = wbar[None, None] + (sign[:, None] * Dw[None])[..., None]      # [2, 1 + n, R]
    X = x0[None, None] + (sign[:, None, None] * E[None])[:, :, None]  # [2, 1 + n, R, n]
    K = 2 * (1 + n)
    J, info = _costs(model, W.reshape(K * R), X.reshape(K * R, n),
                     jnp.tile(xi, (K, 1, 1)), backend)
    J = J.reshape(2, 1 + n, R)
    ok = info.valid.reshape(2, 1 + n, R).all(axis=(0, 1))
    act = info.active.reshape((2, 1 + n, R) + info.active.shape[1:])
    pc = info.piece.reshape((2, 1 + n, R) + info.piece.shape[1:])
    changed = (jnp.any(act[0] != act[1], axis=(-1, -2)) |
               jnp.any(pc[0] != pc[1], axis=(-1, -2)))             # [1 + n, R]
    steps = jnp.asarray(np.concatenate([[step_wbar], np.full(n, step_x0)]), J.dtype)
    d = (J[0] - J[1]) / (2 * steps[:, None])
    d = jnp.where(ok[None], d, 0.0)
    return FiniteDifferences(d[0], d[1:].T, ok, changed[0] & ok, changed[1:].T & ok[:, None])


__all__ = ["BoundLP", "FiniteDifferences", "LoopInfo", "LoopModel",
           "Sensitivity", "closed_loop_costs", "finite_differences", "loop_cost",
           "loop_model", "sensitivity"]
