"""Differentiable closed loops: derivatives of a T-step MPC/LMPC closed loop with respect to
any pytree of parameters (docs/GRADIENTS.md).

    loop = differentiable_loop(qp, dynamics, params, steps=50, backend="jax")
    out = loop(params, X0)                     # LoopOutput(rollout [B, ...], valid [B])
    g = closed_loop_value_and_grad(loop, loss, params, X0)   # LoopGradient: value, grad,
                                                             # per_loop, valid, invalid_count

`qp(params) -> QP` builds the FTOCP (3.2)/(4.19) at x = 0 from TRACED parameters (e.g.
`build_ftocp`, whose first n rows are the initial state); `dynamics(params, x, u) -> x+` is
the plant. Every step solves the B FTOCPs of the batch with one JAX solver state (set up
from the parameters' P, A without differentiating the set-up) through the implicit adjoint
`ImplicitKKTJVP` (a custom JVP of the KKT conditions: forward and reverse mode alike), inside
`rollouts.rollout_batch` (one `lax.scan` over time) or, with disturbances or
engine="vmap", `rollouts.rollout` / `rollout_disturbed` under `vmap`.

A loop whose FTOCP failed at some step (status not `usable`, e.g. infeasible) is not
`valid`; from that step on it applies u = 0 (so its numbers stay finite) and its tangents are
zero. `masked_objective` and `closed_loop_value_and_grad` zero its contribution and report
the count: nothing is dropped unseen.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.closed_loop import PolicyInfo
from jlmpc.costs import QuadraticCost
from jlmpc.ftocp import Layout, build_ftocp, set_initial_state
from jlmpc.policies import MPC
from jlmpc.sets import box
from jlmpc.shapes import Arr, Bool, Float, Int
from jlmpc.solvers import (
    ADMM,
    BACKENDS,
    IPM,
    EqualityEliminated,
    ImplicitKKTJVP,
    IPMSettings,
    JaxQPSettings,
    QPStructure,
    as_solver,
    init,
    qp_structure,
    solve,
    solve_batch,
    usable,
)
from jlmpc.terminals import NoTerminal, TerminalSet
from rollouts.deterministic import Rollout, rollout, rollout_batch
from rollouts.stochastic import rollout_disturbed

__all__ = ["DIFFERENTIABLE_BACKENDS", "DifferentiableLoop", "LoopGradient", "LoopOutput",
           "MPCParams", "closed_loop_value_and_grad", "differentiable_loop",
           "differentiable_solver", "masked_objective", "mpc_loop", "mpc_params",
           "quadratic_loop_cost"]

DIFFERENTIABLE_BACKENDS = ("jax", "jax-ipm")
_JAX_SOLVERS = (ADMM, IPM, EqualityEliminated)
_ENGINES = ("batch", "vmap")

#: FTOCPs of the batch on which the ADMM's shared rho is calibrated (as `solve_qp`).
CALIBRATION_LOOPS = 8


class LoopOutput(NamedTuple):
    """rollout: x [B, T+1, n], u [B, T, m], done [B, T+1], info `PolicyInfo` [B, T];
    valid [B]: every FTOCP of the loop (before its goal) was `usable`."""

    rollout: Rollout
    valid: Bool[Arr, " B"]


class LoopGradient(NamedTuple):
    """value []: the masked objective; grad: the derivative (a pytree like the `argnums`
    arguments); per_loop [B]: each loop's loss (NaN where not valid); valid [B];
    invalid_count []: loops whose contribution was zeroed."""

    value: Float[Arr, ""]
    grad: Any
    per_loop: Float[Arr, " B"]
    valid: Bool[Arr, " B"]
    invalid_count: Int[Arr, ""]


def differentiable_solver(backend, settings=None, structure: QPStructure | None = None,
                          where: str = "differentiable_solver"):
    """The JAX solver object for `backend` ("jax": the ADMM, with the equality rows
    eliminated where `structure` says it is cheaper; "jax-ipm": the interior point on the
    null space of the equality rows; or an ADMM/IPM/EqualityEliminated object). A host
    backend ("osqp", "clarabel", OSQP/Clarabel/Fallback objects) has no derivative rule: a
    ValueError, before any tracing."""
    jax_names = f"{list(DIFFERENTIABLE_BACKENDS)} or an ADMM, IPM or EqualityEliminated object"
    if isinstance(backend, str):
        if backend not in BACKENDS:
            raise ValueError(f"{where}: argument 'backend' must be one of {jax_names}, got "
                             f"{backend!r}")
        if backend not in DIFFERENTIABLE_BACKENDS:
            raise ValueError(f"{where}: argument 'backend' {backend!r} is a host solver "
                             f"(reached by a callback, no derivative rule); the JAX backends "
                             f"differentiate: {jax_names}")
        if backend == "jax-ipm":
            ipm = IPM(settings or IPMSettings())
            if structure is not None and structure.row_kind is not None \
                    and structure.eq_full_rank:
                return EqualityEliminated(ipm)
            return ipm
        return as_solver("jax", settings or JaxQPSettings(), structure)
    if not isinstance(backend, _JAX_SOLVERS):
        raise ValueError(f"{where}: argument 'backend' must be one of {jax_names}, got "
                         f"{type(backend).__name__} (host solvers have no derivative rule)")
    if settings is not None:
        raise ValueError(f"{where}: argument 'settings' is for backend strings; a solver "
                         f"object carries its own settings")
    return backend


@dataclasses.dataclass(frozen=True)
class DifferentiableLoop:
    """A differentiable batched closed loop (static configuration; build it with
    `differentiable_loop`). `loop(params, X0 [B, n], W [B, T, n] | None) -> LoopOutput`, a
    pure function of (params, X0, W): jit, vmap, grad, jvp, jacfwd."""

    qp: Callable
    dynamics: Callable
    layout: Layout
    steps: int
    solver: Any
    structure: QPStructure
    goal: Callable | None = None
    smoothing: float = 0.0
    engine: str = "batch"

    def _state(self, P, A, l, u, q, X0):
        k = min(CALIBRATION_LOOPS, X0.shape[0])
        Lc, Uc = set_initial_state(l, u, X0[:k])
        sg = jax.lax.stop_gradient
        state = init(self.solver, sg(P), sg(A), sg(Lc), sg(Uc), sg(q),
                     structure=self.structure)
        # the set-up (scaling, factor, rho) is not differentiated: the solution depends on
        # P, A only through the KKT conditions, whose raw P, A the adjoint reads
        return dataclasses.replace(state, data=dataclasses.replace(state.data, P=P, A=A))

    def __call__(self, params, X0, W=None) -> LoopOutput:
        (P, q, A, l, u), _ = self.qp(params)
        dt = jnp.result_type(P)
        X0 = jnp.asarray(X0, dt)
        n = self.layout.n
        if X0.ndim != 2 or X0.shape[1] != n:
            raise ValueError(f"DifferentiableLoop: argument 'X0' must have shape (B, {n}), "
                             f"got {tuple(X0.shape)}")
        if W is not None and np.shape(W) != (X0.shape[0], self.steps, n):
            raise ValueError(f"DifferentiableLoop: argument 'W' must have shape "
                             f"({X0.shape[0]}, {self.steps}, {n}), got {tuple(np.shape(W))}")
        state = self._state(P, A, l, u, q, X0)
        adjoint = ImplicitKKTJVP(self.smoothing)
        lay = self.layout

        def finish(r, first):
            ok = usable(r.status)
            u0 = first(lay.inputs(r.x))
            u0 = jnp.where(ok[..., None] if jnp.ndim(ok) else ok, u0, 0.0)
            return u0, PolicyInfo(r.status, r.stats.iterations, r.obj)

        def one(x):
            L, U = set_initial_state(l, u, x)
            return finish(solve(state, q, L, U, adjoint=adjoint), lambda V: V[0])

        def batch(X):
            L, U = set_initial_state(l, u, X)
            return finish(solve_batch(state, q, L, U, adjoint=adjoint), lambda V: V[:, 0])

        def dyn(x, uu):
            return self.dynamics(params, x, uu)

        if W is not None:
            W = jnp.asarray(W, dt)
            r = jax.vmap(lambda x0, w: rollout_disturbed(dyn, one, x0, w, self.goal))(X0, W)
            r = Rollout(r.x, r.u, r.done, r.info)
        elif self.engine == "batch":
            r = rollout_batch(dyn, batch, X0, self.steps, self.goal)
        else:
            r = jax.vmap(lambda x0: rollout(dyn, one, x0, self.steps, self.goal))(X0)
        ok = usable(r.info.status) | r.done[:, :-1]
        return LoopOutput(r, jnp.all(ok, axis=1))


def differentiable_loop(qp: Callable, dynamics: Callable, params, steps: int, *,
                        backend="jax", settings=None, goal: Callable | None = None,
                        smoothing: float = 0.0, engine: str = "batch") -> DifferentiableLoop:
    """A differentiable closed loop of `steps` steps (module docstring).

    qp(params) -> (QP, Layout): the FTOCP at x = 0 (its first n rows are the initial
    state, as `build_ftocp` emits), built with jnp from the parameters (traced under grad);
    evaluated here once on the given `params` for the static data: the layout and the QP
    structure (equality rows, the ADMM's elimination), valid for parameters that keep the
    QP's zeros.
    dynamics(params, x [n], u [m]) -> x+ [n]. backend: "jax" or "jax-ipm" (or a JAX solver
    object); a host backend is a ValueError (`differentiable_solver`). goal(x) -> bool:
    loops freeze there (`rollouts.rollout`). smoothing: the temperature tau of the
    barrier-relaxed derivative (0: exact, `ImplicitKKTJVP`). engine: "batch" (one scan around
    `solve_batch`) or "vmap" (vmap of per-loop scans; any outer vmap). All checks happen
    here, before any tracing."""
    if isinstance(backend, str) and backend not in DIFFERENTIABLE_BACKENDS or \
            not isinstance(backend, str) and not isinstance(backend, _JAX_SOLVERS):
        differentiable_solver(backend, settings, where="differentiable_loop")  # raises
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
        raise ValueError(f"differentiable_loop: argument 'steps' must be a positive int, "
                         f"got {steps!r}")
    if engine not in _ENGINES:
        raise ValueError(f"differentiable_loop: argument 'engine' must be one of {_ENGINES}, "
                         f"got {engine!r}")
    if not callable(qp) or not callable(dynamics):
        raise TypeError(f"differentiable_loop: arguments 'qp' and 'dynamics' must be "
                        f"callables, got {type(qp).__name__} and {type(dynamics).__name__}")
    ImplicitKKTJVP(smoothing)  # validates the temperature
    (P, q, A, l, u), lay = qp(params)
    P, A, l, u = (np.asarray(jax.device_get(a)) for a in (P, A, l, u))
    if not isinstance(lay, Layout):
        raise TypeError(f"differentiable_loop: argument 'qp' must return (QP, Layout), got a "
                        f"{type(lay).__name__} as the second item")
    if not (np.array_equal(A[:lay.n, :lay.n], np.eye(lay.n))
            and np.count_nonzero(A[:lay.n]) == lay.n):
        raise ValueError("differentiable_loop: the QP's first n rows must be the initial "
                         "state x_0 = x (as build_ftocp emits)")
    structure = qp_structure(P, A, l, u)
    solver = differentiable_solver(backend, settings, structure, where="differentiable_loop")
    return DifferentiableLoop(qp, dynamics, lay, steps, solver, structure, goal,
                              float(smoothing), engine)


# ----------------------------------------------------------------------------- objectives

def masked_objective(loop: DifferentiableLoop, loss: Callable, reduce: str = "mean"
                     ) -> Callable:
    """f(params, X0, W=None) -> (value, (per_loop [B], valid [B])): loss(params, x [T+1, n],
    u [T, m]) per loop, reduced over the VALID loops only ("mean": divided by their count,
    "sum"); an invalid loop contributes zero to the value and its derivative (its per_loop
    entry is NaN). Differentiate it with jax.grad / jvp (has_aux=True)."""
    if reduce not in ("mean", "sum"):
        raise ValueError(f"masked_objective: argument 'reduce' must be 'mean' or 'sum', got "
                         f"{reduce!r}")

    def f(params, X0, W=None):
        out = loop(params, X0, W)
        per = jax.vmap(lambda x, uu: loss(params, x, uu))(out.rollout.x, out.rollout.u)
        valid = out.valid
        safe = jnp.where(valid, per, 0.0)
        total = jnp.sum(safe)
        if reduce == "mean":
            total = total / jnp.maximum(jnp.sum(valid), 1).astype(total.dtype)
        return total, (jnp.where(valid, per, jnp.nan), valid)

    return f


def closed_loop_value_and_grad(loop: DifferentiableLoop, loss: Callable, params, X0,
                               W=None, *, argnums: int | tuple = 0, reduce: str = "mean",
                               mode: str = "reverse") -> LoopGradient:
    """The masked objective (`masked_objective`) and its derivative with respect to the
    arguments `argnums` of (params, X0, W), by reverse ("reverse": jax.value_and_grad) or
    forward mode ("forward": jax.jacfwd). Pure: jit and vmap it."""
    if mode not in ("reverse", "forward"):
        raise ValueError(f"closed_loop_value_and_grad: argument 'mode' must be 'reverse' or "
                         f"'forward', got {mode!r}")
    f = masked_objective(loop, loss, reduce)
    args = (params, X0, W)
    nums = (argnums,) if isinstance(argnums, int) else tuple(argnums)
    if any(not isinstance(a, int) or a not in (0, 1, 2) for a in nums) or \
            (2 in nums and W is None):
        raise ValueError(f"closed_loop_value_and_grad: argument 'argnums' must index "
                         f"(params, X0, W) (W only when given), got {argnums!r}")
    if mode == "reverse":
        (value, (per, valid)), g = jax.value_and_grad(f, argnums=argnums, has_aux=True)(*args)
    else:
        value, (per, valid) = f(*args)
        g = jax.jacfwd(lambda *a: f(*a)[0], argnums=argnums)(*args)
    return LoopGradient(value, g, per, valid, jnp.sum(~valid))


def quadratic_loop_cost(Q, R) -> Callable:
    """loss(params, x [T+1, n], u [T, m]) = sum_t x_t'Q x_t + u_t'R u_t (the realised
    closed-loop cost (4.10) truncated at T, goal x_F = 0, the last state at rest)."""
    Q, R = jnp.asarray(Q), jnp.asarray(R)

    def loss(params, x, u):
        dt = x.dtype
        return jnp.einsum("ti,ij,tj->", x, Q.astype(dt), x) + \
            jnp.einsum("ti,ij,tj->", u, R.astype(dt), u)

    return loss


# ----------------------------------------------------------------------------- MPC builder

class MPCParams(NamedTuple):
    """The differentiable data of an MPC (3.2): stage weights Q [n, n], R [m, m]; terminal
    cost scale [] (P_f = terminal_scale * terminal_cost); model A [n, n], B [n, m]."""

    Q: Float[Arr, "n n"]
    R: Float[Arr, "m m"]
    terminal_scale: Float[Arr, ""]
    A: Float[Arr, "n n"]
    B: Float[Arr, "n m"]


def mpc_params(mpc: MPC, dtype=None) -> MPCParams:
    """The parameters of an MPC as it stands (terminal_scale 1)."""
    dt = dtype or jnp.result_type(mpc.system.A)
    c = mpc.cost
    return MPCParams(jnp.asarray(c.Q, dt), jnp.asarray(c.R, dt), jnp.asarray(1.0, dt),
                     jnp.asarray(mpc.system.A, dt), jnp.asarray(mpc.system.B, dt))


class _MPCBuilder:
    """qp(params: MPCParams) -> (QP, Layout): build_ftocp of `mpc` with the
    parameters' weights, model and terminal cost terminal_scale * terminal_cost (traced)."""

    def __init__(self, mpc: MPC, terminal_cost):
        self.mpc, self.terminal_cost = mpc, terminal_cost
        n = mpc.system.n
        term = mpc.terminal
        self.region = term.region if isinstance(term, TerminalSet) else \
            box(-np.inf, np.inf, dim=n)

    def __call__(self, p: MPCParams):
        dt = jnp.result_type(p.Q)
        c = self.mpc.cost
        cost = QuadraticCost(p.Q, p.R, jnp.asarray(c.x_ref, dt), jnp.asarray(c.u_ref, dt))
        Pf = p.terminal_scale * jnp.asarray(self.terminal_cost, dt)
        X, U, F = (_cast_set(S, dt) for S in (self.mpc.state_set, self.mpc.input_set,
                                              self.region))
        return build_ftocp((p.A, p.B), cost, X, U, self.mpc.N,
                           jnp.zeros(self.mpc.system.n, dt), TerminalSet(F, Pf))


def _cast_set(S, dt):
    """A Box or Polytope in dtype dt (the builder's dtype is the parameters')."""
    return type(S)(*(jnp.asarray(a, dt) for a in S))


def mpc_loop(mpc: MPC, steps: int, *, terminal_cost=None, plant=None, dtype=None,
             **kwargs) -> tuple[DifferentiableLoop, MPCParams]:
    """The MPC (3.2)-(3.3) closed loop as a `DifferentiableLoop` over `MPCParams`.

    terminal_cost [n, n]: the terminal weight that terminal_scale multiplies (default: that
    of mpc.terminal, else the stage Q); mpc.terminal's region stays a constraint. plant: a
    system with `.step(x, u)` (default: the parameters' model A, B, so a model gradient
    moves the plant too). kwargs: those of `differentiable_loop`. Returns (loop, params)."""
    if not isinstance(mpc, MPC):
        raise TypeError(f"mpc_loop: argument 'mpc' must be an MPC, got {type(mpc).__name__}")
    if not isinstance(mpc.terminal, (NoTerminal, TerminalSet)):
        raise ValueError(f"mpc_loop: argument 'mpc' must have NoTerminal or TerminalSet, got "
                         f"{type(mpc.terminal).__name__}")
    n = mpc.system.n
    if terminal_cost is None:
        terminal_cost = mpc.terminal.P if isinstance(mpc.terminal, TerminalSet) and \
            mpc.terminal.P is not None else mpc.cost.Q
    if np.shape(terminal_cost) != (n, n):
        raise ValueError(f"mpc_loop: argument 'terminal_cost' must have shape ({n}, {n}), got "
                         f"{np.shape(terminal_cost)}")
    params = mpc_params(mpc, dtype)
    builder = _MPCBuilder(mpc, np.asarray(terminal_cost, np.float64))
    if plant is None:
        def dynamics(p, x, u):
            return p.A @ x + p.B @ u
    else:
        def dynamics(p, x, u):
            return plant.step(x, u)
    return differentiable_loop(builder, dynamics, params, steps, **kwargs), params
