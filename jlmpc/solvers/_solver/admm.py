"""The JAX ADMM (`ADMM`): OSQP's algorithm written for batches. jit-compiles, vmaps, and
differentiates through the implicit adjoint (`jlmpc.solvers._adjoint`).

`init` scales (Ruiz) and factorises once for every solve with the same P, A and picks the
rho rule's data: with `RhoRule.CALIBRATED` one rho for every problem sharing P, A, chosen on
calibration problems from a ladder of trial solves, and the x-update as an explicit shared
matrix (`admm_shared`), so under `vmap` over (q, l, u) the whole batch shares it (the MPC
case: only the initial-state rows change). Problems not decided after `shared_iter`
iterations continue with OSQP's adaptive rule (`admm_core.adaptive_interval`), per problem.
`solve_batch` runs the shared phase batch-last with compaction (`_iterate.run_compacted`), so
a batch costs about its mean iteration count, not its maximum; results equal `vmap(solve)`
problem by problem. Polishing (OSQP's: the equality-constrained QP on the guessed active set
with iterative refinement) is accepted only where it does not increase the residuals.

Statuses as OSQP's; x, y, obj NaN unless SOLVED or SOLVED_INACCURATE. Stats: iterations, the
unscaled primal and dual residuals (infinity norms) of the returned point; no duality gap
(NaN). Equality rows are handled by rho (x 1e3); eliminating them exactly is a separate
transform (`EqualityEliminated`, chosen for `backend="jax"` by `_solve.as_solver`).
"""

from __future__ import annotations

import enum
import functools
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.solvers._iterate import RUNNING, run, run_compacted, run_fixed
from jlmpc.solvers._linalg.precision import highest
from jlmpc.solvers._qp import INF, ROW_EQ, ROW_FREE, clip_bounds, float_dtype
from jlmpc.solvers._solution import Solution, Stats, Status
from jlmpc.solvers._solver import admm_core as core
from jlmpc.solvers._solver import admm_shared as shared
from jlmpc.solvers._solver.admm_structure import QPStructure, kkt_factor, to_mats
from jlmpc.solvers._transforms.scaling import ruiz


class RhoRule(enum.Enum):
    """How `init` chooses rho (see `JaxQPSettings`)."""

    CALIBRATED = "calibrated"
    ADAPTIVE = "adaptive"
    FIXED = "fixed"


class OpForm(enum.Enum):
    """The explicit x-update of the shared phase: by cost (AUTO), dense or structured."""

    AUTO = "auto"
    DENSE = "dense"
    STRUCTURED = "structured"


class Eliminate(enum.Enum):
    """Equality elimination for `backend="jax"` (read by the solver selection)."""

    AUTO = "auto"
    ALWAYS = "always"
    NEVER = "never"


def _as_enum(cls, name, v):
    if isinstance(v, cls):
        return v
    try:
        return cls(v)
    except ValueError:
        choices = tuple(e.value for e in cls)
        raise ValueError(f"JaxQPSettings: argument {name!r} must be one of {choices}, "
                         f"got {v!r}") from None


@dataclass(frozen=True)
class JaxQPSettings:
    """Static configuration of the JAX ADMM (hashable: a jit static argument).

    Tolerances left as None resolve by dtype: eps_abs = eps_rel = 1e-6 (float64) / 1e-4
    (float32); infeasibility tolerances 1e-6 / 1e-4; polish_delta 1e-7 / 1e-4.

    rho_rule (`RhoRule` or its value):
      "calibrated" (default): `init` picks one rho for every problem that shares P, A from
        trial solves of its calibration problems on the ladder `calibrate_rhos` x rho (each
        capped at `calibrate_iter` iterations); the x-update is an explicit shared matrix
        (fast under vmap). Problems not decided after `shared_iter` iterations continue with
        the adaptive rule (per problem). A single unbatched `solve_qp` call (nothing to
        amortise the calibration over) uses "adaptive".
      "adaptive": OSQP's residual-balancing rule from the start, refactorising per problem
        (under vmap the factor is carried per problem: slow for batches).
      "fixed": `rho` throughout, shared explicit x-update.
    calibrate_batch: how many ladder rhos the calibration tries at once (`lax.map`'s
      batch_size): None (default) = all of them on an accelerator (one vmapped trial: the
      set-up's latency is one trial's, not the ladder's), 1 on the CPU (sequential: a trial
      stops when its problems are decided, where a vmapped one runs to the slowest rho).
    check_every: iterations between termination/infeasibility checks (and rho updates).
    fixed_iter: run exactly max_iter iterations of the shared phase with no early exit and
      no adaptive fallback; the status is that of the final check (GPU throughput mode).
    op_form (`OpForm`): explicit x-update "dense" (M^-1, M^-1 A'), "structured" (reduced
      form, for large terminal hulls) or "auto" (fewer multiply-adds).
    eliminate_equalities (`Eliminate`), read by `backend="jax"`'s solver selection: iterate
      on the null space of the equality rows (`EqualityEliminated`): "auto" (when the
      structure knows the row kinds, the equality rows have full row rank and the reduced
      iteration costs fewer multiply-adds), "always" (whenever possible), "never".
    """

    max_iter: int = 4000
    eps_abs: float | None = None
    eps_rel: float | None = None
    eps_prim_inf: float | None = None
    eps_dual_inf: float | None = None
    rho: float = 0.1
    sigma: float = 1e-6
    alpha: float = 1.6
    rho_rule: RhoRule = RhoRule.CALIBRATED
    adaptive_rho_tolerance: float = 5.0
    calibrate_rhos: tuple = tuple(float(10 ** (e / 4)) for e in range(-8, 9))
    calibrate_iter: int = 400
    calibrate_batch: int | None = None
    shared_iter: int = 1000
    fixed_iter: bool = False
    op_form: OpForm = OpForm.AUTO
    scaling_iters: int = 10
    check_every: int = 10
    polish: bool = True
    polish_delta: float | None = None
    polish_refine_iter: int = 3
    eliminate_equalities: Eliminate = Eliminate.AUTO

    def __post_init__(self):
        for name, cls in (("rho_rule", RhoRule), ("op_form", OpForm),
                          ("eliminate_equalities", Eliminate)):
            object.__setattr__(self, name, _as_enum(cls, name, getattr(self, name)))
        if len(self.calibrate_rhos) < 1 or not all(float(r) > 0 for r in self.calibrate_rhos):
            raise ValueError(f"JaxQPSettings: argument 'calibrate_rhos' must be a non-empty "
                             f"tuple of positive numbers, got {self.calibrate_rhos!r}")
        if self.calibrate_batch is not None and (not isinstance(self.calibrate_batch, int)
                                                 or self.calibrate_batch < 1):
            raise ValueError(f"JaxQPSettings: argument 'calibrate_batch' must be None or an "
                             f"int >= 1, got {self.calibrate_batch!r}")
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

    def tolerances(self, dtype) -> core.Tolerances:
        f64 = jnp.dtype(dtype) == jnp.float64

        def pick(v, d64, d32):
            return float(v) if v is not None else (d64 if f64 else d32)

        return core.Tolerances(pick(self.eps_abs, 1e-6, 1e-4), pick(self.eps_rel, 1e-6, 1e-4),
                               pick(self.eps_prim_inf, 1e-6, 1e-4),
                               pick(self.eps_dual_inf, 1e-6, 1e-4),
                               pick(self.polish_delta, 1e-7, 1e-4))

    @property
    def form_name(self) -> str:
        return self.op_form.value


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["P", "A", "mats", "D", "E", "c", "kind", "fac", "op"],
                   meta_fields=["settings", "structure", "tol"])
@dataclass(frozen=True)
class ADMMState:
    """What `ADMM.init` computes once for every solve with the same P, A (a pytree).

    P [nz, nz], A [nc, nz]: the raw matrices (the adjoint's cotangents go to them); mats: the
    scaled, permuted structured matrices; D [nz], E [nc], c []: Ruiz scaling (permuted
    order); kind [nc]: row kinds as floats (permuted); fac: the KKT factor at the set-up
    rho; op: the explicit shared x-update (`admm_shared.SharedOp`, its `rho` the calibrated
    or fixed rho), None for the adaptive rule. Static: settings, structure, tolerances."""

    P: object
    A: object
    mats: object
    D: object
    E: object
    c: object
    kind: object
    fac: object
    op: object
    settings: JaxQPSettings = field(default_factory=JaxQPSettings)
    structure: QPStructure | None = None
    tol: core.Tolerances | None = None


def _scaled_problem(mats, D, E, c, st: QPStructure, q, l, u, dt) -> core.Problem:
    """Problem data for one solve in the scaled, permuted space (q [nz], l, u [nc])."""
    vp, rp = np.asarray(st.var_perm, np.int64), np.asarray(st.row_perm, np.int64)
    l, u = clip_bounds(l, dt), clip_bounds(u, dt)
    lp, up_ = l[rp], u[rp]
    ls = jnp.where(lp <= -INF, -INF, E * lp)
    us = jnp.where(up_ >= INF, INF, E * up_)
    return core.Problem(mats, c * D * jnp.asarray(q, dt)[vp], ls, us, D, E, c)


def _phases(cfg: JaxQPSettings):
    """(phase2, cap): whether an adaptive phase follows the shared one, and its cap."""
    phase2 = cfg.rho_rule is RhoRule.CALIBRATED and not cfg.fixed_iter \
        and cfg.shared_iter < cfg.max_iter
    return phase2, (cfg.shared_iter if phase2 else cfg.max_iter)


def _form(s: ADMMState) -> str:
    return shared.op_form(s.structure, s.settings.form_name)


@dataclass(frozen=True)
class ADMM:
    """The JAX ADMM solver object (module docstring); `settings` a `JaxQPSettings`."""

    settings: JaxQPSettings = field(default_factory=JaxQPSettings)

    # ---- set-up ---------------------------------------------------------------------------
    @highest
    def init(self, P, A, L, U, Q, structure: QPStructure) -> ADMMState:
        """L, U [k, nc], Q [k, nz]: calibration problems (or None: rho = settings.rho)."""
        settings, st = self.settings, structure
        dt = float_dtype(P, A)
        P = jnp.asarray(P, dt)
        A = jnp.asarray(A, dt)
        vp, rp = np.asarray(st.var_perm, np.int64), np.asarray(st.row_perm, np.int64)
        Ps, As = jax.lax.stop_gradient(P), jax.lax.stop_gradient(A)
        Pp = Ps[vp][:, vp]
        Ap = As[rp][:, vp] if st.nc else jnp.zeros((0, st.nz), dt)
        Pt, At, sc = ruiz(Pp, Ap, settings.scaling_iters)
        mats = to_mats(Pt, At, st)
        if st.row_kind is not None:
            kind = jnp.asarray(np.asarray(st.row_kind, np.float64)[rp], dt)
        elif L is not None:
            lj = jax.lax.stop_gradient(clip_bounds(L[0], dt))[rp]
            uj = jax.lax.stop_gradient(clip_bounds(U[0], dt))[rp]
            fl, fu = lj > -INF, uj < INF
            kind = jnp.where(fl & fu & (lj == uj), float(ROW_EQ),
                             jnp.where(~fl & ~fu, float(ROW_FREE), 0.0)).astype(dt)
        else:
            kind = jnp.zeros((st.nc,), dt)
        tol = settings.tolerances(dt)
        sigma = jnp.asarray(settings.sigma, dt)
        rho = jnp.asarray(settings.rho, dt)
        op = None
        if settings.rho_rule is not RhoRule.ADAPTIVE:
            form = shared.op_form(st, settings.form_name)
            if settings.rho_rule is RhoRule.CALIBRATED and L is not None:
                def pr_fn(q, l, u):
                    return _scaled_problem(mats, sc.D, sc.E, sc.c, st, q, l, u, dt)

                Lc, Uc, Qc = (jax.lax.stop_gradient(a) for a in (L, U, Q))
                rho, _ = shared.calibrate_rho(pr_fn, kind, mats, Qc, Lc, Uc, settings, tol,
                                              st, form, st.nz, st.nc)
                rho = jax.lax.stop_gradient(rho)
            op = shared.make_op(mats, sigma, rho, kind, st, form)
        fac = kkt_factor(mats, sigma, core.rho_vector(rho, kind, dt), st)
        return ADMMState(P, A, mats, sc.D, sc.E, sc.c, kind, fac, op, settings=settings,
                         structure=st, tol=tol)

    # ---- one problem ----------------------------------------------------------------------
    @staticmethod
    def _prepare(s: ADMMState, q, l, u, x0, y0):
        """Scaled, permuted problem and warm start of one solve."""
        st = s.structure
        dt = s.D.dtype
        vp, rp = np.asarray(st.var_perm, np.int64), np.asarray(st.row_perm, np.int64)
        pr = _scaled_problem(s.mats, s.D, s.E, s.c, st, jnp.asarray(q, dt), l, u, dt)
        x0s = jnp.asarray(x0, dt)[vp] / s.D
        y0s = s.c * jnp.asarray(y0, dt)[rp] / s.E
        return pr, x0s, y0s

    @staticmethod
    def _adaptive(s: ADMMState, pr, start: core.State) -> core.State:
        """OSQP's adaptive rule from `start` (per problem)."""
        cfg = s.settings
        interval = core.adaptive_interval(pr, s.kind, s.fac, cfg, s.tol, s.structure,
                                          adaptive=cfg.rho_rule is not RhoRule.FIXED)
        return run(interval, start, cfg.max_iter)

    @classmethod
    def _iterate(cls, s: ADMMState, pr, x0s, y0s, start=None) -> core.State:
        """The ADMM phases of one solve (start: the state after a batched shared phase)."""
        st, cfg, tol = s.structure, s.settings, s.tol
        dt = s.D.dtype
        if s.op is None:  # adaptive rule from the start
            s0 = core.initial_state(pr, x0s, y0s, st, jnp.asarray(cfg.rho, dt), s.fac)
            return cls._adaptive(s, pr, s0)
        phase2, cap = _phases(cfg)
        it = start
        if it is None:
            it = shared.run_shared(pr, s.kind, x0s, y0s, s.op, cfg, tol, st, _form(s), cap,
                                   fixed=cfg.fixed_iter, final=not phase2)
        if phase2:  # stragglers only: under vmap the loop runs while any problem is undecided
            it = cls._adaptive(s, pr, it._replace(rho=jnp.asarray(s.op.rho, dt), fac=s.fac))
        return it

    @staticmethod
    def _finish(s: ADMMState, pr, q, it: core.State):
        """Polishing, unscaling, NaN for failures: (Solution, active masks)."""
        st, cfg, tol = s.structure, s.settings, s.tol
        dt = s.D.dtype
        vp, rp = np.asarray(st.var_perm, np.int64), np.asarray(st.row_perm, np.int64)
        q = jnp.asarray(q, dt)
        x, z, y, status = it.x, it.z, it.y, it.status
        prim, dual = it.prim_res, it.dual_res
        solved = (status == Status.SOLVED) | (status == Status.SOLVED_INACCURATE)
        if cfg.polish:
            xp, zp, yp, _, _ = core.polish(pr, x, z, y, s.kind, tol, cfg.polish_refine_iter,
                                           st)
            r0 = core.residuals(pr, x, z, y, st)
            r1 = core.residuals(pr, xp, zp, yp, st)
            ep = tol.eps_abs + tol.eps_rel * r0[2]
            ed = tol.eps_abs + tol.eps_rel * r0[3]
            good = (solved & (r1[0] <= jnp.maximum(r0[0], ep))
                    & (r1[1] <= jnp.maximum(r0[1], ed))
                    & jnp.all(jnp.isfinite(xp)) & jnp.all(jnp.isfinite(yp)))
            x = jnp.where(good, xp, x)
            z = jnp.where(good, zp, z)
            y = jnp.where(good, yp, y)
            prim = jnp.where(good, r1[0], prim)
            dual = jnp.where(good, r1[1], dual)
            status = jnp.where(good, jnp.int32(Status.SOLVED), status)
        lo, up = core.active_masks(pr, z, y, s.kind)
        ivp, irp = np.argsort(vp), np.argsort(rp)  # static inverse permutations (gathers)
        xo = (s.D * x)[ivp]
        yo = (s.E * y / s.c)[irp]
        loo, upo = lo[irp], up[irp]
        ok = (status == Status.SOLVED) | (status == Status.SOLVED_INACCURATE)
        obj = 0.5 * xo @ (s.P @ xo) + q @ xo
        nan = jnp.asarray(jnp.nan, dt)
        stats = Stats(it.k.astype(jnp.int32), prim.astype(dt), dual.astype(dt), nan)
        sol = Solution(jnp.where(ok, xo, nan), jnp.where(ok, yo, nan), jnp.where(ok, obj, nan),
                       status.astype(jnp.int32), stats)
        return sol, (loo, upo)

    @highest
    def solve(self, s: ADMMState, q, l, u, x0, y0):
        """One problem: q [nz], l, u [nc], warm start x0 [nz], y0 [nc]; (Solution, masks)."""
        pr, x0s, y0s = self._prepare(s, q, l, u, x0, y0)
        return self._finish(s, pr, q, self._iterate(s, pr, x0s, y0s))

    # ---- a batch sharing the state --------------------------------------------------------
    @highest
    def solve_batch(self, s: ADMMState, Q, L, U, X0, Y0):
        """`solve` for a batch [B, ...] sharing the state: the shared phase batch-last with
        compaction (`run_compacted`); set-up, adaptive fallback and polishing vmapped."""
        each = (None, 0, 0, 0, 0, 0)
        if s.op is None:
            return jax.vmap(self.solve, in_axes=each)(s, Q, L, U, X0, Y0)
        st, cfg = s.structure, s.settings

        def prep(q, l, u, x0, y0):
            pr, x0s, y0s = self._prepare(s, q, l, u, x0, y0)
            return pr.q, pr.l, pr.u, x0s, y0s

        qs, ls, us, x0s, y0s = jax.vmap(prep)(Q, L, U, X0, Y0)
        phase2, cap = _phases(cfg)
        base = core.Problem(s.mats, None, None, None, s.D, s.E, s.c)
        form = _form(s)

        def cols(data):
            q, l, u = data
            return base._replace(q=q, l=l, u=u)

        data = (qs.T, ls.T, us.T)
        it0 = core.initial_state(cols(data), x0s.T, y0s.T, st)
        if cfg.fixed_iter:
            n_checks = max(1, -(-cap // cfg.check_every))
            steps, last = shared.shared_interval(cols(data), s.op, s.kind, cfg, s.tol, st, form,
                                                 n_checks * cfg.check_every, True)
            it = run_fixed(steps, last, it0, n_checks)
        else:
            def interval(d, it):
                return shared.shared_interval(cols(d), s.op, s.kind, cfg, s.tol, st, form, cap,
                                              not phase2)[1](it)

            it = run_compacted(interval, data, it0, cap)
        start = core.State(it.x.T, it.z.T, it.y.T, it.k, it.status, it.prim_res, it.dual_res,
                           jnp.broadcast_to(s.op.rho, it.k.shape), None)

        def fallback(start):  # the adaptive phase, vmapped: only when some problem needs it
            def one(q, l, u, x0, y0, s0):
                pr = base._replace(q=q, l=l, u=u)
                return self._iterate(s, pr, x0, y0, start=s0)

            out = jax.vmap(one)(qs, ls, us, x0s, y0s, start)
            return out._replace(fac=None, rho=start.rho)

        if phase2:
            start = jax.lax.cond(jnp.any(start.status == RUNNING), fallback, lambda t: t, start)

        def finish(q, qs, ls, us, it):
            return self._finish(s, base._replace(q=qs, l=ls, u=us), q, it)

        return jax.vmap(finish)(Q, qs, ls, us, start)

    # ---- cost model (for the solver selection) ---------------------------------------------
    def iteration_cost(self, st: QPStructure) -> int:
        """Multiply-adds of one shared-phase iteration on this structure."""
        return shared.iteration_cost(st, shared.op_form(st, self.settings.form_name))
