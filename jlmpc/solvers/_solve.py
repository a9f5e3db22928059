"""The front door of the solver layer: one canonical QP, solver objects, one state type.

    solve_qp(P, q, A, l, u, backend="osqp" | "clarabel" | "daqp" | "jax" | "jax-ipm" | <solver>)
    state = init(solver, P, A, l, u)       # set up once (scaling, factor, rho; host: session)
    solve(state, q, l, u, x0, y0)          # many times: only the vectors change
    solve_batch(state, Q, L, U)            # B problems sharing the state

Solver objects (`OSQP`, `Clarabel`, `DAQP`, `Fallback`: host; `ADMM`, `IPM`, `EqualityEliminated`:
JAX) decide the algorithm; a backend string is shorthand for one of them (`as_solver`). The
algorithm never depends on whether the arrays are traced:

* the QP structure the ADMM exploits (`QPStructure`) and the equality rows that
  `EqualityEliminated` removes are static. They are passed as `structure=`, or read from P and
  A when those are NumPy arrays (host data, known before any tracing: by type, as MJX decides
  what is static); JAX arrays, traced or not, get the dense structure unless one is passed;
* host solvers always run on the host: called with concrete arrays they run directly and
  return NumPy; under `jit`/`vmap` the same solver is reached by `jax.pure_callback`
  (`vmap_method="expand_dims"`: a vmapped call reaches the host once with the whole batch,
  solved in a loop that shares one session when P and A are shared). They are not
  differentiable (a callback has no derivative rule) and stay on the host inside a GPU
  program: the JAX solvers are for that, differentiable through `ImplicitKKT`;
* invalid input (`_validate`) is a named ValueError where the values are concrete
  (`solve_qp` with `check=True`, `init`, `update`) and `Status.INVALID_INPUT` (x, y, obj
  NaN) under tracing, inside a host callback, and from `solve`/`solve_batch` on a state (the
  per-step path). P is checked once per state; a solve tests only q, l, u (one vectorised
  test); an invalid member of a batch is replaced by a trivial problem before the solver
  sees it, so the others are solved exactly as without it.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.solvers import _validate as val
from jlmpc.solvers._adjoint import ImplicitKKT
from jlmpc.solvers._qp import float_dtype, parse_batch, validate_qp_shapes
from jlmpc.solvers._solution import Solution, Stats
from jlmpc.solvers._solver.admm import ADMM, Eliminate, JaxQPSettings, RhoRule
from jlmpc.solvers._solver.admm_structure import QPStructure, dense_structure, detect_structure
from jlmpc.solvers._solver.clarabel import Clarabel, ClarabelSettings
from jlmpc.solvers._solver.daqp import DAQP, DAQPSettings
from jlmpc.solvers._solver.ipm import IPM, IPMSettings, normal_pairs
from jlmpc.solvers._solver.osqp import OSQP, OSQPSettings
from jlmpc.solvers._transforms import eq_elim

BACKENDS = ("osqp", "clarabel", "daqp", "jax", "jax-ipm")
_SETTINGS = {"osqp": OSQPSettings, "clarabel": ClarabelSettings, "daqp": DAQPSettings,
             "jax": JaxQPSettings, "jax-ipm": IPMSettings}
_JAX_SOLVERS = (ADMM, IPM, eq_elim.EqualityEliminated)

#: Problems of a shared-P, A batch on which `solve_qp` calibrates the ADMM's rho.
CALIBRATION_PROBLEMS = 8


# ----------------------------------------------------------------------------- solvers

def is_host(solver) -> bool:
    """Whether a solver object runs on the host (OSQP, Clarabel, DAQP, Fallback)."""
    return bool(getattr(solver, "host", False))


def _eliminates(settings: JaxQPSettings, st: QPStructure) -> bool:
    """Static decision of `backend="jax"`: run the ADMM on the null space of the equality
    rows? (By the multiply-adds of one iteration of either.)"""
    if settings.eliminate_equalities is Eliminate.NEVER or st.row_kind is None \
            or not st.eq_full_rank:
        return False
    if settings.eliminate_equalities is Eliminate.ALWAYS:
        return True
    return eq_elim.EqualityEliminated.iteration_cost(st) < ADMM(settings).iteration_cost(st)


def as_solver(backend, settings=None, structure: QPStructure | None = None):
    """The solver object for a backend string (with its settings object) or a solver object
    (returned as is). `backend="jax"` becomes `EqualityEliminated(ADMM(settings))` when the
    structure says so (`JaxQPSettings.eliminate_equalities`), else `ADMM(settings)`."""
    if not isinstance(backend, str):
        if not (is_host(backend) or isinstance(backend, _JAX_SOLVERS)):
            raise ValueError(f"argument 'backend' must be one of {list(BACKENDS)} or a solver "
                             f"object (OSQP, Clarabel, DAQP, Fallback, ADMM, IPM, "
                             f"EqualityEliminated), got {type(backend).__name__}")
        if settings is not None:
            raise ValueError("argument 'settings' is for backend strings; a solver object "
                             "carries its own settings")
        return backend
    if backend not in BACKENDS:
        raise ValueError(f"argument 'backend' must be one of {list(BACKENDS)} or a solver "
                         f"object, got {backend!r}")
    cls = _SETTINGS[backend]
    if settings is not None and not isinstance(settings, cls):
        raise ValueError(f"argument 'settings' must be a {cls.__name__} for backend "
                         f"{backend!r}, got {type(settings).__name__}")
    settings = settings or cls()
    if backend == "osqp":
        return OSQP(settings)
    if backend == "clarabel":
        return Clarabel(settings)
    if backend == "daqp":
        return DAQP(settings)
    if backend == "jax-ipm":
        return IPM(settings)
    if structure is not None and _eliminates(settings, structure):
        inner = dataclasses.replace(settings, eliminate_equalities=Eliminate.NEVER)
        return eq_elim.EqualityEliminated(ADMM(inner))
    return ADMM(settings)


def _single_problem(solver):
    """A single unbatched solve has nothing to amortise a rho calibration over: the ADMM's
    calibrated rule becomes the adaptive one (through any transform)."""
    if isinstance(solver, ADMM) and solver.settings.rho_rule is RhoRule.CALIBRATED:
        return ADMM(dataclasses.replace(solver.settings, rho_rule=RhoRule.ADAPTIVE))
    if isinstance(solver, eq_elim.EqualityEliminated):
        return eq_elim.EqualityEliminated(_single_problem(solver.inner))
    return solver


def qp_structure(P, A, l=None, u=None) -> QPStructure:
    """The static structure read from concrete P [nz, nz], A [nc, nz] (and l, u [nc] for the
    row kinds). For a batch whose P, A differ in values, pass the union of their patterns
    (e.g. `(P != 0).any(0)`). Valid for every problem whose zeros include these zeros."""
    validate_qp_shapes(P, np.zeros(np.shape(P)[0]), A, np.zeros(np.shape(A)[0]),
                       np.zeros(np.shape(A)[0]), where="qp_structure")
    return detect_structure(P, A, l, u)


def _resolve(backend, settings):
    """The solver object, or None for `backend="jax"` (resolved once the structure is known:
    the equality elimination is a structural choice)."""
    if isinstance(backend, str) and backend == "jax":
        if settings is not None and not isinstance(settings, JaxQPSettings):
            raise ValueError(f"argument 'settings' must be a JaxQPSettings for backend 'jax', "
                             f"got {type(settings).__name__}")
        return None
    return as_solver(backend, settings)


def _needs_structure(solver) -> bool:
    """Whether the solver uses the QP structure (every JAX solver but the plain interior
    point); None stands for `backend="jax"`."""
    return not isinstance(solver, IPM)


def _with_normal_pairs(solver, structure: QPStructure, A) -> QPStructure:
    """For the interior point set up on a concrete dense A: the structure with A'A's nonzero
    pairs (`ipm.normal_pairs`: the sparse normal matrix), else `structure` unchanged. Only at
    `init` (a state meant for many solves): the pairs are static, so `solve_qp` would compile
    once per sparsity pattern."""
    if not isinstance(solver, IPM) or not isinstance(A, (np.ndarray, np.generic)):
        return structure
    return dataclasses.replace(structure, normal_pairs=normal_pairs(A))


def _is_host_array(a) -> bool:
    return isinstance(a, (np.ndarray, np.generic)) or val.issparse(a)


def _is_traced(*args) -> bool:
    return any(isinstance(a, jax.core.Tracer) for a in args)


# ----------------------------------------------------------------------------- states

@functools.partial(jax.tree_util.register_dataclass, data_fields=["data", "invalid"],
                   meta_fields=["solver", "nz", "nc"])
@dataclasses.dataclass(frozen=True)
class SolverState:
    """What `init` returns for a JAX solver: the solver object (static) and its state pytree
    (`data`: the scaled matrices, factor and rho; the raw P, A the adjoint differentiates;
    `invalid`: bool [], P or A failed the traced checks (`_validate.invalid_matrices`), so
    every solve is INVALID_INPUT; None: not checked). A pytree: pass it into
    `jit`/`vmap`/`scan` like any array argument."""

    solver: object
    nz: int
    nc: int
    data: object
    invalid: object = None


@dataclasses.dataclass(frozen=True)
class HostState:
    """What `init` returns for a host solver: the solver object, its session (a persistent C
    solver instance: a handle, updated in place by each solve) and the matrices (checked
    once, at `init` / `update`; `error` says why the last `A_data` are invalid)."""

    solver: object
    session: object
    P: object
    A: object
    error: str | None = None   # invalid values from `update(A_data=...)`: solves INVALID_INPUT

    @property
    def nz(self) -> int:
        return self.P.shape[0]

    @property
    def nc(self) -> int:
        return self.A.shape[0]


def _host_matrix(M):
    return M if val.issparse(M) else np.asarray(M, dtype=np.float64)


def init(backend, P, A, l=None, u=None, q=None, *, settings=None,
         structure: QPStructure | None = None):
    """Sets a solver up once for every solve with these P [nz, nz], A [nc, nz].

    backend: a backend string (with `settings`) or a solver object. l, u [nc] or [k, nc]
    (optional, given together), q [nz] or [k, nz] (optional, default zeros): one or k
    representative problems. For the ADMM they classify the rows (equality / inequality /
    free) for the rho rule and, with `RhoRule.CALIBRATED`, are the problems the shared rho is
    chosen on (without l, u: rho = settings.rho); later solves may pass other q, l, u.
    structure: as from `qp_structure`; default: read from NumPy P and A (with the row kinds
    of the first l, u), dense for JAX arrays (module docstring). Host solvers take dense or
    SciPy sparse matrices (a sparse P without entries below the diagonal is its upper
    triangle). Concrete invalid P, A (and l, u, q of the JAX solvers) raise a ValueError
    naming the argument (`_validate`; P's PSD test is done here, once per state); traced
    ones flag the state: its solves are INVALID_INPUT. Returns a `SolverState` (JAX) or
    `HostState` (host)."""
    solver = _resolve(backend, settings)
    if solver is not None and is_host(solver):
        if structure is not None:
            raise ValueError("init: argument 'structure' is for the JAX solvers, got a host "
                             "solver")
        if np.ndim(P) != 2 or np.ndim(A) != 2 or np.shape(P)[0] != np.shape(P)[1] \
                or np.shape(A)[1] != np.shape(P)[0]:
            raise ValueError(f"init: arguments 'P' [nz, nz] and 'A' [nc, nz] expected, got "
                             f"{np.shape(P)} and {np.shape(A)}")
        Ph, Ah = _host_matrix(P), _host_matrix(A)
        val.raise_if(val.matrix_error(Ph, Ah, _dtype(P)), "init")
        return HostState(solver, solver.session(), Ph, Ah)
    nz = np.shape(P)[0] if np.ndim(P) == 2 else -1
    if np.ndim(P) != 2 or np.shape(P) != (nz, nz):
        raise ValueError(f"init: argument 'P' must have shape (nz, nz), got {np.shape(P)}")
    if np.ndim(A) != 2 or np.shape(A)[1] != nz:
        raise ValueError(f"init: argument 'A' must have shape (nc, {nz}), got {np.shape(A)}")
    nc = np.shape(A)[0]
    if (l is None) != (u is None):
        raise ValueError("init: arguments 'l' and 'u' must be given together")
    k = None
    for name, v, n in (("l", l, nc), ("u", u, nc), ("q", q, nz)):
        if v is None:
            continue
        if np.ndim(v) == 2 and np.shape(v)[1] == n:
            if k is not None and np.shape(v)[0] != k:
                raise ValueError(f"init: argument {name!r} has {np.shape(v)[0]} calibration "
                                 f"problems, expected {k}")
            k = np.shape(v)[0]
        elif np.shape(v) != (n,):
            raise ValueError(f"init: argument {name!r} must have shape ({n},) or (k, {n}), "
                             f"got {np.shape(v)}")
    batch = {n: k for n, v in (("l", l), ("u", u), ("q", q)) if np.ndim(v) == 2}
    _raise_invalid("init", batch, k, P, A, *((q, l, u) if l is not None else ()))
    if structure is not None and (structure.nz, structure.nc) != (nz, nc):
        raise ValueError(f"init: argument 'structure' is for (nz, nc) = "
                         f"{(structure.nz, structure.nc)}, got {(nz, nc)}")
    if structure is None:
        if _needs_structure(solver) and _is_host_array(P) and _is_host_array(A):
            host_lu = l is not None and _is_host_array(l) and _is_host_array(u)
            l0 = np.asarray(l)[0] if host_lu and np.ndim(l) == 2 else (l if host_lu else None)
            u0 = np.asarray(u)[0] if host_lu and np.ndim(u) == 2 else (u if host_lu else None)
            structure = detect_structure(P, A, l0, u0)
        else:
            structure = dense_structure(nz, nc)
        structure = _with_normal_pairs(solver, structure, A)
    solver = solver if solver is not None else as_solver(backend, settings, structure)
    dt = float_dtype(P, A)
    P, A = jnp.asarray(P, dt), jnp.asarray(A, dt)
    if l is None:
        return _jax_state(solver, P, A, None, None, None, structure)
    k = k or 1
    L = jnp.broadcast_to(jnp.asarray(l, dt), (k, nc))
    U = jnp.broadcast_to(jnp.asarray(u, dt), (k, nc))
    Q = jnp.broadcast_to(jnp.zeros((nz,), dt) if q is None else jnp.asarray(q, dt), (k, nz))
    return _jax_state(solver, P, A, L, U, Q, structure)


@functools.partial(jax.jit, static_argnames=("solver", "structure"))
def _jax_state(solver, P, A, L, U, Q, structure) -> SolverState:
    """`solver.init` with the traced checks: invalid P, A flag the state (and are replaced by
    benign matrices), invalid calibration problems are replaced (`_validate`); on valid data
    every value passes through unchanged. Jitted (solver and structure static): called with
    concrete arrays it compiles once per shape instead of running op by op."""
    bad = val.invalid_matrices(P, A)
    Ps, As = val.benign_matrices(bad, P, A)
    if L is not None:
        Q, L, U = val.valid_calibration(Q, L, U)
    data = solver.init(Ps, As, L, U, Q, structure)
    return SolverState(solver, P.shape[0], A.shape[0], data, bad)


def _dtype(M):
    """The dtype of a (host) matrix or array-like, as given (the checks' tolerance)."""
    return M.dtype if hasattr(M, "dtype") else np.asarray(M).dtype


def _raise_invalid(where, batch, B, P, A, q=None, l=None, u=None) -> None:
    """ValueError naming `where` (and the problem of a batch) for the first invalid value of
    concrete data (`_validate`); traced arguments are not checked here. batch: the names
    that carry a leading axis B."""
    if not _is_traced(P, A):
        Pn, An = np.asarray(P), np.asarray(A)
        for name, M, err in (("P", Pn, val.p_error), ("A", An, val.a_error)):
            if name in batch:
                for b in range(B):
                    val.raise_if(err(M[b]), where, b)
            else:
                val.raise_if(err(M), where)
    if l is None or _is_traced(q, l, u):
        return
    qn = np.zeros(np.shape(P)[-1]) if q is None else np.asarray(q)
    ln, un = np.asarray(l), np.asarray(u)
    if val.vectors_ok(qn, ln, un):
        return
    if not batch.keys() & {"q", "l", "u"}:
        val.raise_if(val.vector_error(qn, ln, un), where)
    for b in range(B):
        val.raise_if(val.vector_error(*(v[b] if n in batch else v
                                        for n, v in (("q", qn), ("l", ln), ("u", un)))), where, b)


def update(state, P=None, A=None, *, A_data=None):
    """A host state for new values of P and/or A. With the same sparsity pattern OSQP only
    updates its values (`Px`/`Ax`, no new set-up). The fixed-pattern path: `A_data` [nnz],
    new values for the CSC pattern of the state's sparse A; they go to the session (the
    state, returned as is, keeps A as the pattern). A new P or A is checked (ValueError on
    invalid values); non-finite `A_data` (per-step values) are not sent: the returned state's
    solves are INVALID_INPUT until finite values come. JAX states depend on the values of P
    and A (scaling, factor): call `init` again; refused here."""
    if isinstance(state, HostState):
        error = state.error
        if A_data is not None:
            if A is not None or not val.issparse(state.A):
                raise ValueError("update: argument 'A_data' needs a state whose A is a sparse "
                                 "(CSC) pattern, and no new 'A'")
            if np.shape(A_data) != (state.A.nnz,):
                raise ValueError(f"update: argument 'A_data' must have shape "
                                 f"({state.A.nnz},), got {np.shape(A_data)}")
            error = None if np.isfinite(A_data).all() else \
                val.nonfinite_error("A_data", np.asarray(A_data))
            if error is None:
                state.session.set_values(state.A, A_data)
            if P is None:
                return state if error == state.error else dataclasses.replace(state, error=error)
        Pn = state.P if P is None else _host_matrix(P)
        An = state.A if A is None else _host_matrix(A)
        if P is not None:
            val.raise_if(val.p_error(Pn, _dtype(P)), "update")
        if A is not None:
            val.raise_if(val.a_error(An), "update")
        return HostState(state.solver, state.session, Pn, An, error)
    raise ValueError("update: a JAX solver state depends on the values of P and A; call "
                     "init again (inside jit it is traced like any other computation)")


def _check_vectors(where, items):
    for name, v, n in items:
        if v is not None and np.shape(v) != (n,):
            raise ValueError(f"{where}: argument {name!r} must have shape ({n},), "
                             f"got {tuple(np.shape(v))}")


def solve(state, q, l, u, x0=None, y0=None, *, adjoint: ImplicitKKT = ImplicitKKT()
          ) -> Solution:
    """Solves one QP with the state's P, A: q [nz], l, u [nc]; warm start x0 [nz], y0 [nc]
    (OSQP sign convention; default zeros for JAX solvers, the last solution for OSQP).
    JAX states: pure, differentiable (`adjoint`), and `vmap` over (q, l, u, x0, y0) shares
    the state. Invalid q, l, u (NaN, +-inf in q, l > u, l = +inf, u = -inf) give
    `Status.INVALID_INPUT` (no exception: this is the per-step path of the closed loops; host
    states: one vectorised NumPy test per call). Returns `Solution` (x [nz], y [nc], obj [],
    status [] int32, stats)."""
    _check_vectors("solve", (("q", q, state.nz), ("l", l, state.nc), ("u", u, state.nc),
                             ("x0", x0, state.nz), ("y0", y0, state.nc)))
    if isinstance(state, HostState):
        return _host_solve(state.session, state.P, q, state.A, l, u, x0, y0, state.error)
    dt = state.data.P.dtype
    x0 = jnp.zeros((state.nz,), dt) if x0 is None else jnp.asarray(x0, dt)
    y0 = jnp.zeros((state.nc,), dt) if y0 is None else jnp.asarray(y0, dt)
    q, l, u = (jnp.asarray(v, dt) for v in (q, l, u))
    return _jax_solve(state, q, l, u, x0, y0, adjoint, False)


@functools.partial(jax.jit, static_argnames=("adjoint", "batched"))
def _jax_solve(state: SolverState, q, l, u, x0, y0, adjoint, batched: bool) -> Solution:
    """The JAX solve of `solve` / `solve_batch` after the shape checks: invalid vectors
    replaced and marked, the solver through its adjoint. Jitted (the solver is the state's
    static field): an eager call compiles once per shape and problem kind instead of
    tracing the solver's loops on every call; inside a caller's jit it is inlined."""
    invalid = jax.vmap(val.invalid_vectors) if batched else val.invalid_vectors
    bad = _invalid(state, invalid(q, l, u))
    q, l, u, x0, y0 = val.benign(bad, q, l, u, x0, y0)
    return val.mark_invalid(adjoint.apply(state.solver, batched, state.data, q, l, u, x0, y0),
                            bad)


def _invalid(state: SolverState, bad_vectors):
    """Problems that are INVALID_INPUT: their vectors or the state's matrices."""
    return bad_vectors if state.invalid is None else bad_vectors | state.invalid


def _host_solve(session, P, q, A, l, u, x0=None, y0=None, error=None) -> Solution:
    """session.solve, or INVALID_INPUT without solving when `error` (the matrices') is set or
    the one vectorised test of q, l, u fails."""
    q, l, u = (np.asarray(v, np.float64) for v in (q, l, u))
    if error is not None or not val.vectors_ok(q, l, u):
        return val.invalid_solution(q.shape[0], l.shape[0])
    return session.solve(P, q, A, l, u, x0, y0)


def _stack(sols) -> Solution:
    def stack(field):
        return np.stack([np.asarray(field(r)) for r in sols])

    stats = Stats(*(stack(lambda r, i=i: r.stats[i]) for i in range(4)))
    return Solution(stack(lambda r: r.x), stack(lambda r: r.y), stack(lambda r: r.obj),
                    stack(lambda r: r.status), stats)


def solve_batch(state, Q, L, U, X0=None, Y0=None, *,
                adjoint: ImplicitKKT = ImplicitKKT()) -> Solution:
    """Solves a batch of QPs with the state's P, A: Q [B, nz], L, U [B, nc] (a single
    [nz] / [nc] row is broadcast); warm starts X0 [B, nz], Y0 [B, nc]. For the ADMM the
    shared phase runs batch-last with compaction of the slow problems (the batch does not
    cost B x its slowest problem); results equal `vmap(solve)` problem by problem (same
    iterations and statuses). Differentiable (per-problem KKT, P and A cotangents summed).
    Not for use under an outer `vmap` over problems (use `solve` there). Host states: a loop.
    Invalid problems are INVALID_INPUT (as in `solve`), the others solved as without them.
    Returns a Solution with a leading axis B."""
    nz, nc = state.nz, state.nc
    shapes = {"Q": (Q, nz), "L": (L, nc), "U": (U, nc), "X0": (X0, nz), "Y0": (Y0, nc)}
    B = None
    for name, (v, n) in shapes.items():
        if v is None:
            continue
        sh = tuple(np.shape(v))
        if len(sh) == 2 and sh[1] == n:
            if B is not None and sh[0] != B:
                raise ValueError(f"solve_batch: argument {name!r} has batch size {sh[0]}, "
                                 f"expected {B}")
            B = sh[0]
        elif sh != (n,):
            raise ValueError(f"solve_batch: argument {name!r} must have shape (B, {n}) or "
                             f"({n},), got {sh}")
    if B is None:
        raise ValueError("solve_batch: at least one of 'Q', 'L', 'U', 'X0', 'Y0' must have a "
                         "leading batch axis")
    if isinstance(state, HostState):
        def row(v, b):
            return None if v is None else (v if np.ndim(v) == 1 else v[b])

        return _stack([_host_solve(state.session, state.P, row(Q, b), state.A, row(L, b),
                                   row(U, b), row(X0, b), row(Y0, b), state.error)
                       for b in range(B)])
    dt = state.data.P.dtype

    def full(v, n):
        v = jnp.zeros((n,), dt) if v is None else jnp.asarray(v, dt)
        return jnp.broadcast_to(v, (B, n))

    Q, L, U, X0, Y0 = full(Q, nz), full(L, nc), full(U, nc), full(X0, nz), full(Y0, nc)
    return _jax_solve(state, Q, L, U, X0, Y0, adjoint, True)


# ----------------------------------------------------------------------------- solve_qp

def _host_loop(solver, P, q, A, l, u, x0=None, y0=None, dtype=None, where=None) -> Solution:
    """Solves a batch [B, ...] (P and A may be shared [nz, nz]/[nc, nz]) one by one, sharing
    one session (set up once when P and A are shared). P and A are checked once each when
    shared (tolerance of `dtype`); invalid problems are INVALID_INPUT, or with `where` a
    ValueError naming it and the problem, before anything is solved."""
    B = q.shape[0]

    def each(M, check):
        return [check(M)] * B if M.ndim == 2 else [check(M[b]) for b in range(B)]

    errors = [pe or ae for pe, ae in zip(each(P, lambda M: val.p_error(M, dtype)),
                                         each(A, val.a_error))]
    if where is not None:
        for b in range(B):
            val.raise_if(errors[b] or val.vector_error(q[b], l[b], u[b]), where, b)
    session = solver.session()
    out = []
    for b in range(B):
        Pb = P if P.ndim == 2 else P[b]
        Ab = A if A.ndim == 2 else A[b]
        out.append(_host_solve(session, Pb, q[b], Ab, l[b], u[b],
                               None if x0 is None else x0[b], None if y0 is None else y0[b],
                               errors[b]))
    return _stack(out)


def _callback(solver, P, q, A, l, u, *warm):
    """Host side of the pure_callback; inputs carry leading batch axes (size 1 if unbatched).
    Invalid problems come back INVALID_INPUT: nothing here raises on values."""
    dtype = np.asarray(P).dtype
    P, q, A, l, u = (np.asarray(a, dtype=np.float64) for a in (P, q, A, l, u))
    batch = np.broadcast_shapes(P.shape[:-2], q.shape[:-1], A.shape[:-2], l.shape[:-1],
                                u.shape[:-1], *(w.shape[:-1] for w in warm))
    nz, nc = q.shape[-1], l.shape[-1]
    B = int(np.prod(batch))
    shared_P = int(np.prod(P.shape[:-2])) == 1
    shared_A = int(np.prod(A.shape[:-2])) == 1
    Pf = P.reshape(nz, nz) if shared_P else np.broadcast_to(P, (*batch, nz, nz)).reshape(B, nz, nz)
    Af = A.reshape(nc, nz) if shared_A else np.broadcast_to(A, (*batch, nc, nz)).reshape(B, nc, nz)

    def flat(v, n):
        return np.broadcast_to(v, (*batch, n)).reshape(B, n)

    ws = [flat(np.asarray(w, np.float64), w.shape[-1]) for w in warm]
    res = _host_loop(solver, Pf, flat(q, nz), Af, flat(l, nc), flat(u, nc), *ws, dtype=dtype)
    return jax.tree_util.tree_map(lambda a: np.asarray(a).reshape(tuple(batch) + a.shape[1:]),
                                  res)


def _host_solve_qp(solver, P, q, A, l, u, x0, y0, check: bool) -> Solution:
    batch, B = parse_batch({"P": P, "q": q, "A": A, "l": l, "u": u, "x0": x0, "y0": y0})
    if B is not None and "q" not in batch:
        raise ValueError("solve_qp: with a leading batch axis, argument 'q' must carry it")
    one = {k: (v[0] if k in batch else v) for k, v in
           {"P": P, "q": q, "A": A, "l": l, "u": u}.items()}
    validate_qp_shapes(one["P"], one["q"], one["A"], one["l"], one["u"])
    if not _is_traced(P, q, A, l, u, x0, y0):
        dtype = _dtype(P)
        Pn, qn, An, ln, un = (np.asarray(a, dtype=np.float64) for a in (P, q, A, l, u))
        warm = [None if w is None else np.asarray(w, np.float64) for w in (x0, y0)]
        if B is None:
            error = val.matrix_error(Pn, An, dtype)
            if check:
                val.raise_if(error or val.vector_error(qn, ln, un), "solve_qp")
            return _host_solve(solver.session(), Pn, qn, An, ln, un, *warm, error)
        ln = np.broadcast_to(ln, qn.shape[:1] + ln.shape[-1:])
        un = np.broadcast_to(un, qn.shape[:1] + un.shape[-1:])
        warm = [None if w is None else np.broadcast_to(w, (B, w.shape[-1])) for w in warm]
        return _host_loop(solver, Pn, qn, An, ln, un, *warm, dtype=dtype,
                          where="solve_qp" if check else None)
    if B is not None:
        raise ValueError("solve_qp: under jit, pass one problem and use jax.vmap for batches")
    dtype = jnp.result_type(q)
    nz, nc = np.shape(q)[-1], np.shape(l)[-1]
    scalar = jax.ShapeDtypeStruct((), dtype)
    shapes = Solution(jax.ShapeDtypeStruct((nz,), dtype), jax.ShapeDtypeStruct((nc,), dtype),
                      scalar, jax.ShapeDtypeStruct((), jnp.int32),
                      Stats(jax.ShapeDtypeStruct((), jnp.int32), scalar, scalar, scalar))
    warm = [w for w in (x0, y0) if w is not None]
    if len(warm) == 1:
        raise ValueError("solve_qp: pass both 'x0' and 'y0' (or neither) under jit")

    def host(*args):
        res = _callback(solver, *args)
        return jax.tree_util.tree_map(lambda a, s: np.asarray(a).astype(s.dtype), res, shapes)

    return jax.pure_callback(host, shapes, P, q, A, l, u, *warm, vmap_method="expand_dims")


@functools.partial(jax.jit, static_argnames=("solver", "structure"))
def _solve_qp_jit(P, q, A, l, u, x0, y0, solver, structure):
    """One problem (or a vmap of single problems whose P, A differ)."""
    state = _jax_state(_single_problem(solver), P, A, l[None], u[None], q[None], structure)
    return solve(state, q, l, u, x0, y0)


@functools.partial(jax.jit, static_argnames=("solver", "structure"))
def _solve_batch_shared_jit(P, Q, A, L, U, X0, Y0, solver, structure):
    """A batch sharing P, A: one state (rho calibrated on the first few problems)."""
    k = min(CALIBRATION_PROBLEMS, Q.shape[0])
    state = _jax_state(solver, P, A, L[:k], U[:k], Q[:k], structure)
    return solve_batch(state, Q, L, U, X0, Y0)


def _jax_solve_qp(solver, backend, settings, P, q, A, l, u, x0, y0, check, structure
                  ) -> Solution:
    args = {"P": P, "q": q, "A": A, "l": l, "u": u, "x0": x0, "y0": y0}
    batch, B = parse_batch(args)
    one = {k: (v[0] if k in batch else v) for k, v in args.items() if v is not None}
    nz, nc = validate_qp_shapes(one["P"], one["q"], one["A"], one["l"], one["u"])
    _check_vectors("solve_qp", [(n, one.get(n), d) for n, d in (("x0", nz), ("y0", nc))])
    if structure is not None and (structure.nz, structure.nc) != (nz, nc):
        raise ValueError(f"solve_qp: argument 'structure' is for (nz, nc) = "
                         f"{(structure.nz, structure.nc)}, got {(nz, nc)}")
    if check:
        _raise_invalid("solve_qp", batch, B, P, A, q, l, u)
    if structure is None and _needs_structure(solver) and _is_host_array(P) \
            and _is_host_array(A):
        Pn, An = np.asarray(P), np.asarray(A)
        Pu = (Pn != 0).any(0) if "P" in batch else Pn
        Au = (An != 0).any(0) if "A" in batch else An
        host_lu = _is_host_array(l) and _is_host_array(u)
        lu = (np.asarray(l), np.asarray(u)) if host_lu else (None, None)
        structure = detect_structure(Pu, Au, *lu)
        if "A" in batch:  # the rank test above saw the pattern, not every problem's values
            structure = dataclasses.replace(structure, eq_full_rank=False)
    if structure is None:
        structure = dense_structure(nz, nc)
    solver = solver if solver is not None else as_solver(backend, settings, structure)
    dt = float_dtype(P, q, A, l, u)
    x0 = jnp.zeros((nz,), dt) if x0 is None else x0
    y0 = jnp.zeros((nc,), dt) if y0 is None else y0
    vals = [jnp.asarray(a, dt) for a in (P, q, A, l, u, x0, y0)]
    if not batch:
        return _solve_qp_jit(*vals, solver=solver, structure=structure)
    names = ("P", "q", "A", "l", "u", "x0", "y0")
    if "P" not in batch and "A" not in batch and _needs_structure(solver):
        # shared P, A: one state for the batch (the ADMM's calibrated rho, batch-last)
        bv = [v if n in batch or n in ("P", "A") else jnp.broadcast_to(v, (B, *v.shape))
              for n, v in zip(names, vals)]
        return _solve_batch_shared_jit(*bv, solver=solver, structure=structure)
    axes = tuple(0 if n in batch else None for n in names)
    fn = jax.vmap(functools.partial(_solve_qp_jit, solver=solver, structure=structure),
                  in_axes=axes)
    return fn(*vals)


def solve_qp(P, q, A, l, u, *, backend="osqp", settings=None, check: bool = True,
             x0=None, y0=None, structure: QPStructure | None = None) -> Solution:
    """Solves `min 1/2 z'Pz + q'z  s.t.  l <= Az <= u` (the canonical form, see `QP`).

    Args:
      P: [nz, nz] symmetric PSD; q: [nz]; A: [nc, nz]; l, u: [nc] (bounds at or beyond
        +-INF, or +-inf, are infinite); any of them may carry ONE leading batch axis B
        (q must, for host solvers): batched on the JAX solvers (one shared set-up when P and
        A are unbatched), a loop on the host ones.
      backend: "osqp" (default), "clarabel" (the reference), "daqp" (dual active set, dense),
        "jax" (the ADMM, with the equality rows eliminated where that is cheaper), "jax-ipm"
        (the interior point), or a solver object (`OSQP(...)`, `Clarabel(...)`, `DAQP(...)`,
        `Fallback(...)`, `ADMM(...)`, `IPM(...)`, `EqualityEliminated(...)`).
      settings: the settings object of a backend string (`OSQPSettings`,
        `ClarabelSettings`, `DAQPSettings`, `JaxQPSettings`, `IPMSettings`).
      check: concrete arrays with invalid values (`_validate`: NaN anywhere, +-inf in P, q
        or A, l > u, l = +inf, u = -inf, P not symmetric PSD) raise a ValueError naming the
        argument, the entry, what was expected and what came, before any solve or tracing.
        False: no exception; an invalid problem is `Status.INVALID_INPUT`, as it always is
        under tracing (the JAX backends then run only the traced tests, the same ones).
      x0, y0: warm start (OSQP and the ADMM; ignored by the interior points and DAQP, which
        warm-starts from its own working set).
      structure: the QP structure for the ADMM (`qp_structure`); default as in `init`.

    Returns:
      `Solution(x, y, obj, status, stats)`; `x`, `y`, `obj` are NaN unless
      `usable(status)`. A failure is a status, never an exception (invalid input: an
      exception only when concrete and `check`). JAX solvers work under jit, vmap and grad
      (implicit adjoint)."""
    solver = _resolve(backend, settings)
    if solver is not None and is_host(solver):
        if structure is not None:
            raise ValueError("solve_qp: argument 'structure' is for the JAX solvers, got a "
                             "host solver")
        return _host_solve_qp(solver, P, q, A, l, u, x0, y0, check)
    return _jax_solve_qp(solver, backend, settings, P, q, A, l, u, x0, y0, check, structure)
