"""Sequential quadratic programming for the FTOCP of `ocp.OCP`.

Each iteration linearises the problem at z (JAX: `value_and_grad`, `jacfwd`, `hessian` of the
Lagrangian, in one jitted and vmapped function per OCP, see `subproblem`), solves the QP
subproblem through a host session of the solver layer (`jlmpc.solvers.as_solver(backend)`,
default Clarabel: an interior-point method, accurate to 1e-10; "daqp": DAQP's dense active
set for the normal QP, Clarabel for the elastic one) and takes a step chosen by a
backtracking line search on the l1 merit function

    phi(z) = F(z) + mu (||c(z)||_1 + ||max(g(z), 0)||_1),

with mu kept above the largest QP multiplier (so the QP step is a descent direction of phi).
If the linearised constraints are inconsistent the elastic QP is solved instead (the l1 model
of phi); a stationary point of phi whose violation stays above `tol_feas` is reported
INFEASIBLE. The QP duals are the multiplier estimates of the next Hessian.

The host loop runs a whole batch of problems at once: one jitted call builds every QP (one
packed array back to the host), the QPs are solved one after the other by the CPU backend
(the elastic one assembled on the host from the same pieces), and one jitted call evaluates
the merit function on the whole step-length grid for every problem. Converged problems drop
out; padding slots (`num_problems`) are never solved.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.nlp.ocp import OCP, Bounds, Guess, make_bounds
from jlmpc.nlp.status import NLPStatus
from jlmpc.nlp.subproblem import (
    batched_builder,
    batched_merit,
    elastic_qp,
    unpack_merit,
    unpack_qp,
)
from jlmpc.solvers import INF, as_solver, usable

#: the host QP backends the SQP solves its subproblems with
QP_BACKENDS = ("clarabel", "osqp", "daqp")
#: the elastic QP's solver with backend "daqp": that QP is an LP in its slacks (P singular),
#: which DAQP's proximal iterations solve slowly and not always (docs/NLP.md)
ELASTIC_BACKEND = "clarabel"


@dataclass(frozen=True)
class SQPSettings:
    """Settings of the SQP (frozen: a static value).

    Attributes:
      max_iter: SQP iterations (QP solves) per problem.
      tol_feas: converged needs max(|c|, max(g, 0)) <= tol_feas ...
      tol_step: ... and |d|_inf <= tol_step * max(1, |z|_inf) (a KKT point of the NLP).
      hess_reg: eigenvalues of the Lagrangian Hessian are floored at
        hess_reg * max(1, max|eig|) (after taking absolute values).
      max_step: safeguard box |d|_inf <= max_step on every step.
      mu0: initial l1 penalty; mu >= 1.5 max|y| + 1 after every QP.
      elastic_penalty: rho of the elastic QP (also a floor for mu once it is used).
      armijo: sufficient-decrease constant of the line search.
      line_search_steps: step lengths 1, 1/2, ..., 2^-(steps-1).
      infeasible_patience: elastic iterations in a row without progress on the violation
        (relative decrease < 1e-3) with violation > tol_feas before INFEASIBLE.
      second_order_correction: where the full step fails the line search's test and raised
        the l1 violation (the Maratos effect: the l1 merit rejecting full steps near curved
        constraints), try z + d_hat first, d_hat the QP's solution with the linearised
        constraints' values replaced by c(z + d) - J_c d and g(z + d) - J_g d (Nocedal and
        Wright, Section 18.3); accepted by the same sufficient-decrease test, else the
        backtracking along d goes on. One more QP (same matrices) and one more merit call
        per such iteration; not on elastic iterations. Off by default; on in the local LMPC
        (`LocalLMPC`) and the MI candidates' progress re-solve (`TVLMPC.progress_sqp`), where
        the obstacle's curved constraint makes the line search cut the steps (ch4-dubins:
        1,626 -> 1,019 SQP iterations, ch5-obstacle: 4,494 -> 3,181, the same closed loops);
        docs/NLP.md says why not in the relaxed LMPC's hull SQP.
      elastic_limit: None (default), or INFEASIBLE after this many elastic iterations in a
        row (inconsistent linearisations every time) with violation > tol_feas, whatever the
        progress: the early verdict for the many infeasible candidates of a minimum-time
        LMPC, whose violation decreases by 1-2 % per iteration until max_iter (docs/NLP.md,
        "Speed, issue 19"). A feasible start (the shifted plan of Theorem 7's candidate)
        begins with a consistent QP (d = 0 satisfies it).
      backend: QP backend of the solver bridge ("clarabel" default, "osqp", "daqp": the
        dense dual active-set solver for the normal QP, exact on its active set, and
        `ELASTIC_BACKEND` for the elastic one).
      qp_settings: that backend's settings object (None: its defaults).
    """

    max_iter: int = 50
    tol_feas: float = 1e-8
    tol_step: float = 1e-8
    tol_opt: float = 1e-8
    hess_reg: float = 1e-6
    max_step: float = 1e3
    mu0: float = 1.0
    elastic_penalty: float = 1e3
    armijo: float = 1e-4
    line_search_steps: int = 14
    infeasible_patience: int = 3
    second_order_correction: bool = False
    elastic_limit: int | None = None
    backend: str = "clarabel"
    qp_settings: object = None

    def __post_init__(self):
        if self.backend not in QP_BACKENDS:
            raise ValueError(f"SQPSettings: argument 'backend' must be one of "
                             f"{list(QP_BACKENDS)}, got {self.backend!r}")
        for name in ("tol_feas", "tol_step", "tol_opt", "hess_reg", "max_step", "mu0",
                     "elastic_penalty"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"SQPSettings: argument {name!r} must be a positive number, "
                                 f"got {v!r}")
        for name in ("max_iter", "line_search_steps", "infeasible_patience"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"SQPSettings: argument {name!r} must be an int >= 1, got "
                                 f"{v!r}")
        if self.elastic_limit is not None and not (isinstance(self.elastic_limit, int)
                                                   and self.elastic_limit >= 1):
            raise ValueError(f"SQPSettings: argument 'elastic_limit' must be None or an int "
                             f">= 1, got {self.elastic_limit!r}")


class SQPResult(NamedTuple):
    """Solution of `solve_ocp` (a batch adds a leading axis B to every field).

    x [N+1, n], u [N, m], w [num_extra]: the last iterate (the solution when CONVERGED);
    objective: F there; status: an `NLPStatus` code; iterations: SQP iterations (QP solves);
    violation: max(|c|, max(g, 0)) there; y_eq, y_in: multiplier estimates of the
    equalities c (initial state, dynamics, terminal) and inequalities g; solve_time: seconds
    (wall clock of the whole batch, repeated per problem)."""

    x: np.ndarray
    u: np.ndarray
    w: np.ndarray
    objective: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    violation: np.ndarray
    y_eq: np.ndarray
    y_in: np.ndarray
    solve_time: np.ndarray

    @property
    def converged(self):
        return self.status == int(NLPStatus.CONVERGED)


def _check_inputs(ocp: OCP, x0, bounds, guess, B, where):
    n, m, N, nw = ocp.n, ocp.m, ocp.N, ocp.num_extra
    lead = () if B is None else (B,)
    x0 = np.asarray(x0)
    if x0.shape != (*lead, n) and x0.shape != (n,):
        raise ValueError(f"{where}: argument 'x0' must have shape {(*lead, n)}, got "
                         f"{x0.shape}")
    if not isinstance(bounds, Bounds):
        raise ValueError(f"{where}: argument 'bounds' must be a Bounds (use make_bounds), got "
                         f"{type(bounds).__name__}")
    want = {"x_lb": (N + 1, n), "x_ub": (N + 1, n), "u_lb": (N, m), "u_ub": (N, m),
            "w_lb": (nw,), "w_ub": (nw,)}
    for name, shp in want.items():
        got = np.shape(getattr(bounds, name))
        if got != shp and got != (*lead, *shp):
            raise ValueError(f"{where}: argument 'bounds.{name}' must have shape "
                             f"{(*lead, *shp)}, got {got}")
    if guess is not None:
        if not isinstance(guess, Guess):
            raise ValueError(f"{where}: argument 'guess' must be a Guess (x, u, w), got "
                             f"{type(guess).__name__}")
        for name, shp in (("x", (N + 1, n)), ("u", (N, m)), ("w", (nw,))):
            got = np.shape(getattr(guess, name))
            if got != shp and got != (*lead, *shp):
                raise ValueError(f"{where}: argument 'guess.{name}' must have shape "
                                 f"{(*lead, *shp)}, got {got}")
            if not np.all(np.isfinite(np.asarray(getattr(guess, name)))):
                raise ValueError(f"{where}: argument 'guess.{name}' must be finite")
    if not np.all(np.isfinite(x0)):
        raise ValueError(f"{where}: argument 'x0' must be finite, got {x0}")


def solve_ocp(ocp: OCP, x0, params=None, bounds: Bounds | None = None,
              guess: Guess | None = None, settings: SQPSettings | None = None) -> SQPResult:
    """Solves one FTOCP (e.g. (4.21), (5.12) for one terminal point, (5.15)) from x0 [n].

    Args:
      ocp: the problem (`OCP`).
      x0: initial state [n] (the constraint x_0 = x(t), (4.21e)).
      params: the pytree `p` passed to every callable of `ocp` (None allowed).
      bounds: `Bounds` (default: none; build with `make_bounds`).
      guess: initial guess `Guess(x, u, w)`, e.g. `shift_guess` of the previous solution;
        default x_k = x0, u = 0 (clipped to the bounds), w = 0 clipped.
      settings: `SQPSettings`.

    Returns:
      `SQPResult` (numpy arrays). A failure is a status, never an exception.
    """
    bounds = make_bounds(ocp) if bounds is None else bounds
    _check_inputs(ocp, x0, bounds, guess, None, "solve_ocp")
    one = jax.tree.map(lambda a: np.asarray(a)[None], (x0, bounds))   # host: no eager ops
    g1 = None if guess is None else Guess(*(np.asarray(a)[None] for a in guess))
    res = _solve(ocp, one[0], params, one[1], g1, settings or SQPSettings(),
                 params_batched=False)
    return SQPResult(*(np.asarray(f)[0] for f in res))


def solve_ocp_batch(ocp: OCP, x0, params=None, bounds: Bounds | None = None,
                    guess: Guess | None = None, settings: SQPSettings | None = None,
                    batch_size: int | None = None, params_batched: bool = True,
                    num_problems: int | None = None) -> SQPResult:
    """Solves B FTOCPs of the same `ocp` at once (e.g. the K terminal candidates of (4.21) or
    (5.12), or the N arrival steps of a minimum-time problem).

    x0 [B, n] or [n]; bounds fields [B, ...] or unbatched; guess fields [B, ...] or
    unbatched; params: a pytree whose leaves have a leading axis B (or shared by all if
    `params_batched=False`). `batch_size` (default: inferred) is B. Every problem runs the
    same SQP as `solve_ocp`; the result has a leading axis B. `num_problems` (default B):
    only the first num_problems are solved, the rest are padding that keeps the compiled
    shape B (status NOT_RUN, 0 iterations).
    """
    bounds = make_bounds(ocp) if bounds is None else bounds
    B = batch_size
    if B is None:
        if np.ndim(x0) == 2:
            B = np.shape(x0)[0]
        elif guess is not None and np.ndim(guess.x) == 3:
            B = np.shape(guess.x)[0]
        elif np.ndim(bounds.x_lb) == 3:
            B = np.shape(bounds.x_lb)[0]
        elif params_batched and params is not None and jax.tree.leaves(params):
            B = np.shape(jax.tree.leaves(params)[0])[0]
        else:
            raise ValueError("solve_ocp_batch: cannot infer the batch size; pass 'batch_size'")
    if not isinstance(B, (int, np.integer)) or B < 1:
        raise ValueError(f"solve_ocp_batch: argument 'batch_size' must be a positive int, got "
                         f"{B!r}")
    _check_inputs(ocp, x0, bounds, guess, B, "solve_ocp_batch")
    if num_problems is not None and not (isinstance(num_problems, (int, np.integer))
                                         and 1 <= num_problems <= B):
        raise ValueError(f"solve_ocp_batch: argument 'num_problems' must be an int in 1..{B}, "
                         f"got {num_problems!r}")
    if params_batched and params is not None:
        for leaf in jax.tree.leaves(params):
            if np.ndim(leaf) < 1 or np.shape(leaf)[0] != B:
                raise ValueError(f"solve_ocp_batch: every leaf of argument 'params' must have a "
                                 f"leading batch axis of size {B} (or pass "
                                 f"params_batched=False), got shape {np.shape(leaf)}")

    def bcast(a, k):                 # host arrays: no eager JAX dispatch per argument
        a = np.asarray(a)
        return a if a.ndim == k + 1 else np.broadcast_to(a, (B, *a.shape))

    x0b = bcast(x0, 1)
    bb = Bounds(bcast(bounds.x_lb, 2), bcast(bounds.x_ub, 2), bcast(bounds.u_lb, 2),
                bcast(bounds.u_ub, 2), bcast(bounds.w_lb, 1), bcast(bounds.w_ub, 1))
    gb = None if guess is None else Guess(bcast(guess.x, 2), bcast(guess.u, 2),
                                          bcast(guess.w, 1))
    return _solve(ocp, x0b, params, bb, gb, settings or SQPSettings(),
                  params_batched=params_batched, num_problems=num_problems)


def _join_np(x, u, w):
    B = x.shape[0]
    return np.concatenate([x.reshape(B, -1), u.reshape(B, -1), w.reshape(B, -1)], axis=1)


def _initial(ocp: OCP, x0, bounds: Bounds, guess: Guess | None):
    """Host-side (numpy) initial iterate, clipped to the box; x_0 = x0."""
    B = x0.shape[0]
    if guess is None:
        x = np.repeat(x0[:, None, :], ocp.N + 1, axis=1)
        u = np.zeros((B, ocp.N, ocp.m))
        w = np.zeros((B, ocp.num_extra))
    else:
        x, u, w = (np.array(a, dtype=np.float64) for a in guess)
    x[:, 0] = x0
    z = _join_np(x, u, w)
    xl, xu = np.array(bounds.x_lb, dtype=np.float64), np.array(bounds.x_ub, dtype=np.float64)
    xl[:, 0], xu[:, 0] = -np.inf, np.inf
    lb = _join_np(xl, np.asarray(bounds.u_lb, np.float64), np.asarray(bounds.w_lb, np.float64))
    ub = _join_np(xu, np.asarray(bounds.u_ub, np.float64), np.asarray(bounds.w_ub, np.float64))
    return np.clip(z, lb, ub)


@lru_cache(maxsize=64)
def _sizes(ocp: OCP, p_struct, dtype):
    """(ne, ni): numbers of equalities and inequalities (traced once per OCP and params)."""
    from jlmpc.nlp import functions as fn

    p0 = jax.tree.unflatten(p_struct[0], [jax.ShapeDtypeStruct(sh, dt)
                                          for sh, dt in p_struct[1]])
    z = jax.ShapeDtypeStruct((ocp.num_variables,), dtype)
    x0 = jax.ShapeDtypeStruct((ocp.n,), dtype)
    c, g = jax.eval_shape(lambda v, a, p: (fn.equalities(ocp, v, a, p),
                                           fn.inequalities(ocp, v, p)), z, x0, p0)
    return int(c.shape[0]), int(g.shape[0])


def _valid(P, q, A, l, u):
    """Whether QP data are finite with l <= u, l < INF and u > -INF: one bool, or one per
    subproblem of a batch ([B, ...] arrays, tested at once)."""
    lead = P.shape[:-2]

    def finite(M):
        return np.isfinite(M).reshape(*lead, -1).all(-1)

    return finite(P) & finite(A) & finite(q) & ((l <= u) & (l < INF) & (u > -INF)).all(-1)


def _qp(session, P, q, A, l, u, valid=None):
    """One subproblem through a host solver session, or None if it has no usable solution.
    The bridge's input checks (`solve_qp`) are skipped: P is the eigenvalue-modified
    Hessian, positive definite by construction (`subproblem._convexify_blocks`), so only the
    finiteness of the model's values is tested (`_valid`; `valid` if the caller tested the
    batch at once): a NaN from f, g or h is a failed QP, as the bridge's INVALID_INPUT was."""
    if not (_valid(P, q, A, l, u) if valid is None else valid):
        return None
    r = session.solve(P, q, A, l, u)
    return r if usable(int(r.status)) else None


def _l1_violation(c, g):
    """||c||_1 + ||max(g, 0)||_1 per problem of a batch (c [B, ne], g [B, ni]) -> [B]."""
    return np.sum(np.abs(c), axis=1) + np.sum(np.maximum(g, 0.0), axis=1)


def _correction(session, merit, z, d, P, q, A, l, u, lin, cg, which, ne: int, ni: int,
                target, alphas, mu, x0j, params, npdt):
    """The second-order correction (`SQPSettings.second_order_correction`) for the problems
    `which` [B] whose full step failed: each one's QP again with the constraint rows' bounds
    -(c(z + d) - J_c d) (equalities) and -(g(z + d) - J_g d) (upper bound of the
    inequalities), the box rows unchanged; then phi(z + d_hat) for all of them in one merit
    call. Returns (accepted [B]: phi(z + d_hat) <= target, d_hat [B, nz], max violation at
    z + d_hat [B])."""
    B, nz = d.shape
    d_soc = np.zeros((B, nz))
    tried = np.zeros(B, bool)
    for b in np.nonzero(which)[0]:
        lb, ub = l[b].copy(), u[b].copy()
        rc = np.einsum("ij,j->i", lin.Jc[b], d[b]) - cg[b, :ne]
        lb[:ne] = ub[:ne] = rc
        ub[ne:ne + ni] = np.einsum("ij,j->i", lin.Jg[b], d[b]) - cg[b, ne:ne + ni]
        r = _qp(session, P[b], q[b], A[b], lb, ub)
        if r is not None:
            d_soc[b], tried[b] = r.x, True
    if not tried.any():
        return tried, d_soc, np.zeros(B)
    phi, mviol, _ = unpack_merit(np.asarray(merit(z.astype(npdt), d_soc.astype(npdt), alphas,
                                                  mu.astype(npdt), x0j, params)), len(alphas))
    return tried & (phi[:, 0] <= target), d_soc, mviol[:, 0]


def _solve(ocp: OCP, x0, params, bounds: Bounds, guess, s: SQPSettings,
           params_batched: bool, num_problems: int | None = None) -> SQPResult:
    start = time.perf_counter()
    dtype = jnp.result_type(float)          # float64 with x64, else float32 (no dispatch)
    npdt = np.dtype(dtype)
    x0 = np.asarray(x0, np.float64)
    B = x0.shape[0]
    z = _initial(ocp, x0, bounds, guess)
    bounds = Bounds(*(np.asarray(a, npdt) for a in bounds))   # host: jit arguments as they are
    x0j = np.asarray(x0, npdt)
    build = batched_builder(ocp, s.hess_reg, s.max_step, params_batched)
    merit = batched_merit(ocp, params_batched)
    alph = 0.5 ** np.arange(s.line_search_steps)
    alphas = alph.astype(npdt)
    leaves, tree = jax.tree.flatten(params)
    p_shapes = tuple((np.shape(a)[1:] if params_batched else np.shape(a), jnp.result_type(a))
                     for a in leaves)          # jnp.asarray(a).dtype, without a dispatch
    ne, ni = _sizes(ocp, (tree, p_shapes), dtype)
    nz = z.shape[1]
    session = as_solver(s.backend, s.qp_settings).session()
    session_el = (session if s.backend != "daqp" else
                  as_solver(ELASTIC_BACKEND, None).session())

    y_eq = np.zeros((B, ne))
    y_in = np.zeros((B, ni))
    mu = np.full(B, float(s.mu0))
    rho = float(s.elastic_penalty)
    status = np.full(B, int(NLPStatus.NOT_RUN), np.int32)
    iters = np.zeros(B, np.int32)
    viol = np.full(B, np.inf)
    stall = np.zeros(B, np.int32)
    el_run = np.zeros(B, np.int32)          # elastic iterations in a row
    el_limit = s.max_iter + 1 if s.elastic_limit is None else s.elastic_limit
    ls_fail = np.zeros(B, np.int32)
    active = np.ones(B, bool)
    if num_problems is not None:            # padding slots: never solved (NOT_RUN)
        active[num_problems:] = False

    for _ in range(s.max_iter):
        if not active.any():
            break
        P, q, A, l, u, lin = unpack_qp(np.asarray(build(z.astype(npdt), y_eq.astype(npdt),
                                                        y_in.astype(npdt), x0j, params,
                                                        bounds)), nz, ne, ni)
        d = np.zeros((B, nz))
        elastic = np.zeros(B, bool)
        valid = _valid(P, q, A, l, u)
        for b in np.nonzero(active)[0]:
            viol[b] = lin.max_violation[b]
            iters[b] += 1
            r = _qp(session, P[b], q[b], A[b], l[b], u[b], bool(valid[b]))
            if r is not None:
                d[b] = r.x
            else:          # inconsistent linearisation: the elastic QP, from the same pieces
                r = _qp(session_el, *elastic_qp(P[b], q[b], A[b], l[b], u[b], ne, ni, rho))
                if r is None:
                    status[b] = int(NLPStatus.QP_FAILED)
                    active[b] = False
                    continue
                d[b] = r.x[:nz]
                elastic[b] = True
            y_eq[b], y_in[b] = r.y[:ne], r.y[ne:ne + ni]

        # convergence / infeasibility tests at the current iterate
        el_run = np.where(elastic, el_run + 1, 0)
        step = np.max(np.abs(d), axis=1)
        zscale = np.maximum(1.0, np.max(np.abs(z), axis=1))
        small = step <= s.tol_step * zscale
        Hd = np.einsum("bij,bj->bi", P[:, :nz, :nz], d)
        gscale = np.maximum(1.0, np.max(np.abs(lin.grad), axis=1, initial=0.0))
        compl = np.max(np.abs(y_in * lin.g), axis=1, initial=0.0)
        kkt = np.maximum(np.max(np.abs(Hd), axis=1), compl) <= s.tol_opt * gscale
        small_or_kkt = small | kkt
        for b in np.nonzero(active)[0]:
            if small_or_kkt[b] and viol[b] <= s.tol_feas * zscale[b]:
                status[b] = int(NLPStatus.CONVERGED)
                active[b] = False
            elif elastic[b] and viol[b] > s.tol_feas * zscale[b] and (
                    small[b] or el_run[b] >= el_limit):
                status[b] = int(NLPStatus.INFEASIBLE)
                active[b] = False
        if not active.any():
            break

        # penalty update and line search on the l1 merit function
        ymax = np.maximum(np.max(np.abs(y_eq), axis=1, initial=0.0),
                          np.max(np.abs(y_in), axis=1, initial=0.0))
        mu = np.maximum(mu, 1.5 * ymax + 1.0)
        mu = np.where(elastic, np.maximum(mu, rho), mu)
        # directional derivative of phi along d (upper estimate, S l1 QP theory)
        c_lin = lin.c + np.einsum("bij,bj->bi", lin.Jc, d)
        g_lin = lin.g + np.einsum("bij,bj->bi", lin.Jg, d)
        v0 = _l1_violation(lin.c, lin.g)
        v1 = _l1_violation(c_lin, g_lin)
        D = np.einsum("bi,bi->b", lin.grad, d) + mu * (v1 - v0)
        D = np.minimum(D, 0.0)
        phi, mviol, cg = unpack_merit(np.asarray(merit(
            z.astype(npdt), d.astype(npdt), alphas, mu.astype(npdt), x0j, params)), len(alph))
        phi0 = lin.F + mu * v0
        slack = 1e-12 * np.maximum(1.0, np.abs(phi0))
        ok = phi <= phi0[:, None] + s.armijo * alph[None, :] * D[:, None] + slack[:, None]
        soc = np.zeros(B, bool)
        if s.second_order_correction:
            # the Maratos signature: the rejected full step raised the l1 violation
            v_full = _l1_violation(cg[:, :ne], cg[:, ne:ne + ni])
            soc, d_soc, viol_soc = _correction(session, merit, z, d, P, q, A, l, u, lin, cg,
                                               active & ~ok[:, 0] & ~elastic & (v_full > v0),
                                               ne, ni,
                                               phi0 + s.armijo * D + slack, alphas, mu,
                                               x0j, params, npdt)
        for b in np.nonzero(active)[0]:
            if soc[b]:             # the corrected full step passed the test
                ls_fail[b] = stall[b] = 0
                z[b] = z[b] + d_soc[b]
                viol[b] = viol_soc[b]
                continue
            k = int(np.argmax(ok[b])) if ok[b].any() else len(alph) - 1
            if not ok[b].any():
                ls_fail[b] += 1
                if ls_fail[b] >= 3:
                    status[b] = int(NLPStatus.LINE_SEARCH_FAILED)
                    active[b] = False
                    continue
            else:
                ls_fail[b] = 0
            z[b] = z[b] + alph[k] * d[b]
            new_v = mviol[b, k]
            if elastic[b] and new_v > s.tol_feas * zscale[b] and new_v > (1 - 1e-3) * viol[b]:
                stall[b] += 1
                if stall[b] >= s.infeasible_patience:
                    status[b] = int(NLPStatus.INFEASIBLE)
                    active[b] = False
            else:
                stall[b] = 0
            viol[b] = new_v

    status[active] = int(NLPStatus.MAX_ITER)
    # values at the returned iterate (d = 0: every alpha of the line search's grid gives it;
    # the grid's shape keeps the line search's compiled merit)
    zn = z.astype(npdt)
    Fval, viol, _ = unpack_merit(np.asarray(merit(zn, np.zeros_like(zn), alphas,
                                                  np.zeros(B, npdt), x0j, params)), len(alph))
    Fval, viol = Fval[:, 0], viol[:, 0]
    nx, nu = (ocp.N + 1) * ocp.n, ocp.N * ocp.m
    x = z[:, :nx].reshape(B, ocp.N + 1, ocp.n)
    u = z[:, nx:nx + nu].reshape(B, ocp.N, ocp.m)
    w = z[:, nx + nu:]
    elapsed = time.perf_counter() - start
    return SQPResult(np.asarray(x), np.asarray(u), np.asarray(w), np.asarray(Fval),
                     status, iters, np.asarray(viol), y_eq, y_in, np.full(B, elapsed))
