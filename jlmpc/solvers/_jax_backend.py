"""The JAX-native QP backend: an OSQP-style ADMM that jit-compiles, vmaps and
differentiates (implicit differentiation of the KKT conditions, custom VJP).

Two ways in:

* `solve_qp(P, q, A, l, u, settings)` -- one call, like the CPU backends (also what
  `jlmpc.solvers.solve_qp(..., backend="jax")` runs). Batched arrays (a leading axis on q and
  on any of P, A, l, u) are vmapped.
* `factorize(P, A, l, u, settings) -> Factor` once, then `solve(factor, q, l, u, x0, y0)` many
  times: scaling and the KKT factor are computed once and shared by every problem of a
  `vmap` over (q, l, u) -- the MPC case, where only the initial state changes.

Both are pure functions (`Factor` is a pytree; its settings and structure are static) and
differentiable with respect to P, q, A, l, u for x, y and obj (custom VJP; no forward mode).
Failures are statuses: x, y, obj are NaN unless the status is SOLVED or SOLVED_INACCURATE.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.solvers import _admm, _admm_batched, _admm_shared, _eq_elim
from jlmpc.solvers._admm import QPStructure, Tolerances, dense_structure, detect_structure
from jlmpc.solvers._admm_diff import cotangent_like, factor_cotangent, kkt_vjp
from jlmpc.solvers._precision import highest
from jlmpc.solvers._qp import INF, QPResult, check_qp_values, validate_qp_shapes
from jlmpc.solvers._scaling import ruiz
from jlmpc.solvers._status import Status

__all__ = ["Factor", "JaxQPSettings", "QPStructure", "factorize", "qp_structure", "solve",
           "solve_batch", "solve_qp"]

_RHO_RULES = ("calibrated", "adaptive", "fixed")
_OP_FORMS = ("auto", "dense", "structured")
_ELIMINATE = ("auto", "always", "never")


@dataclass(frozen=True)
class JaxQPSettings:
    """Static configuration of the JAX ADMM (hashable: a jit static argument).

    Tolerances left as None resolve by dtype: eps_abs = eps_rel = 1e-6 (float64) / 1e-4
    (float32); infeasibility tolerances 1e-6 / 1e-4; polish_delta 1e-7 / 1e-4.

    rho_rule:
      "calibrated" (default): `factorize` picks one rho for every problem that shares P, A
        from trial solves of its calibration problems on the ladder `calibrate_rhos` x rho
        (each capped at `calibrate_iter` iterations); the x-update is an explicit shared
        matrix (fast under vmap). Problems not decided after `shared_iter` iterations
        continue with the adaptive rule (per problem). A single unbatched `solve_qp` call
        (nothing to amortise the calibration over) uses "adaptive".
      "adaptive": OSQP's residual-balancing rule from the start, refactorising per problem
        (under vmap the factor is carried per problem: slow for batches).
      "fixed": `rho` throughout, shared explicit x-update.
    check_every: iterations between termination/infeasibility checks (and rho updates).
    fixed_iter: run exactly max_iter iterations of the shared phase with no early exit and
      no adaptive fallback; the status is that of the final check (GPU throughput mode).
    op_form: explicit x-update "dense" (M^-1, M^-1 A'), "structured" (reduced form, for
      large terminal hulls) or "auto" (fewer multiply-adds).
    detect_structure: read the sparsity structure from P and A when they are concrete.
    eliminate_equalities: iterate on the null space of the equality rows (`_eq_elim`):
      "auto" (when the structure knows the row kinds, the equality rows have full row rank
      and the reduced iteration costs fewer multiply-adds), "always" (whenever possible),
      "never". The row kinds are fixed at `factorize`: a later solve whose l, u differ on an
      eliminated equality row gets status NUMERICAL_ERROR.
    """

    max_iter: int = 4000
    eps_abs: float | None = None
    eps_rel: float | None = None
    eps_prim_inf: float | None = None
    eps_dual_inf: float | None = None
    rho: float = 0.1
    sigma: float = 1e-6
    alpha: float = 1.6
    rho_rule: str = "calibrated"
    adaptive_rho_tolerance: float = 5.0
    calibrate_rhos: tuple = tuple(float(10 ** (e / 4)) for e in range(-8, 9))
    calibrate_iter: int = 400
    shared_iter: int = 1000
    fixed_iter: bool = False
    op_form: str = "auto"
    scaling_iters: int = 10
    check_every: int = 10
    polish: bool = True
    polish_delta: float | None = None
    polish_refine_iter: int = 10
    detect_structure: bool = True
    eliminate_equalities: str = "auto"

    def __post_init__(self):
        if self.rho_rule not in _RHO_RULES:
            raise ValueError(f"JaxQPSettings: argument 'rho_rule' must be one of {_RHO_RULES}, "
                             f"got {self.rho_rule!r}")
        if self.op_form not in _OP_FORMS:
            raise ValueError(f"JaxQPSettings: argument 'op_form' must be one of {_OP_FORMS}, "
                             f"got {self.op_form!r}")
        if self.eliminate_equalities not in _ELIMINATE:
            raise ValueError(f"JaxQPSettings: argument 'eliminate_equalities' must be one of "
                             f"{_ELIMINATE}, got {self.eliminate_equalities!r}")
        if len(self.calibrate_rhos) < 1 or not all(float(r) > 0 for r in self.calibrate_rhos):
            raise ValueError(f"JaxQPSettings: argument 'calibrate_rhos' must be a non-empty "
                             f"tuple of positive numbers, got {self.calibrate_rhos!r}")
        for name in ("max_iter", "check_every", "calibrate_iter", "shared_iter"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"JaxQPSettings: argument {name!r} must be >= 1, "
                                 f"got {getattr(self, name)!r}")
        for name in ("rho", "sigma", "adaptive_rho_tolerance"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"JaxQPSettings: argument {name!r} must be > 0, "
                                 f"got {getattr(self, name)!r}")
        if not 0.0 < self.alpha < 2.0:
            raise ValueError(f"JaxQPSettings: argument 'alpha' must be in (0, 2), "
                             f"got {self.alpha!r}")

    def tolerances(self, dtype) -> Tolerances:
        f64 = jnp.dtype(dtype) == jnp.float64

        def pick(v, d64, d32):
            return float(v) if v is not None else (d64 if f64 else d32)

        return Tolerances(pick(self.eps_abs, 1e-6, 1e-4), pick(self.eps_rel, 1e-6, 1e-4),
                          pick(self.eps_prim_inf, 1e-6, 1e-4),
                          pick(self.eps_dual_inf, 1e-6, 1e-4),
                          pick(self.polish_delta, 1e-7, 1e-4))


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["P", "A", "mats", "D", "E", "c", "kind", "fac", "op", "red",
                                "inner"],
                   meta_fields=["settings", "structure", "tol", "eq_rows", "in_rows"])
@dataclass(frozen=True)
class Factor:
    """Set-up data shared by every solve with the same P, A (a pytree).

    P [nz, nz], A [nc, nz]: the raw matrices (gradients flow to them); mats: the scaled,
    permuted structured matrices; D [nz], E [nc], c []: Ruiz scaling (permuted order); kind
    [nc] row kinds as floats (0 ineq, 1 eq, 2 free; permuted); fac: the KKT factor at the
    setup rho; op: the explicit shared x-update (`_admm_shared.SharedOp`, its `rho` the
    calibrated/fixed rho), None for the "adaptive" rule. With the equality rows eliminated
    (`JaxQPSettings.eliminate_equalities`): red is the `_eq_elim.Reduction`, inner the Factor
    of the reduced QP (which holds all the ADMM data; mats ... op are then None) and eq_rows,
    in_rows the static row split. Static: settings, structure, resolved tolerances."""

    P: object
    A: object
    mats: object
    D: object
    E: object
    c: object
    kind: object
    fac: object
    op: object
    red: object = None
    inner: object = None
    settings: JaxQPSettings = field(default_factory=JaxQPSettings)
    structure: QPStructure | None = None
    tol: Tolerances | None = None
    eq_rows: tuple = ()
    in_rows: tuple = ()


def _is_concrete(*arrays) -> bool:
    return not any(isinstance(a, jax.core.Tracer) for a in arrays)


def _float_dtype(*arrays):
    dt = jnp.result_type(*arrays)
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.result_type(float)


def qp_structure(P, A, l=None, u=None) -> QPStructure:
    """The static structure read from concrete P [nz, nz], A [nc, nz] (and l, u [nc] for the
    row kinds). For a batch whose P, A differ in values, pass the union of their patterns
    (e.g. `(P != 0).any(0)`). Valid for every problem whose zeros include these zeros."""
    validate_qp_shapes(P, np.zeros(np.shape(P)[0]), A, np.zeros(np.shape(A)[0]),
                       np.zeros(np.shape(A)[0]))
    return detect_structure(P, A, l, u)


def _check_settings(settings):
    if settings is None:
        return JaxQPSettings()
    if not isinstance(settings, JaxQPSettings):
        raise ValueError(f"solve_qp: argument 'settings' must be a JaxQPSettings for backend "
                         f"'jax', got {type(settings).__name__}")
    return settings


def _check_structure(structure, nz, nc):
    if structure is not None and (structure.nz, structure.nc) != (nz, nc):
        raise ValueError(f"solve_qp: argument 'structure' is for (nz, nc) = "
                         f"{(structure.nz, structure.nc)}, got {(nz, nc)}")


def factorize(P, A, l=None, u=None, settings: JaxQPSettings | None = None,
              structure: QPStructure | None = None, q=None) -> Factor:
    """Scales and factorises once for every solve with these P [nz, nz], A [nc, nz].

    l, u [nc] or [k, nc] (optional), q [nz] or [k, nz] (optional, default zeros): one or k
    representative problems. They classify rows as equality/inequality/free for the rho rule
    (from the first problem), and with rho_rule "calibrated" they are the calibration
    problems the shared rho is chosen on (without l, u: rho = settings.rho). Later solves
    may pass other q, l, u. `structure`: as from `qp_structure`; default: read from P and A
    when concrete, else dense (no structure)."""
    settings = _check_settings(settings)
    nz = np.shape(P)[0] if np.ndim(P) == 2 else -1
    if np.ndim(P) != 2 or np.shape(P) != (nz, nz):
        raise ValueError(f"factorize: argument 'P' must have shape (nz, nz), got {np.shape(P)}")
    if np.ndim(A) != 2 or np.shape(A)[1] != nz:
        raise ValueError(f"factorize: argument 'A' must have shape (nc, {nz}), "
                         f"got {np.shape(A)}")
    nc = np.shape(A)[0]
    if (l is None) != (u is None):
        raise ValueError("factorize: arguments 'l' and 'u' must be given together")
    k = None
    for name, v, n in (("l", l, nc), ("u", u, nc), ("q", q, nz)):
        if v is None:
            continue
        if np.ndim(v) == 2 and np.shape(v)[1] == n:
            if k is not None and np.shape(v)[0] != k:
                raise ValueError(f"factorize: argument {name!r} has {np.shape(v)[0]} "
                                 f"calibration problems, expected {k}")
            k = np.shape(v)[0]
        elif np.shape(v) != (n,):
            raise ValueError(f"factorize: argument {name!r} must have shape ({n},) or "
                             f"(k, {n}), got {np.shape(v)}")
    _check_structure(structure, nz, nc)
    if structure is None:
        if settings.detect_structure and _is_concrete(P, A):
            lu_ok = l is not None and _is_concrete(l, u)
            l0 = None if not lu_ok else (np.asarray(l)[0] if np.ndim(l) == 2 else l)
            u0 = None if not lu_ok else (np.asarray(u)[0] if np.ndim(u) == 2 else u)
            structure = detect_structure(P, A, l0, u0)
        else:
            structure = dense_structure(nz, nc)
    if l is not None:
        k = k or 1
        dt = _float_dtype(P, A)
        L = jnp.broadcast_to(jnp.asarray(l, dt), (k, nc))
        U = jnp.broadcast_to(jnp.asarray(u, dt), (k, nc))
        Q = jnp.broadcast_to(jnp.zeros((nz,), dt) if q is None else jnp.asarray(q, dt), (k, nz))
        return _factorize(P, A, L, U, Q, settings, structure)
    return _factorize(P, A, None, None, None, settings, structure)


def _scaled_problem(mats, D, E, c, st: QPStructure, q, l, u, dt):
    """Problem data for one solve in the scaled, permuted space (q [nz], l, u [nc])."""
    vp, rp = np.asarray(st.var_perm, np.int64), np.asarray(st.row_perm, np.int64)
    l, u = _bounds(l, dt), _bounds(u, dt)
    lp, up_ = l[rp], u[rp]
    ls = jnp.where(lp <= -INF, -INF, E * lp)
    us = jnp.where(up_ >= INF, INF, E * up_)
    return _admm.Problem(mats, c * D * jnp.asarray(q, dt)[vp], ls, us, D, E, c)


def _eliminates(settings: JaxQPSettings, st: QPStructure) -> bool:
    """Static decision: run the ADMM on the null space of the equality rows?"""
    if settings.eliminate_equalities == "never" or st.row_kind is None or not st.eq_full_rank:
        return False
    if settings.eliminate_equalities == "always":
        return True
    me = sum(1 for k in st.row_kind if k == _admm.ROW_EQ)
    reduced = _eq_elim.iteration_cost(st.nz - me, st.nc - me)
    return reduced < _admm_shared.iteration_cost(st, _admm_shared.op_form(st, settings.op_form))


def _factorize_reduced(P, A, L, U, Q, settings, st: QPStructure) -> Factor:
    """The Factor of the null-space reduced QP (`_eq_elim`), wrapped with the raw P, A."""
    dt = P.dtype
    eq = tuple(i for i, k in enumerate(st.row_kind) if k == _admm.ROW_EQ)
    ineq = tuple(i for i, k in enumerate(st.row_kind) if k != _admm.ROW_EQ)
    red = _eq_elim.reduce(jax.lax.stop_gradient(P), jax.lax.stop_gradient(A), eq, ineq)
    Lr = Ur = Qr = None
    if L is not None:
        def one(q, l, u):
            return _eq_elim.reduced_data(red, eq, ineq, q, _bounds(l, dt), _bounds(u, dt))[1:]

        Qr, Lr, Ur = jax.vmap(one)(*(jax.lax.stop_gradient(a) for a in (Q, L, U)))
    nw, mI = st.nz - len(eq), len(ineq)
    st_r = dataclasses.replace(dense_structure(nw, mI),
                               row_kind=tuple(st.row_kind[i] for i in ineq))
    inner = _factorize(red.Pr, red.Ar, Lr, Ur, Qr,
                       dataclasses.replace(settings, eliminate_equalities="never"), st_r)
    return Factor(P, A, None, None, None, None, None, None, None, red, inner,
                  settings=settings, structure=st, tol=inner.tol, eq_rows=eq, in_rows=ineq)


@highest
def _factorize(P, A, L, U, Q, settings, st: QPStructure) -> Factor:
    """L, U [k, nc], Q [k, nz]: calibration problems (or None)."""
    dt = _float_dtype(P, A)
    P = jnp.asarray(P, dt)
    A = jnp.asarray(A, dt)
    if _eliminates(settings, st):
        return _factorize_reduced(P, A, L, U, Q, settings, st)
    vp, rp = np.asarray(st.var_perm, np.int64), np.asarray(st.row_perm, np.int64)
    Ps, As = jax.lax.stop_gradient(P), jax.lax.stop_gradient(A)
    Pp = Ps[vp][:, vp]
    Ap = As[rp][:, vp] if st.nc else jnp.zeros((0, st.nz), dt)
    Pt, At, sc = ruiz(Pp, Ap, settings.scaling_iters)
    mats = _admm.to_mats(Pt, At, st)
    if st.row_kind is not None:
        kind = jnp.asarray(np.asarray(st.row_kind, np.float64)[rp], dt)
    elif L is not None:
        lj = jax.lax.stop_gradient(_bounds(L[0], dt))[rp]
        uj = jax.lax.stop_gradient(_bounds(U[0], dt))[rp]
        fl, fu = lj > -INF, uj < INF
        kind = jnp.where(fl & fu & (lj == uj), float(_admm.ROW_EQ),
                         jnp.where(~fl & ~fu, float(_admm.ROW_FREE), 0.0)).astype(dt)
    else:
        kind = jnp.zeros((st.nc,), dt)
    tol = settings.tolerances(dt)
    sigma = jnp.asarray(settings.sigma, dt)
    rho = jnp.asarray(settings.rho, dt)
    op = None
    if settings.rho_rule != "adaptive":
        form = _admm_shared.op_form(st, settings.op_form)
        if settings.rho_rule == "calibrated" and L is not None:
            def pr_fn(q, l, u):
                return _scaled_problem(mats, sc.D, sc.E, sc.c, st, q, l, u, dt)

            Lc, Uc, Qc = (jax.lax.stop_gradient(a) for a in (L, U, Q))
            rho, _ = _admm_shared.calibrate_rho(pr_fn, kind, mats, Qc, Lc, Uc, settings, tol,
                                                st, form, st.nz, st.nc)
            rho = jax.lax.stop_gradient(rho)
        op = _admm_shared.make_op(mats, sigma, rho, kind, st, form)
    fac = _admm.kkt_factor(mats, sigma, _admm.rho_vector(rho, kind, dt), st)
    return Factor(P, A, mats, sc.D, sc.E, sc.c, kind, fac, op, settings=settings, structure=st,
                  tol=tol)


# ----------------------------------------------------------------------------- solve

def _bounds(v, dt):
    v = jnp.asarray(v, dt)
    return jnp.clip(jnp.nan_to_num(v, nan=jnp.nan, posinf=INF, neginf=-INF), -INF, INF)


def _reduced_pre(f: Factor, q, l, u, x0, y0):
    """One problem's reduced data (`_eq_elim`): (b, q_r, l_r, u_r, w0, y0_I)."""
    dt = f.P.dtype
    ineq = np.asarray(f.in_rows, np.int64)
    q = jnp.asarray(q, dt)
    l, u = _bounds(l, dt), _bounds(u, dt)
    b, qr, lr, ur = _eq_elim.reduced_data(f.red, f.eq_rows, f.in_rows, q, l, u)
    w0 = f.red.Z.T @ (jnp.asarray(x0, dt) - f.red.G @ b)
    return b, qr, lr, ur, w0, jnp.asarray(y0, dt)[ineq]


def _reduced_post(f: Factor, q, l, u, b, inner_out, inner_masks):
    """The full problem's (out, masks) from the reduced solution of one problem."""
    dt = f.P.dtype
    eq, ineq = np.asarray(f.eq_rows, np.int64), np.asarray(f.in_rows, np.int64)
    q = jnp.asarray(q, dt)
    l, u = _bounds(l, dt), _bounds(u, dt)
    (w, yI, _, status, k), (lo_r, up_r) = inner_out, inner_masks
    x, y = _eq_elim.recover(f.red, f.P, f.A, f.eq_rows, f.in_rows, q, b, w, yI)
    not_eq = jnp.any(l[eq] != u[eq])  # the factor was built for equalities on these rows
    status = jnp.where(not_eq, jnp.int32(Status.NUMERICAL_ERROR), status)
    ok = (status == Status.SOLVED) | (status == Status.SOLVED_INACCURATE)
    yE = y[eq]
    lo = jnp.zeros(l.shape, bool).at[ineq].set(lo_r).at[eq].set(yE < 0)
    up = jnp.zeros(l.shape, bool).at[ineq].set(up_r).at[eq].set(yE >= 0)
    obj = 0.5 * x @ (f.P @ x) + q @ x
    nan = jnp.asarray(jnp.nan, dt)
    out = (jnp.where(ok, x, nan), jnp.where(ok, y, nan), jnp.where(ok, obj, nan),
           status.astype(jnp.int32), k)
    return out, (lo, up)


def _prepare(f: Factor, q, l, u, x0, y0):
    """Scaled, permuted problem and warm start of one solve."""
    st = f.structure
    dt = f.D.dtype
    vp, rp = np.asarray(st.var_perm, np.int64), np.asarray(st.row_perm, np.int64)
    pr = _scaled_problem(f.mats, f.D, f.E, f.c, st, jnp.asarray(q, dt), l, u, dt)
    x0s = jnp.asarray(x0, dt)[vp] / f.D
    y0s = f.c * jnp.asarray(y0, dt)[rp] / f.E
    return pr, x0s, y0s


def _phases(cfg: JaxQPSettings):
    """(phase2, cap): whether an adaptive phase follows the shared one, and its cap."""
    phase2 = cfg.rho_rule == "calibrated" and not cfg.fixed_iter \
        and cfg.shared_iter < cfg.max_iter
    return phase2, (cfg.shared_iter if phase2 else cfg.max_iter)


def _iterate(f: Factor, pr, x0s, y0s, start=None) -> _admm.State:
    """The ADMM phases of one solve (start: the state after a batched shared phase)."""
    st, cfg, tol = f.structure, f.settings, f.tol
    dt = f.D.dtype
    if f.op is None:  # adaptive rule from the start
        return _admm.run_admm(pr, f.kind, x0s, y0s, f.fac, jnp.asarray(cfg.rho, dt), cfg, tol,
                              st)
    phase2, cap = _phases(cfg)
    s = start
    if s is None:
        form = _admm_shared.op_form(st, cfg.op_form)
        s = _admm_shared.run_shared(pr, f.kind, x0s, y0s, f.op, cfg, tol, st, form, cap,
                                    fixed=cfg.fixed_iter, final=not phase2)
    if phase2:  # stragglers only: under vmap the loop runs while any problem is undecided
        s = _admm.run_admm(pr, f.kind, x0s, y0s, f.fac, f.op.rho, cfg, tol, st, start=s)
    return s


def _finish(f: Factor, pr, q, s: _admm.State):
    """Polishing, unscaling, NaN for failures: (x, y, obj, status, iterations), masks."""
    st, cfg, tol = f.structure, f.settings, f.tol
    dt = f.D.dtype
    vp, rp = np.asarray(st.var_perm, np.int64), np.asarray(st.row_perm, np.int64)
    q = jnp.asarray(q, dt)
    x, z, y, status = s.x, s.z, s.y, s.status
    solved = (status == Status.SOLVED) | (status == Status.SOLVED_INACCURATE)
    if cfg.polish:
        xp, zp, yp, _, _ = _admm.polish(pr, x, z, y, f.kind, tol, cfg.polish_refine_iter, st)
        r0 = _admm.residuals(pr, x, z, y, st)
        r1 = _admm.residuals(pr, xp, zp, yp, st)
        ep = tol.eps_abs + tol.eps_rel * r0[2]
        ed = tol.eps_abs + tol.eps_rel * r0[3]
        good = (solved & (r1[0] <= jnp.maximum(r0[0], ep)) & (r1[1] <= jnp.maximum(r0[1], ed))
                & jnp.all(jnp.isfinite(xp)) & jnp.all(jnp.isfinite(yp)))
        x = jnp.where(good, xp, x)
        z = jnp.where(good, zp, z)
        y = jnp.where(good, yp, y)
        status = jnp.where(good, jnp.int32(Status.SOLVED), status)
    lo, up = _admm.active_masks(pr, z, y, f.kind)
    ivp, irp = np.argsort(vp), np.argsort(rp)  # static inverse permutations (gathers)
    xo = (f.D * x)[ivp]
    yo = (f.E * y / f.c)[irp]
    loo, upo = lo[irp], up[irp]
    ok = (status == Status.SOLVED) | (status == Status.SOLVED_INACCURATE)
    obj = 0.5 * xo @ (f.P @ xo) + q @ xo
    nan = jnp.asarray(jnp.nan, dt)
    out = (jnp.where(ok, xo, nan), jnp.where(ok, yo, nan), jnp.where(ok, obj, nan),
           status.astype(jnp.int32), s.k.astype(jnp.int32))
    return out, (loo, upo)


@highest
def _solve_impl(f: Factor, q, l, u, x0, y0):
    """Returns (x, y, obj, status, iterations) and the active masks (original row order)."""
    if f.red is not None:
        b, qr, lr, ur, w0, y0r = _reduced_pre(f, q, l, u, x0, y0)
        return _reduced_post(f, q, l, u, b, *_solve_impl(f.inner, qr, lr, ur, w0, y0r))
    pr, x0s, y0s = _prepare(f, q, l, u, x0, y0)
    return _finish(f, pr, q, _iterate(f, pr, x0s, y0s))


@highest
def _solve_batch_impl(f: Factor, Q, L, U, X0, Y0):
    """`_solve_impl` for a batch [B, ...] sharing the factor: the shared phase runs batch-last
    with compaction (`_admm_batched`); set-up, adaptive fallback and polishing are vmapped."""
    if f.red is not None:
        b, qr, lr, ur, w0, y0r = jax.vmap(_reduced_pre, in_axes=(None, 0, 0, 0, 0, 0))(
            f, Q, L, U, X0, Y0)
        inner = _solve_batch_impl(f.inner, qr, lr, ur, w0, y0r)
        return jax.vmap(_reduced_post, in_axes=(None, 0, 0, 0, 0, 0, 0))(f, Q, L, U, b, *inner)
    each = (None, 0, 0, 0, 0, 0)
    if f.op is None:
        return jax.vmap(_solve_impl, in_axes=each)(f, Q, L, U, X0, Y0)
    st, cfg = f.structure, f.settings

    def prep(q, l, u, x0, y0):
        pr, x0s, y0s = _prepare(f, q, l, u, x0, y0)
        return pr.q, pr.l, pr.u, x0s, y0s

    qs, ls, us, x0s, y0s = jax.vmap(prep)(Q, L, U, X0, Y0)
    phase2, cap = _phases(cfg)
    shared = _admm.Problem(f.mats, None, None, None, f.D, f.E, f.c)
    x, z, y, k, status = _admm_batched.run_shared_batched(
        shared._replace(q=qs.T, l=ls.T, u=us.T), f.kind, x0s.T, y0s.T, f.op, cfg, f.tol, st,
        _admm_shared.op_form(st, cfg.op_form), cap, final=not phase2)
    start = _admm.State(x.T, z.T, y.T, jnp.zeros_like(x.T), jnp.zeros_like(y.T), k, status,
                        jnp.broadcast_to(f.op.rho, k.shape), None)

    def fallback(start):  # the adaptive phase, vmapped: only when some problem needs it
        def one(qs, ls, us, x0s, y0s, s0):
            return _iterate(f, shared._replace(q=qs, l=ls, u=us), x0s, y0s, start=s0)

        s = jax.vmap(one)(qs, ls, us, x0s, y0s, start)
        return s._replace(fac=None, rho=start.rho)

    if phase2:
        start = jax.lax.cond(jnp.any(status == Status.NOT_RUN), fallback, lambda s: s, start)

    def finish(q, qs, ls, us, s):
        return _finish(f, shared._replace(q=qs, l=ls, u=us), q, s)

    return jax.vmap(finish)(Q, qs, ls, us, start)


@jax.custom_vjp
def _solve(f: Factor, q, l, u, x0, y0):
    return _solve_impl(f, q, l, u, x0, y0)[0]


def _solve_fwd(f, q, l, u, x0, y0):
    out, (lo, up) = _solve_impl(f, q, l, u, x0, y0)
    return out, (f, q, out[0], out[1], lo, up, l, u, x0, y0)


@highest
def _solve_bwd(res, g):
    f, q, x, y, lo, up, l, u, x0, y0 = res
    gx, gy, gobj = g[0], g[1], g[2]
    dt = x.dtype
    gP, gq, gA, gl, gu = kkt_vjp(f.P, f.A, jnp.asarray(q, dt), x, y, lo, up,
                                 gx.astype(dt), gy.astype(dt), jnp.asarray(gobj, dt))
    return (factor_cotangent(f, gP, gA), cotangent_like(gq, q), cotangent_like(gl, l),
            cotangent_like(gu, u), jnp.zeros_like(x0), jnp.zeros_like(y0))


_solve.defvjp(_solve_fwd, _solve_bwd)


@jax.custom_vjp
def _solve_batch(f: Factor, Q, L, U, X0, Y0):
    return _solve_batch_impl(f, Q, L, U, X0, Y0)[0]


def _solve_batch_fwd(f, Q, L, U, X0, Y0):
    out, (lo, up) = _solve_batch_impl(f, Q, L, U, X0, Y0)
    return out, (f, Q, out[0], out[1], lo, up, L, U, X0, Y0)


@highest
def _solve_batch_bwd(res, g):
    """Per-problem KKT VJPs (vmapped); the shared P, A get the sum over the batch."""
    f, Q, X, Y, LO, UP, L, U, X0, Y0 = res
    dt = X.dtype

    def one(q, x, y, lo, up, gx, gy, gobj):
        return kkt_vjp(f.P, f.A, q, x, y, lo, up, gx, gy, gobj)

    gP, gQ, gA, gL, gU = jax.vmap(one)(jnp.asarray(Q, dt), X, Y, LO, UP, g[0].astype(dt),
                                       g[1].astype(dt), jnp.asarray(g[2], dt))
    return (factor_cotangent(f, gP.sum(0), gA.sum(0)), cotangent_like(gQ, Q),
            cotangent_like(gL, L), cotangent_like(gU, U), jnp.zeros_like(X0),
            jnp.zeros_like(Y0))


_solve_batch.defvjp(_solve_batch_fwd, _solve_batch_bwd)


def solve_batch(factor: Factor, Q, L, U, X0=None, Y0=None) -> QPResult:
    """Solves a batch of QPs with the factor's P, A: Q [B, nz], L, U [B, nc] (a single
    [nz] / [nc] row is broadcast); warm starts X0 [B, nz], Y0 [B, nc]. Results equal
    `vmap(solve, in_axes=(None, 0, 0, 0))` problem by problem (same iterations and statuses),
    but the shared phase runs batch-last with compaction of the slow problems
    (`_admm_batched`), so the batch does not cost B x its slowest problem. Differentiable
    (custom VJP, per-problem KKT). Not for use under an outer `vmap` over problems (use
    `solve` there). Returns QPResult with a leading axis B."""
    st = factor.structure
    shapes = {"Q": (Q, st.nz), "L": (L, st.nc), "U": (U, st.nc), "X0": (X0, st.nz),
              "Y0": (Y0, st.nc)}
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
    dt = factor.P.dtype

    def full(v, n):
        v = jnp.zeros((n,), dt) if v is None else jnp.asarray(v, dt)
        return jnp.broadcast_to(v, (B, n))

    return QPResult(*_solve_batch(factor, full(Q, st.nz), full(L, st.nc), full(U, st.nc),
                                  full(X0, st.nz), full(Y0, st.nc)))


def solve(factor: Factor, q, l, u, x0=None, y0=None) -> QPResult:
    """Solves one QP with the factor's P, A: q [nz], l, u [nc]; warm start x0 [nz], y0 [nc]
    (OSQP sign convention), default zeros. vmap over (q, l, u, x0, y0) shares the factor.

    Returns QPResult(x [nz], y [nc], obj [], status [] int32, iterations [] int32)."""
    st = factor.structure
    for name, v, n in (("q", q, st.nz), ("l", l, st.nc), ("u", u, st.nc),
                       ("x0", x0, st.nz), ("y0", y0, st.nc)):
        if v is not None and np.shape(v) != (n,):
            raise ValueError(f"solve: argument {name!r} must have shape ({n},), "
                             f"got {tuple(np.shape(v))}")
    dt = factor.P.dtype
    x0 = jnp.zeros((st.nz,), dt) if x0 is None else jnp.asarray(x0, dt)
    y0 = jnp.zeros((st.nc,), dt) if y0 is None else jnp.asarray(y0, dt)
    return QPResult(*_solve(factor, jnp.asarray(q, dt), jnp.asarray(l, dt), jnp.asarray(u, dt),
                            x0, y0))


@functools.partial(jax.jit, static_argnames=("settings", "structure"))
def _solve_qp_jit(P, q, A, l, u, x0, y0, settings, structure):
    """One problem (or a vmap of single problems whose P, A differ)."""
    if settings.rho_rule == "calibrated":  # nothing to amortise a calibration over
        settings = dataclasses.replace(settings, rho_rule="adaptive")
    f = _factorize(P, A, l[None], u[None], q[None], settings, structure)
    return solve(f, q, l, u, x0, y0)


CALIBRATION_PROBLEMS = 8


@functools.partial(jax.jit, static_argnames=("settings", "structure"))
def _solve_batch_shared_jit(P, Q, A, L, U, X0, Y0, settings, structure):
    """A batch sharing P, A: one factor (calibrated on the first few problems), vmap solve."""
    k = min(CALIBRATION_PROBLEMS, Q.shape[0])
    f = _factorize(P, A, L[:k], U[:k], Q[:k], settings, structure)
    return solve_batch(f, Q, L, U, X0, Y0)


_ARG_NDIM = {"P": 2, "q": 1, "A": 2, "l": 1, "u": 1, "x0": 1, "y0": 1}


def solve_qp(P, q, A, l, u, settings: JaxQPSettings | None = None, check: bool = True, *,
             x0=None, y0=None, structure: QPStructure | None = None) -> QPResult:
    """Solves `min 1/2 z'Pz + q'z  s.t.  l <= Az <= u` with the JAX ADMM.

    P [nz, nz], q [nz], A [nc, nz], l, u [nc] (bounds at or beyond +-INF, or +-inf, are
    infinite); any of them may carry one leading batch axis B (then q must, or the others
    do), which is vmapped. x0, y0: optional warm start. Works under jit, vmap and grad.
    Returns QPResult with jax arrays (status, iterations int32)."""
    settings = _check_settings(settings)
    args = {"P": P, "q": q, "A": A, "l": l, "u": u, "x0": x0, "y0": y0}
    batch = {}
    for name, v in args.items():
        if v is None:
            continue
        nd = np.ndim(v)
        if nd == _ARG_NDIM[name] + 1:
            batch[name] = np.shape(v)[0]
        elif nd != _ARG_NDIM[name]:
            want = "(nz, nz)" if name == "P" else "(nc, nz)" if name == "A" else \
                "(nz,)" if name in ("q", "x0") else "(nc,)"
            raise ValueError(f"solve_qp: argument {name!r} must have shape {want} (or with a "
                             f"leading batch axis), got {tuple(np.shape(v))}")
    sizes = set(batch.values())
    if len(sizes) > 1:
        raise ValueError(f"solve_qp: batch sizes differ between arguments: {batch}")
    one = {k: (v[0] if k in batch else v) for k, v in args.items() if v is not None}
    nz, nc = validate_qp_shapes(one["P"], one["q"], one["A"], one["l"], one["u"])
    for name, n in (("x0", nz), ("y0", nc)):
        if name in one and np.shape(one[name]) != (n,):
            raise ValueError(f"solve_qp: argument {name!r} must have shape ({n},), "
                             f"got {tuple(np.shape(one[name]))}")
    _check_structure(structure, nz, nc)
    concrete = _is_concrete(P, q, A, l, u)
    if check and concrete:
        Pn, ln, un = np.asarray(P), np.asarray(l), np.asarray(u)
        B = sizes.pop() if sizes else None
        for b in range(B or 1):
            check_qp_values(Pn[b] if "P" in batch else Pn, ln[b] if "l" in batch else ln,
                            un[b] if "u" in batch else un)
    if structure is None and settings.detect_structure and _is_concrete(P, A):
        Pn, An = np.asarray(P), np.asarray(A)
        Pu = (Pn != 0).any(0) if "P" in batch else Pn
        Au = (An != 0).any(0) if "A" in batch else An
        lu = (np.asarray(l), np.asarray(u)) if _is_concrete(l, u) else (None, None)
        structure = detect_structure(Pu, An if "A" not in batch else Au, *lu)
        if "A" in batch:  # the rank test above saw the pattern, not every problem's values
            structure = dataclasses.replace(structure, eq_full_rank=False)
    if structure is None:
        structure = dense_structure(nz, nc)
    dt = _float_dtype(P, q, A, l, u)
    x0 = jnp.zeros((nz,), dt) if x0 is None else x0
    y0 = jnp.zeros((nc,), dt) if y0 is None else y0
    vals = [jnp.asarray(a, dt) for a in (P, q, A, l, u, x0, y0)]
    if not batch:
        return _solve_qp_jit(*vals, settings=settings, structure=structure)
    names = ("P", "q", "A", "l", "u", "x0", "y0")
    if "P" not in batch and "A" not in batch:  # shared P, A: one factor for the batch
        B = next(iter(batch.values()))
        bv = [v if n in batch or n in ("P", "A") else jnp.broadcast_to(v, (B, *v.shape))
              for n, v in zip(names, vals)]
        return _solve_batch_shared_jit(*bv, settings=settings, structure=structure)
    axes = tuple(0 if n in batch else None for n in names)
    fn = jax.vmap(functools.partial(_solve_qp_jit, settings=settings, structure=structure),
                  in_axes=axes)
    return fn(*vals)
