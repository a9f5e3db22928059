"""The SQP's QP subproblem, built in ONE jitted (and vmapped) function per OCP.

At an iterate z with multipliers (y_eq, y_in), the step d solves

    min  1/2 d' H d + grad F' d
    s.t. c + J_c d = 0,   g + J_g d <= 0,   max(lb - z, -D) <= d <= min(ub - z, D)

(D = `max_step`, a safeguard box) with H the Hessian of the Lagrangian
L = F + y_eq' c + y_in' g (by `jax.hessian`), made positive definite by replacing each
eigenvalue lambda with max(|lambda|, reg * max(1, max|lambda|)). When these linearised
constraints are inconsistent the solver falls back to the elastic (S l1 QP) form

    min  1/2 d' H d + grad F' d + rho (1's_p + 1's_n + 1't)
    s.t. c + J_c d = s_p - s_n,   g + J_g d <= t,   s_p, s_n, t >= 0,  box on d,

which is always feasible and is the model of the l1 merit function with penalty rho.
Both are in the canonical form of the solver bridge (`l <= A v <= u`); the normal QP is built
by ONE jitted and vmapped call per batch, the elastic one from its pieces on the host.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jlmpc.nlp import functions as fn
from jlmpc.nlp.ocp import OCP, Bounds
from jlmpc.solvers import INF


class Linearization(NamedTuple):
    """What the builder returns besides the QP: values at z, for the merit function."""

    F: jax.Array
    grad: jax.Array
    c: jax.Array
    Jc: jax.Array
    g: jax.Array
    Jg: jax.Array
    max_violation: jax.Array


def _convexify(H, reg):
    H = 0.5 * (H + H.T)
    lam, V = jnp.linalg.eigh(H)
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(lam)))
    lam = jnp.maximum(jnp.abs(lam), reg * scale)
    return (V * lam[None, :]) @ V.T


def stage_blocks(ocp: OCP):
    """Index arrays of the diagonal blocks of the Lagrangian Hessian in z: (x_k, u_k) for
    k = 0..N-1 ([N, n+m]) and (x_N, w) ([n+num_extra]). Every term of the FTOCP (l, f, g, h
    of one stage; V, e, c of x_N and w) depends on one block only, so the Hessian is
    block diagonal with exactly these blocks."""
    n, m, N = ocp.n, ocp.m, ocp.N
    nx = (N + 1) * n
    k = np.arange(N)[:, None]
    stage = np.concatenate([k * n + np.arange(n), nx + k * m + np.arange(m)], axis=1)
    last = np.concatenate([N * n + np.arange(n), nx + N * m + np.arange(ocp.num_extra)])
    return stage, last


def _convexify_blocks(H, reg, blocks):
    """`_convexify` of a block-diagonal H, one small eigh per block: the eigenpairs of H are
    those of its blocks, so the result is the same matrix (|lambda| floored at
    reg * max(1, max|lambda|) over all blocks), at a fraction of one nz x nz eigh."""
    stage, last = blocks
    Hs = H[stage[:, :, None], stage[:, None, :]]
    Hs = 0.5 * (Hs + jnp.swapaxes(Hs, 1, 2))
    Hl = H[last[:, None], last[None, :]]
    Hl = 0.5 * (Hl + Hl.T)
    lam_s, V_s = jnp.linalg.eigh(Hs)
    lam_l, V_l = jnp.linalg.eigh(Hl)
    scale = jnp.maximum(1.0, jnp.maximum(jnp.max(jnp.abs(lam_s)), jnp.max(jnp.abs(lam_l))))
    lam_s = jnp.maximum(jnp.abs(lam_s), reg * scale)
    lam_l = jnp.maximum(jnp.abs(lam_l), reg * scale)
    Ms = jnp.einsum("bij,bj,bkj->bik", V_s, lam_s, V_s)
    Ml = (V_l * lam_l[None, :]) @ V_l.T
    out = jnp.zeros_like(H).at[stage[:, :, None], stage[:, None, :]].set(Ms)
    return out.at[last[:, None], last[None, :]].set(Ml)


def _clip_inf(v):
    return jnp.clip(v, -INF, INF)


def _lagrangian_gradient(ocp: OCP, y_eq, y_in, x0, p):
    """v -> ((grad L(v), c(v), g(v)), (c(v), g(v), F(v))), L = F + y_eq'c + y_in'g: one
    reverse pass through the FTOCP's functions, so that ONE forward-mode Jacobian of it
    gives the Lagrangian Hessian, J_c and J_g, and its aux the values (what
    `jax.hessian(L)`, two `jax.jacfwd`s and the plain calls gave, bit for bit, from one
    trace of each function instead of three)."""
    def values(v):
        return fn.equalities(ocp, v, x0, p), fn.inequalities(ocp, v, p), fn.objective(ocp, v, p)

    def grad_and_values(v):
        (c, g, F), pull = jax.vjp(values, v)
        (gl,) = pull((y_eq, y_in, jnp.ones((), F.dtype)))
        return (gl, c, g), (c, g, F)

    return grad_and_values


def build_qp(ocp: OCP, z, y_eq, y_in, x0, p, bounds: Bounds, *, reg: float,
             max_step: float):
    """(P, q, A, l, u, Linearization) of the QP subproblem at z; pure JAX. The rows of A are
    [J_c; J_g; I] (equalities, inequalities, the box on d), the layout `elastic_qp` reads."""
    grad = jax.grad(lambda v: fn.objective(ocp, v, p))(z)
    (H, Jc, Jg), (c, g, F) = jax.jacfwd(_lagrangian_gradient(ocp, y_eq, y_in, x0, p),
                                        has_aux=True)(z)
    H = _convexify_blocks(H, reg, stage_blocks(ocp))
    lb, ub = fn.box(ocp, bounds)
    d_lo = jnp.maximum(lb - z, -max_step)
    d_hi = jnp.minimum(ub - z, max_step)
    nz, ni = z.shape[0], g.shape[0]
    dt = z.dtype
    A = jnp.concatenate([Jc, Jg, jnp.eye(nz, dtype=dt)])
    l = jnp.concatenate([-c, jnp.full((ni,), -INF, dt), _clip_inf(d_lo)])
    u = jnp.concatenate([-c, -g, _clip_inf(d_hi)])
    mv = jnp.maximum(jnp.max(jnp.abs(c), initial=0.0), jnp.max(jnp.maximum(g, 0.0), initial=0.0))
    return H, grad, A, l, u, Linearization(F, grad, c, Jc, g, Jg, mv)


def elastic_qp(P, q, A, l, u, ne: int, ni: int, rho: float):
    """The elastic QP (S l1 QP, module docstring) in d and the slacks (s_p, s_n [ne],
    t [ni]), assembled on the host (NumPy) from the pieces of the normal QP of `build_qp`
    (P = H, q = grad F, A = [J_c; J_g; I], l, u): the same H and linearisation, so no second
    jitted build is needed when a linearisation is inconsistent."""
    nz = q.shape[0]
    ns = 2 * ne + ni
    Pe = np.zeros((nz + ns, nz + ns))
    Pe[:nz, :nz] = P
    qe = np.concatenate([q, np.full(ns, rho)])
    Ae = np.zeros((ne + ni + nz + ns, nz + ns))
    Ae[:ne + ni + nz, :nz] = A
    Ae[:ne, nz:nz + ne] = -np.eye(ne)
    Ae[:ne, nz + ne:nz + 2 * ne] = np.eye(ne)
    Ae[ne:ne + ni, nz + 2 * ne:] = -np.eye(ni)
    Ae[ne + ni + nz:, nz:] = np.eye(ns)
    le = np.concatenate([l, np.zeros(ns)])
    ue = np.concatenate([u, np.full(ns, INF)])
    return Pe, qe, Ae, le, ue


@lru_cache(maxsize=64)
def batched_builder(ocp: OCP, reg: float, max_step: float, params_batched: bool):
    """jit(vmap(build_qp)) over a leading batch axis (params shared if not params_batched),
    its outputs packed into ONE array [B, L] (one device-to-host copy per SQP iteration
    instead of thirteen; `unpack_qp` splits it)."""
    def one(z, y_eq, y_in, x0, p, bounds):
        P, q, A, l, u, lin = build_qp(ocp, z, y_eq, y_in, x0, p, bounds, reg=reg,
                                      max_step=max_step)
        return jnp.concatenate([P.reshape(-1), q, A.reshape(-1), l, u, lin.F[None], lin.c,
                                lin.g, lin.max_violation[None]])

    in_axes = (0, 0, 0, 0, 0 if params_batched else None, 0)
    return jax.jit(jax.vmap(one, in_axes=in_axes))


def unpack_qp(flat, nz: int, ne: int, ni: int):
    """(P [B, nz, nz], q, A [B, nc, nz], l, u, Linearization) from `batched_builder`'s
    packed host array [B, L] (views; grad is q, J_c and J_g are the first rows of A)."""
    B = flat.shape[0]
    nc = ne + ni + nz
    o = np.cumsum([0, nz * nz, nz, nc * nz, nc, nc, 1, ne, ni, 1])
    P = flat[:, o[0]:o[1]].reshape(B, nz, nz)
    q = flat[:, o[1]:o[2]]
    A = flat[:, o[2]:o[3]].reshape(B, nc, nz)
    l, u = flat[:, o[3]:o[4]], flat[:, o[4]:o[5]]
    lin = Linearization(flat[:, o[5]], q, flat[:, o[6]:o[7]], A[:, :ne], flat[:, o[7]:o[8]],
                        A[:, ne:ne + ni], flat[:, o[8]])
    return P, q, A, l, u, lin


@lru_cache(maxsize=64)
def batched_merit(ocp: OCP, params_batched: bool):
    """jit(vmap): phi(z + alpha d) = F + mu * ||violation||_1 for every alpha of a grid, the
    max violation there, and c, g at the full step z + d (what a second-order correction
    needs), packed: [B, 2 A + ne + ni] (one device-to-host copy; `unpack_merit` splits it)."""
    def one(z, d, alphas, mu, x0, p):
        def at(a):
            v = z + a * d
            c, g = fn.equalities(ocp, v, x0, p), fn.inequalities(ocp, v, p)
            return (fn.objective(ocp, v, p) + mu * fn.l1_violation(c, g),
                    fn.max_abs_violation(c, g))
        full = z + d
        return jnp.concatenate([jnp.stack(jax.vmap(at)(alphas)).reshape(-1),
                                fn.equalities(ocp, full, x0, p), fn.inequalities(ocp, full, p)])

    in_axes = (0, 0, None, 0, 0, 0 if params_batched else None)
    return jax.jit(jax.vmap(one, in_axes=in_axes))


def unpack_merit(flat, num_alphas: int):
    """(phi [B, A], max violation [B, A], [c; g] at z + d [B, ne + ni]) of `batched_merit`'s
    packed host array."""
    grid = flat[:, :2 * num_alphas].reshape(-1, 2, num_alphas)
    return grid[:, 0], grid[:, 1], flat[:, 2 * num_alphas:]
