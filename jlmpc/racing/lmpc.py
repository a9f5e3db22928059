"""The local LMPC for racing (9.8)-(9.11) as one QP, Section 9.2.4.

Decision vector z = [x_0..x_N (n(N+1)), u_0..u_{N-1} (2N), lambda (M = I K),
sigma_lane_1..N (N), sigma_term (n)]. Rows:

  x_0 = x_t                                                   (9.8b)
  x_{k+1} - A_k x_k - B_k u_k = C_k, k = 0..N-1               (9.8d), (9.15)
  x_N - D(z_t) lambda - sigma_term = 0                        (9.8c), softened
  1' lambda = 1, lambda >= 0                                  (9.8c)
  u_k in U (box)                                              (9.8e)
  -w - sigma_k <= e_y,k <= w + sigma_k, sigma_k >= 0, k=1..N  (9.8e), softened lanes
  |w_bar_k v_x,k + v_bar_k w_z,k - v_bar_k w_bar_k| <= a_max + sigma_ay,k, sigma_ay >= 0,
    k=1..N (only when config.lateral_accel_max > 0; not in the thesis: v_x w_z linearised
    around x_bar_k, z_t for k = N; then z ends with sigma_ay_1..N)
Cost: J(z_t)' lambda (9.7) [the constant sum of h over the horizon is dropped] +
sum_k ||u_k - u_{k-1}||^2_dR (Section 9.4's input-rate cost; u_{-1} = last applied input) +
||sigma_term||^2_Qs + sum_k (q_l sigma_k^2 + c_l sigma_k).

The sparsity pattern is fixed (built once, in numpy, with the structural zeros of A_k kept
as explicit entries); each step one jitted function (sys-ID + ATV + safe set + QP numbers)
returns the values of A in CSC order and q, l, u. They are solved through the solver layer:
on the host by `Fallback(OSQP(RACING_OSQP), Clarabel())` (the fixed-pattern path: OSQP is set
up once, then only `Ax`, q, l, u are updated and warm-started; a step OSQP does not solve is
re-solved by Clarabel), or on the JAX backend (`backend="jax"`), where the whole step
(build + ADMM) is one jitted function.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from jlmpc.racing.atv import (
    A_PATTERN,
    B_PATTERN,
    B_PATTERN_FULL,
    ATVModel,
    atv_model,
    atv_model_bicycle,
)
from jlmpc.racing.config import RacingConfig
from jlmpc.racing.safe_set import LocalConvexSafeSet, local_convex_safe_set
from jlmpc.racing.sysid import VelocityModels, kinematics_substepped_jacobian, velocity_models
from jlmpc.solvers import (
    OSQP,
    Clarabel,
    Fallback,
    JaxQPSettings,
    OSQPSettings,
    Status,
    init,
    qp_structure,
    solve,
    solve_qp,
    update,
    usable,
)
from rollouts.envs import bicycle as bic
from rollouts.envs import track as trk

N_STATE, N_INPUT = 6, 2


class StepData(NamedTuple):
    """Traced inputs of one control step (lap-local coordinates: s from 0 at this lap's start).

    x [n] the measured state; x_lin [N, n] linearisation points (x_t, then the previous plan
    shifted, Section 9.3.3); z [n] the candidate terminal state (9.10); u_prev [2] the last
    applied input; ss_states [I, T, n], ss_ctg [I, T], ss_len [I] the stored iterations
    l..j-1 (two laps each, signed steps to the finish line); sid_x [W, n], sid_u [W, 2],
    sid_xn [W, n], sid_mask [W] the transitions used by the regression (9.13); u_lin [N, 2]
    the inputs at the linearisation points (the previous plan's, shifted; used only by an
    identified bicycle model, `RacingLMPC(model=...)`).
    """

    x: jax.Array
    x_lin: jax.Array
    z: jax.Array
    u_prev: jax.Array
    ss_states: jax.Array
    ss_ctg: jax.Array
    ss_len: jax.Array
    sid_x: jax.Array
    sid_u: jax.Array
    sid_xn: jax.Array
    sid_mask: jax.Array
    u_lin: jax.Array | None = None


class QPNumbers(NamedTuple):
    """The numbers of one step's QP: Ax [nnz(A)] in the layout's CSC order, q [nz], l, u [nc]."""

    Ax: jax.Array
    q: jax.Array
    l: jax.Array
    u: jax.Array


class StepModel(NamedTuple):
    """What the build computed besides the QP: safe set (9.6), velocity models (9.14) (None
    with an identified bicycle model), ATV."""

    safe_set: LocalConvexSafeSet
    models: VelocityModels | None
    atv: ATVModel


@dataclasses.dataclass(frozen=True, eq=False)
class QPLayout:
    """Static sizes, index maps and the fixed sparsity pattern of the racing QP."""

    N: int
    M: int
    nz: int
    nc: int
    P: sp.csc_matrix          # upper triangle, constant
    A_indices: np.ndarray     # CSC row indices [nnz]
    A_indptr: np.ndarray      # CSC column pointers [nz + 1]
    A_cols: np.ndarray        # column of each CSC entry [nnz]
    perm: np.ndarray          # triplet order -> CSC order
    const_vals: np.ndarray    # triplet values (varying blocks zero)
    var_slices: tuple         # (start, stop) of the -A, -B, -D triplet blocks
    x_slice: slice
    u_slice: slice
    lam_slice: slice
    lane_slice: slice
    term_slice: slice
    n_eq: int                 # the first n_eq rows are equalities
    ay_slice: slice           # lateral-acceleration slacks (empty when off)
    ay_rows: int              # first row of the lateral-acceleration rows (N hi, N lo, N >= 0)
    b_pattern: tuple = B_PATTERN  # structural nonzeros of B_k (B_PATTERN_FULL: bicycle model)

    def split(self, z):
        """z [nz] -> (X [N+1, n], U [N, 2], lambda [M], sigma_lane [N], sigma_term [n])."""
        N = self.N
        return (z[self.x_slice].reshape(N + 1, N_STATE), z[self.u_slice].reshape(N, N_INPUT),
                z[self.lam_slice], z[self.lane_slice], z[self.term_slice])


def qp_layout(config: RacingConfig, num_iterations: int | None = None,
              b_pattern: tuple = B_PATTERN) -> QPLayout:
    """The QP structure for `config` with I = `num_iterations` (default config's) iterations;
    b_pattern: the structural nonzeros (row, input) of B_k (`B_PATTERN` for the regression
    (9.13), `B_PATTERN_FULL` for an identified bicycle model)."""
    N, n, m = config.horizon, N_STATE, N_INPUT
    I = config.num_iterations if num_iterations is None else num_iterations
    M = I * config.num_safe_points
    nx, nu = (N + 1) * n, N * m
    xi = lambda k, i: k * n + i  # noqa: E731
    ui = lambda k, j: nx + k * m + j  # noqa: E731
    li = lambda p: nx + nu + p  # noqa: E731
    si = lambda k: nx + nu + M + (k - 1)  # noqa: E731  (k = 1..N)
    ti = lambda i: nx + nu + M + N + i  # noqa: E731
    use_ay = config.lateral_accel_max > 0
    nay = N if use_ay else 0
    ai_ = lambda k: nx + nu + M + N + n + (k - 1)  # noqa: E731  (k = 1..N)
    nz = nx + nu + M + N + n + nay
    r_dyn = n
    r_term = r_dyn + N * n
    r_sum = r_term + n
    r_lam = r_sum + 1
    r_u = r_lam + M
    r_lu = r_u + N * m
    r_ll = r_lu + N
    r_sig = r_ll + N
    r_ay = r_sig + N
    nc = r_ay + 3 * nay
    rows, cols, vals, var = [], [], [], []

    def add(r, c, v):
        rows.append(r), cols.append(c), vals.append(v)

    for i in range(n):
        add(i, xi(0, i), 1.0)
    for k in range(N):
        for i in range(n):
            add(r_dyn + k * n + i, xi(k + 1, i), 1.0)
    start = len(vals)
    for k in range(N):
        for (i, c) in A_PATTERN:
            add(r_dyn + k * n + i, xi(k, c), 0.0)
    var.append((start, len(vals)))
    start = len(vals)
    for k in range(N):
        for (i, j) in b_pattern:
            add(r_dyn + k * n + i, ui(k, j), 0.0)
    var.append((start, len(vals)))
    for i in range(n):
        add(r_term + i, xi(N, i), 1.0)
    start = len(vals)
    for i in range(n):
        for p in range(M):
            add(r_term + i, li(p), 0.0)
    var.append((start, len(vals)))
    for i in range(n):
        add(r_term + i, ti(i), -1.0)
    for p in range(M):
        add(r_sum, li(p), 1.0)
    for p in range(M):
        add(r_lam + p, li(p), 1.0)
    for k in range(N):
        for j in range(m):
            add(r_u + k * m + j, ui(k, j), 1.0)
    for k in range(1, N + 1):
        add(r_lu + k - 1, xi(k, 5), 1.0), add(r_lu + k - 1, si(k), -1.0)
        add(r_ll + k - 1, xi(k, 5), 1.0), add(r_ll + k - 1, si(k), 1.0)
        add(r_sig + k - 1, si(k), 1.0)
    if use_ay:     # |v_x w_z| linearised: w_bar v_x + v_bar w_z -/+ sigma_ay
        start = len(vals)
        for k in range(1, N + 1):
            for r in (r_ay + k - 1, r_ay + N + k - 1):
                add(r, xi(k, 0), 0.0), add(r, xi(k, 2), 0.0)
        var.append((start, len(vals)))
        for k in range(1, N + 1):
            add(r_ay + k - 1, ai_(k), -1.0)
            add(r_ay + N + k - 1, ai_(k), 1.0)
            add(r_ay + 2 * N + k - 1, ai_(k), 1.0)
    rows, cols = np.asarray(rows), np.asarray(cols)
    perm = np.lexsort((rows, cols))
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=nz))])
    # constant P: input-rate cost, slack weights (1/2 z'Pz convention)
    Pd = np.zeros((nz, nz))
    dR = np.asarray(config.input_rate_weight, float)
    for k in range(N):
        for j in range(m):
            a = ui(k, j)
            Pd[a, a] += 2 * dR[j]
            if k > 0:
                b = ui(k - 1, j)
                Pd[b, b] += 2 * dR[j]
                Pd[a, b] -= 2 * dR[j]
                Pd[b, a] -= 2 * dR[j]
    tr = np.asarray(config.trust_region_weight, float)
    for k in range(1, N):      # trust region: ||x_k - x_bar_k||^2_W on (v_x, v_y, w_z)
        for i in range(3):
            Pd[xi(k, i), xi(k, i)] += 2 * tr[i]
    for k in range(1, N + 1):
        Pd[si(k), si(k)] = 2 * config.lane_slack_quadratic
    for i in range(n):
        Pd[ti(i), ti(i)] = 2 * config.terminal_slack_weight[i]
    for k in range(1, nay + 1):
        Pd[ai_(k), ai_(k)] = 2 * config.lateral_accel_slack_quadratic
    P = sp.triu(sp.csc_matrix(Pd), format="csc")
    return QPLayout(N=N, M=M, nz=nz, nc=nc, P=P, A_indices=rows[perm].astype(np.int64),
                    A_indptr=indptr.astype(np.int64), A_cols=cols[perm].astype(np.int64),
                    perm=perm, const_vals=np.asarray(vals), var_slices=tuple(var),
                    x_slice=slice(0, nx), u_slice=slice(nx, nx + nu),
                    lam_slice=slice(nx + nu, nx + nu + M),
                    lane_slice=slice(nx + nu + M, nx + nu + M + N),
                    term_slice=slice(nx + nu + M + N, nx + nu + M + N + n), n_eq=r_lam,
                    ay_slice=slice(nx + nu + M + N + n, nz), ay_rows=r_ay,
                    b_pattern=tuple(b_pattern))


def step_model(config: RacingConfig, track: trk.Track, d: StepData,
               params: bic.BicycleParams | None = None) -> StepModel:
    """Sys-ID (9.13)-(9.14) at the linearisation points, the ATV model (9.15)-(9.17) and the
    local convex safe set around z_t (9.5)-(9.7). Pure; batched over the horizon. With
    `params` (an identified bicycle model) the velocity rows are its Jacobians at
    (x_lin, u_lin) instead of the regression (`atv.atv_model_bicycle`)."""
    if params is not None and (d.u_lin is None or d.u_lin.shape != (config.horizon, N_INPUT)):
        raise ValueError(f"step_model: argument 'd' needs u_lin [{config.horizon}, {N_INPUT}] "
                         f"with an identified model, got "
                         f"{None if d.u_lin is None else d.u_lin.shape}")
    models = None if params is not None else velocity_models(
        d.x_lin, d.sid_x, d.sid_u, d.sid_xn, d.sid_mask, config.num_neighbours,
        config.bandwidth, config.sysid_weight, config.ridge)
    # kappa of (9.12) at the step's midpoint in s (s + v_x dt / 2), not at its start: on
    # these tracks kappa jumps at segment joints, and at 3-4 m/s a step covers 0.3-0.4 m
    ahead = 0.5 * config.dt * d.x_lin[:, 0] if config.midpoint_curvature else 0.0
    kappa = trk.curvature(track, d.x_lin[:, 4] + ahead)
    kin = None
    if config.kinematic_substeps > 1:   # (9.12) sub-stepped with kappa(s) per sub-step
        kin = jax.vmap(kinematics_substepped_jacobian, in_axes=(0, None, None, None))(
            d.x_lin, track, config.dt, config.kinematic_substeps)
    if params is None:
        atv = atv_model(d.x_lin, kappa, models, config.dt, kin)
    else:
        atv = atv_model_bicycle(d.x_lin, d.u_lin, kappa, params, config.dt, kin=kin)
    ss = local_convex_safe_set(d.z, d.ss_states, d.ss_ctg, d.ss_len, config.num_safe_points,
                               config.safe_set_weight)
    return StepModel(ss, models, atv)


def qp_numbers(config: RacingConfig, layout: QPLayout, track: trk.Track, d: StepData,
               model: StepModel) -> QPNumbers:
    """The QP's varying numbers for one step (pure jnp)."""
    dtype = d.x.dtype
    N = config.horizon
    A, B, C = model.atv
    ss = model.safe_set
    ai, ac = np.asarray(A_PATTERN).T
    bi, bc = np.asarray(layout.b_pattern).T
    vals = jnp.asarray(layout.const_vals, dtype)
    (a0, a1), (b0, b1), (d0, d1) = layout.var_slices[:3]
    vals = vals.at[a0:a1].set(-A[:, ai, ac].reshape(-1))
    vals = vals.at[b0:b1].set(-B[:, bi, bc].reshape(-1))
    vals = vals.at[d0:d1].set(-ss.points.T.reshape(-1))
    use_ay = config.lateral_accel_max > 0
    if use_ay:   # linearisation points of x_1..x_N: x_bar_1..x_bar_{N-1}, then z_t
        xb = jnp.concatenate([d.x_lin[1:], d.z[None]], axis=0)
        vb, wb = xb[:, 0], xb[:, 2]
        e0, e1 = layout.var_slices[3]
        coef = jnp.stack([wb, vb, wb, vb], axis=1).reshape(-1)
        vals = vals.at[e0:e1].set(coef)
        amax = jnp.asarray(config.lateral_accel_max, dtype)
        vw = vb * wb
    Ax = vals[layout.perm]
    inf = jnp.asarray(np.inf, dtype)
    w = track.half_width - config.lane_margin
    M = layout.M
    lo_u = jnp.tile(jnp.asarray([-config.steer_max, config.accel_min], dtype), N)
    hi_u = jnp.tile(jnp.asarray([config.steer_max, config.accel_max], dtype), N)
    l = jnp.concatenate([d.x, C.reshape(-1), jnp.zeros(N_STATE, dtype), jnp.ones(1, dtype),
                         jnp.zeros(M, dtype), lo_u, jnp.full(N, -inf), jnp.full(N, -w),
                         jnp.zeros(N, dtype)])
    u = jnp.concatenate([d.x, C.reshape(-1), jnp.zeros(N_STATE, dtype), jnp.ones(1, dtype),
                         jnp.where(ss.mask, inf, 0.0), hi_u, jnp.full(N, w), jnp.full(N, inf),
                         jnp.full(N, inf)])
    if use_ay:   # w_bar v + v_bar w - sigma <= a_max + v_bar w_bar; ... + sigma >= -a_max + ...
        l = jnp.concatenate([l, jnp.full(N, -inf), -amax + vw, jnp.zeros(N, dtype)])
        u = jnp.concatenate([u, amax + vw, jnp.full(N, inf), jnp.full(N, inf)])
    q = jnp.zeros(layout.nz, dtype)
    dR = jnp.asarray(config.input_rate_weight, dtype)
    q = q.at[layout.u_slice.start:layout.u_slice.start + N_INPUT].set(-2.0 * dR * d.u_prev)
    q = q.at[layout.lam_slice].set(ss.values)
    q = q.at[layout.lane_slice].set(config.lane_slack_linear)
    if use_ay:
        q = q.at[layout.ay_slice].set(config.lateral_accel_slack_linear)
    tr = np.asarray(config.trust_region_weight, float)
    if np.any(tr > 0):          # -2 W x_bar_k for k = 1..N-1 (the linearisation points)
        qx = ((-2.0 * jnp.asarray(tr, dtype))[None, :] * d.x_lin[1:, :3])
        qx = jnp.concatenate([qx, jnp.zeros((N - 1, N_STATE - 3), dtype)], axis=1)
        q = q.at[N_STATE:N_STATE * N].add(qx.reshape(-1))
    return QPNumbers(Ax, q, l, u)


def build_step(config: RacingConfig, layout: QPLayout, track: trk.Track, d: StepData,
               params: bic.BicycleParams | None = None):
    """One step's sys-ID + ATV + safe set + QP numbers: (QPNumbers, StepModel)."""
    model = step_model(config, track, d, params)
    return qp_numbers(config, layout, track, d, model), model


class StepSolution(NamedTuple):
    """One step's result (numpy): status (a Status), X [N+1, n], U [N, 2], lam [M],
    sigma_lane [N], sigma_term [n], z_next [n] = S lambda (9.10), iterations, objective,
    time_build, time_solve [s]."""

    status: int
    X: np.ndarray
    U: np.ndarray
    lam: np.ndarray
    sigma_lane: np.ndarray
    sigma_term: np.ndarray
    z_next: np.ndarray
    iterations: int
    objective: float
    time_build: float
    time_solve: float
    sigma_ay: np.ndarray | None = None


#: OSQP as the racing LMPC runs it: OSQP's own defaults but max_iter 4000 and polishing on,
#: no refinement re-solve (a step that OSQP does not solve goes to Clarabel instead)
RACING_OSQP = OSQPSettings(eps_abs=1e-3, eps_rel=1e-3, eps_prim_inf=1e-4, eps_dual_inf=1e-4,
                           max_iter=4000, polishing=True, polish_refine_iter=3,
                           adaptive_rho=True, warm_starting=True, refine_eps=None)


class RacingLMPC:
    """The local LMPC (9.8)-(9.11) on one track: a fixed QP structure, numbers rebuilt by one
    jitted function per step, solved through the solver layer: `backend="osqp"` (default:
    `Fallback(OSQP(RACING_OSQP), Clarabel())`, set up on the first step, then updated and
    warm-started; `clarabel_fallback=False` for OSQP alone), "clarabel", a host solver object,
    or "jax" (the JAX ADMM, build + solve in one jit).

    `model`: None (default) identifies the velocity rows of the ATV model online by the
    kernel regression (9.13)-(9.14); a `BicycleParams` (e.g. identified by
    `identify.fit_bicycle`) uses that dynamic bicycle's Jacobians at the linearisation points
    instead (`atv.atv_model_bicycle`; the kinematic rows, safe set and QP are unchanged, B_k
    gets both inputs in the velocity rows).

    `solve(data) -> (StepSolution, StepModel)`. A status that is not `usable` is returned as
    is (NaN arrays); the racing loop handles it. `fallbacks`: steps OSQP did not solve.
    """

    def __init__(self, config: RacingConfig, track: trk.Track, backend="osqp",
                 jax_settings: JaxQPSettings | None = None, clarabel_fallback: bool = True,
                 model: bic.BicycleParams | None = None):
        if isinstance(backend, str) and backend not in ("osqp", "clarabel", "jax"):
            raise ValueError(f"RacingLMPC: argument 'backend' must be 'osqp', 'clarabel', 'jax' "
                             f"or a host solver object, got {backend!r}")
        if model is not None and not isinstance(model, bic.BicycleParams):
            raise TypeError(f"RacingLMPC: argument 'model' must be None (kernel regression) or "
                            f"a rollouts.envs.bicycle.BicycleParams, got {type(model).__name__}")
        self.config, self.track, self.backend = config, track, backend
        self.model = model
        self.layout = qp_layout(config, b_pattern=B_PATTERN if model is None
                                else B_PATTERN_FULL)
        self._build = jax.jit(functools.partial(build_step, config, self.layout))
        self._last, self._fallbacks_before = None, 0
        if backend == "jax":
            self._jax_settings = jax_settings or JaxQPSettings(eps_abs=1e-5, eps_rel=1e-5)
            self._jax_solve = jax.jit(self._jax_step)
            self._warm = None
            self.state = None
            return
        if backend == "osqp":
            solver = Fallback(OSQP(RACING_OSQP), Clarabel()) if clarabel_fallback \
                else OSQP(RACING_OSQP)
        elif backend == "clarabel":
            solver = Clarabel()
        else:
            solver = backend
        self._solver = solver
        self.state = self._session()

    def _session(self):
        """A new solver session on the fixed pattern (CSC, structural zeros of A_k kept);
        each step sends only values."""
        return init(self._solver, self.layout.P, self._csc(self.layout.const_vals[
            self.layout.perm]))

    @property
    def fallbacks(self) -> int:
        """Steps whose QP the first solver did not solve (re-solved by the second)."""
        return self._fallbacks_before + int(getattr(getattr(self.state, "session", None),
                                                    "fallbacks", 0))

    def _csc(self, Ax) -> sp.csc_matrix:
        lay = self.layout
        return sp.csc_matrix((np.asarray(Ax, np.float64), lay.A_indices, lay.A_indptr),
                             shape=(lay.nc, lay.nz))

    # --- JAX backend -------------------------------------------------------------------
    def _jax_step(self, track, d, x0, y0):
        lay = self.layout
        nums, model = build_step(self.config, lay, track, d, self.model)
        dtype = d.x.dtype
        A = jnp.zeros((lay.nc, lay.nz), dtype).at[lay.A_indices, lay.A_cols].set(nums.Ax)
        Pu = lay.P.toarray()
        P = jnp.asarray(Pu + np.triu(Pu, 1).T, dtype)
        res = solve_qp(P, nums.q, A, nums.l, nums.u, backend="jax",
                       settings=self._jax_settings, check=False, x0=x0, y0=y0,
                       structure=self._jax_structure)
        return res, model

    @functools.cached_property
    def _jax_structure(self):
        lay = self.layout
        A = np.zeros((lay.nc, lay.nz))
        A[lay.A_indices, lay.A_cols] = 1.0
        Pu = lay.P.toarray()
        P = (Pu + np.triu(Pu, 1).T != 0).astype(float)
        eq = lay.n_eq  # the first rows are equalities
        lo = np.full(lay.nc, -1.0)
        hi = np.full(lay.nc, 1.0)
        lo[:eq] = hi[:eq] = 0.0
        return qp_structure(P, A, lo, hi)

    def _shift(self, z):
        """A primal warm start: the previous plan's states and inputs one step on."""
        lay = self.layout
        X, U, lam, sl, st = lay.split(z)
        X = np.concatenate([X[1:], X[-1:]])
        U = np.concatenate([U[1:], U[-1:]])
        sl = np.concatenate([sl[1:], sl[-1:]])
        sa = z[lay.ay_slice]
        sa = np.concatenate([sa[1:], sa[-1:]]) if sa.size else sa
        return np.concatenate([X.ravel(), U.ravel(), lam, sl, st, sa])

    def reset_warm_start(self):
        """Forgets the previous solution (e.g. after a lap change shifted s by L), also inside
        a host solver: a new session (OSQP would otherwise start from its own last iterate and
        adapted rho), so what follows depends only on the data, not on earlier solves."""
        self._last = None
        self._warm = None
        if self.backend != "jax":
            self._fallbacks_before = self.fallbacks
            self.state = self._session()

    # --- solve ---------------------------------------------------------------------------
    def solve(self, d: StepData) -> tuple[StepSolution, StepModel]:
        lay = self.layout
        t0 = time.perf_counter()
        if self.backend == "jax":
            nz, nc = lay.nz, lay.nc
            x0, y0 = self._warm if self._warm is not None else (jnp.zeros(nz), jnp.zeros(nc))
            res, model = self._jax_solve(self.track, d, x0, y0)
            z = np.asarray(res.x)
            status, iters, obj = int(res.status), int(res.iterations), float(res.obj)
            t1 = time.perf_counter()
            t_build, t_solve = 0.0, t1 - t0
            if usable(status):
                self._warm = (res.x, res.y)
        else:
            nums, model = self._build(self.track, d, self.model)
            Ax, q, l, u = (np.asarray(a, dtype=np.float64) for a in nums)
            t1 = time.perf_counter()
            self.state = update(self.state, A_data=Ax)
            x0, y0 = (None, None) if self._last is None else (self._shift(self._last[0]),
                                                               self._last[1])
            res = solve(self.state, q, l, u, x0, y0)
            status, iters = int(res.status), int(res.iterations)
            z, obj = np.asarray(res.x), float(res.obj)
            if usable(status):
                self._last = (z.copy(), np.asarray(res.y).copy())
            t_build, t_solve = t1 - t0, time.perf_counter() - t1
        if not usable(status) or not np.all(np.isfinite(z)):
            nan = np.full(lay.nz, np.nan)
            X, U, lam, sl, st = lay.split(nan)
            status = status if not usable(status) else int(Status.NUMERICAL_ERROR)
            return StepSolution(status, X, U, lam, sl, st, np.full(N_STATE, np.nan), iters,
                                np.nan, t_build, t_solve), model
        X, U, lam, sl, st = lay.split(z)
        succ = np.asarray(model.safe_set.successors)
        lam_c = np.clip(lam, 0.0, None) * np.asarray(model.safe_set.mask)
        z_next = succ.T @ (lam_c / max(lam_c.sum(), 1e-12))
        return StepSolution(status, X, U, lam, sl, st, z_next, iters, obj, t_build, t_solve,
                            z[lay.ay_slice].copy()), model
