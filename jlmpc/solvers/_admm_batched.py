"""The shared-factor ADMM phase run on a whole batch at once, batch-last, with compaction of
the slow problems.

`vmap` of a `while_loop` runs every problem until the slowest one stops (finished problems are
frozen by selects but still computed), so a batch costs B x its *maximum* iteration count.
Here the batch is explicit: arrays are [n, B] (features first, problems along the last axis,
which is what XLA's CPU matmuls run fastest on: x~ = M^-1 r is one [nz, nz] x [nz, B] GEMM),
and the loop runs in *levels*: level 0 iterates all B problems until at most B / 2 are
undecided, then those are gathered into a [n, B / 2] batch and iterated until at most B / 4
remain, and so on down to `MIN_LEVEL` problems, whose level runs to the end (`SHRINK` = 2
measured 15% faster than 4 on the MPC QP: the iteration counts are concentrated). A batch then
costs about sum_l B_l x (iterations of the B_l-th slowest problem) instead of B x max.

Iterations, checks and statuses are exactly those of `_admm_shared.run_shared` (the same
`admm_step` and `_admm.check_status`, which take trailing batch axes), so a problem's result
does not depend on the batch it is in.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from jlmpc.solvers import _admm, _admm_shared
from jlmpc.solvers._admm import QPStructure
from jlmpc.solvers._status import Status

MIN_LEVEL = 16
SHRINK = 2


def level_sizes(B: int) -> tuple:
    """Static batch sizes of the levels: B, B/2, B/4, ... (>= MIN_LEVEL)."""
    sizes = [B]
    while sizes[-1] > MIN_LEVEL:
        sizes.append(max(MIN_LEVEL, -(-sizes[-1] // SHRINK)))
    return tuple(sizes)


def _columns(pr: _admm.Problem, idx):
    return pr._replace(q=pr.q[:, idx], l=pr.l[:, idx], u=pr.u[:, idx])


def run_shared_batched(pr: _admm.Problem, kind, X0, Y0, op, cfg, tol, st: QPStructure,
                       form: str, max_iter: int, final: bool = True):
    """`run_shared` for a batch: pr.q [nz, B], pr.l, pr.u [nc, B] (m, D, E, c shared),
    X0 [nz, B], Y0 [nc, B]. Returns (x [nz, B], z [nc, B], y [nc, B], k [B], status [B])."""
    dt = pr.q.dtype
    B = pr.q.shape[1]
    sigma = jnp.asarray(cfg.sigma, dt)
    alpha = jnp.asarray(cfg.alpha, dt)
    rho_v = _admm.rho_vector(op.rho, kind, dt)
    every = cfg.check_every
    undecided = jnp.int32(Status.NOT_RUN)

    def interval(p, c):
        step = _admm_shared.admm_step(p, op, rho_v, sigma, alpha, st, form)
        return lax.fori_loop(0, every, step, c)

    z = jnp.clip(_admm.a_mul(pr.m, X0, st), pr.l, pr.u)
    k = jnp.zeros((B,), jnp.int32)
    status = jnp.full((B,), undecided)

    if cfg.fixed_iter:
        n_checks = max(1, -(-max_iter // every))
        x, z, y = lax.fori_loop(0, n_checks - 1, lambda _, c: interval(pr, c), (X0, z, Y0))
        xn, zn, yn = interval(pr, (x, z, y))
        status = _admm.check_status(pr, x, y, xn, zn, yn, jnp.asarray(True), tol, st)
        return xn, zn, yn, jnp.full((B,), n_checks * every, jnp.int32), status

    def run_level(p, c, stop_at):
        """Iterate the columns of c until at most stop_at are undecided (or the cap)."""
        def cond(c):
            x, z, y, k, status = c
            open_ = (status == undecided) & (k < max_iter)
            return jnp.sum(open_) > stop_at

        def body(c):
            x, z, y, k, status = c
            xn, zn, yn = interval(p, (x, z, y))
            kn = k + every
            new = _admm.check_status(p, x, y, xn, zn, yn, (kn >= max_iter) & final, tol, st)
            act = status == undecided
            keep = act[None, :]
            return (jnp.where(keep, xn, x), jnp.where(keep, zn, z), jnp.where(keep, yn, y),
                    jnp.where(act, kn, k), jnp.where(act, new, status))

        return lax.while_loop(cond, body, c)

    sizes = level_sizes(B)
    c = (X0, z, Y0, k, status)
    c = run_level(pr, c, sizes[1] if len(sizes) > 1 else 0)
    for li in range(1, len(sizes)):
        b = sizes[li]
        stop_at = sizes[li + 1] if li + 1 < len(sizes) else 0
        x, z, y, k, status = c
        open_ = (status == undecided) & (k < max_iter)
        idx = jnp.nonzero(open_, size=b, fill_value=0)[0]
        valid = jnp.arange(b) < jnp.sum(open_)
        sub = (x[:, idx], z[:, idx], y[:, idx], k[idx],
               jnp.where(valid, status[idx], jnp.int32(Status.SOLVED)))
        x2, z2, y2, k2, s2 = run_level(_columns(pr, idx), sub, stop_at)
        put = jnp.where(valid, idx, B)  # invalid slots write out of range: dropped
        c = (x.at[:, put].set(x2, mode="drop"), z.at[:, put].set(z2, mode="drop"),
             y.at[:, put].set(y2, mode="drop"), k.at[put].set(k2, mode="drop"),
             status.at[put].set(s2, mode="drop"))
    return c

