"""tune-mpc (issue 17): gradient descent (optax) through the closed loop on the weights and
the terminal-cost scale of a short-horizon MPC (N = 3, no terminal set) for the CLQR of
Section 4.6.1, minimising the true closed-loop cost over a batch of initial states; compared
with the LMPC's iteration cost (the project's convex LMPC, as ch4-clqr runs it) and the CLQR
optimum (the long-horizon QP of ch4-clqr)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments import _progress
from experiments._args import positive_float, positive_int
from experiments._compare import AtMost, Holds, row
from experiments._output import integer_ticks, save_figure
from jlmpc import gradients as gr
from jlmpc.examples import CLQR_START, clqr_first_trajectory, clqr_optimum, clqr_problem
from jlmpc.learning import learn
from jlmpc.policies import MPC
from jlmpc.solvers import IPMSettings

DESCRIPTION = "issue 17: tune an N=3 MPC's weights by gradients through the CLQR closed loop"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)

THESIS = {"lmpc_iteration_cost_x0_text": 596.68, "x0_text": [-15.0, 1.0], "N": 3}


def add_arguments(parser):
    parser.add_argument("--steps", type=positive_int, default=60,
                        help="gradient steps (optax Adam)")
    parser.add_argument("--lr", type=positive_float, default=0.05,
                        help="Adam learning rate on the log-weights")
    parser.add_argument("--batch", type=positive_int, default=16,
                        help="initial states of the training batch ([-15, 1] and samples "
                             "from which the initial MPC's loop is feasible)")
    parser.add_argument("--horizon-T", type=positive_int, default=60,
                        help="closed-loop length T (the cost is summed over T steps)")
    parser.add_argument("--lmpc-iterations", type=positive_int, default=20,
                        help="iterations of the convex LMPC reference (as ch4-clqr)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true",
                        help="3 gradient steps, batch 4, T = 30, 3 LMPC iterations")


def _candidate_states(count: int, seed: int) -> np.ndarray:
    """[-15, 1] and count - 1 states uniform in [-15, 15] x [-3, 3]."""
    rng = np.random.default_rng(seed)
    rest = np.stack([rng.uniform(-15, 15, count - 1), rng.uniform(-3, 3, count - 1)], 1)
    return np.concatenate([CLQR_START[None], rest]).astype(np.float64)


def _params(theta, base: gr.MPCParams) -> gr.MPCParams:
    """log-weights theta [4] = (log q1, log q2, log r, log s) -> MPC parameters (PSD by
    construction)."""
    e = jnp.exp(theta)
    return base._replace(Q=jnp.diag(e[:2]), R=e[2:3][None], terminal_scale=e[3])


def run(args) -> dict:
    import optax

    if args.quick:
        args.steps, args.batch, args.horizon_T, args.lmpc_iterations = 3, 4, 30, 3
    problem = clqr_problem()
    mpc = MPC(problem.system, problem.cost, problem.state_set, problem.input_set, THESIS["N"])
    loop, base = gr.mpc_loop(mpc, args.horizon_T, backend="jax-ipm",
                             settings=IPMSettings(eps=1e-10), engine="batch")
    loss = gr.quadratic_loop_cost(np.asarray(problem.cost.Q), np.asarray(problem.cost.R))
    # the batch: [-15, 1] and the first candidates whose closed loop is feasible for the
    # initial weights (an N = 3 MPC without terminal set is not recursively feasible
    # everywhere; the candidates it fails from are counted, not trained on)
    pool = _candidate_states(4 * args.batch, args.seed)
    pool_valid = np.asarray(jax.jit(loop)(base, jnp.asarray(pool)).valid)
    if not pool_valid[0]:
        raise RuntimeError("tune-mpc: the initial MPC fails from [-15, 1]")
    keep = np.flatnonzero(pool_valid)[:args.batch]
    X0 = jnp.asarray(pool[keep])
    objective = gr.masked_objective(loop, loss, reduce="mean")

    @jax.jit
    def value_and_grad(theta):
        (v, (per, valid)), g = jax.value_and_grad(
            lambda t: objective(_params(t, base), X0), has_aux=True)(theta)
        return v, g, per, valid

    @jax.jit
    def closed_loop(theta, X):
        return loop(_params(theta, base), X)

    theta = jnp.zeros(4)                 # Q = I, R = 1, terminal cost 1 x Q: the CLQR's h
    opt = optax.adam(args.lr)
    state = opt.init(theta)
    history, invalid, thetas = [], [], []
    _progress.note(args, f"tune-mpc: {args.steps} Adam steps on a batch of {args.batch}")
    t0 = time.perf_counter()
    with _progress.bar(args, args.steps, "gradient steps") as bar:
        for _ in range(args.steps):
            v, g, per, valid = value_and_grad(theta)
            history.append(float(v))
            invalid.append(int(np.sum(~np.asarray(valid))))
            thetas.append(np.asarray(theta).tolist())
            upd, state = opt.update(g, state, theta)
            theta = optax.apply_updates(theta, upd)
            bar.update()
    v, _, per, valid = value_and_grad(theta)
    history.append(float(v))
    invalid.append(int(np.sum(~np.asarray(valid))))
    thetas.append(np.asarray(theta).tolist())
    wall = time.perf_counter() - t0

    x0 = jnp.asarray(CLQR_START)[None]
    before = closed_loop(jnp.zeros(4), x0)
    after = closed_loop(theta, x0)
    after_batch = closed_loop(theta, X0)
    J_before = float(loss(None, before.rollout.x[0], before.rollout.u[0]))
    J_after = float(loss(None, after.rollout.x[0], after.rollout.u[0]))
    tail_norm = float(jnp.linalg.norm(after.rollout.x[0, -1]))

    _progress.note(args, f"tune-mpc: the convex LMPC reference ({args.lmpc_iterations} "
                         f"iterations) and the CLQR optimum")
    traj0 = clqr_first_trajectory(problem, CLQR_START)
    lm = learn(problem, CLQR_START, traj0, THESIS["N"], args.lmpc_iterations,
               backend="clarabel")
    J_lmpc = float(lm.iteration_cost[-1])
    opt_ref = clqr_optimum(problem, CLQR_START)
    J_opt = float(opt_ref["dare_terminal"])

    ok = np.asarray(after_batch.valid)
    xs, us = np.asarray(after_batch.rollout.x)[ok], np.asarray(after_batch.rollout.u)[ok]
    x_viol = float(max(0.0, np.abs(xs).max() - 15.0))
    u_viol = float(max(0.0, np.abs(us).max() - 5.0))
    w = np.exp(np.asarray(theta))
    plot(args.out, history, invalid, before, after, opt_ref["x"], J_lmpc, J_opt)
    comparison = [
        row("tuned N=3 MPC, closed-loop cost from x0=[-15, 1]", J_after,
            THESIS["lmpc_iteration_cost_x0_text"],
            note=f"before tuning {J_before:.4f}; our LMPC after {args.lmpc_iterations} "
                 f"iterations {J_lmpc:.4f}; CLQR optimum {J_opt:.4f}; the thesis' 596.68 is "
                 f"the LMPC's"),
        row("tuning lowers the batch's closed-loop cost", f"{history[0]:.4f} -> "
            f"{history[-1]:.4f}", check=Holds(history[-1] < history[0],
                                               "final < initial mean cost"), thesis=None),
        row("tuned cost - CLQR optimum (x0=[-15, 1])", J_after - J_opt,
            note="the optimum is the infinite-horizon constrained LQR (long QP, DARE tail)"),
        row("tuned cost - our LMPC (x0=[-15, 1])", J_after - J_lmpc),
        row("tuned loops: max state-constraint violation (|x|_inf <= 15)", x_viol, 1e-6,
            AtMost(), note="" if x_viol <= 1e-6 else "over the valid tuned loops"),
        row("tuned loops: max input-constraint violation (|u| <= 5)", u_viol, 1e-6, AtMost(),
            note="" if u_viol <= 1e-6 else "over the valid tuned loops"),
        row("tuned loops whose FTOCP failed (zeroed in the gradient, excluded above)",
            int(np.sum(~ok)), 0, AtMost(),
            note="" if ok.all() else "an N = 3 MPC without terminal set is not recursively "
                                     "feasible: the tuned weights lose these loops"),
        row("gradient steps with a failed loop (zeroed, counted)",
            int(np.sum(np.asarray(invalid) > 0))),
        row("candidate initial states infeasible for the initial MPC (not in the batch)",
            int(np.sum(~pool_valid[:keep[-1] + 1]))),
        row(f"|x_T| of the tuned loop from [-15, 1] (T = {args.horizon_T})", tail_norm,
            note="the closed-loop cost is summed over T steps; the tail beyond is ~|x_T|^2"),
        row("gradient steps (s, incl. compilation)", wall),
    ]
    return {
        "cost_history": history,
        "invalid_per_step": invalid,
        "theta_history": thetas,
        "tuned_weights": {"Q_diag": w[:2].tolist(), "R": float(w[2]),
                          "terminal_scale": float(w[3])},
        "cost_before_x0_text": J_before,
        "cost_after_x0_text": J_after,
        "lmpc_cost_x0_text": J_lmpc,
        "lmpc_iteration_cost": np.asarray(lm.iteration_cost).tolist(),
        "clqr_optimum_x0_text": J_opt,
        "batch_cost_before": history[0],
        "batch_cost_after": history[-1],
        "batch_valid_after": ok.tolist(),
        "constraint_violation": {"state": x_viol, "input": u_viol},
        "initial_states": np.asarray(X0).tolist(),
        "wall_time_s": wall,
        "thesis": THESIS,
        "comparison": comparison,
    }


def plot(out_dir, history, invalid, before, after, x_opt, J_lmpc, J_opt):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(np.arange(len(history)), history, "o-", ms=3, label="batch mean closed-loop cost")
    bad = np.flatnonzero(np.asarray(invalid) > 0)
    if bad.size:
        ax.plot(bad, np.asarray(history)[bad], "rx", ms=7,
                label="a loop failed (zeroed, mean over the valid ones)")
    ax.set(xlabel="gradient step", ylabel="mean closed-loop cost $J$",
           title="tune-mpc: cost vs gradient step (N = 3 MPC)")
    integer_ticks(ax, "x")
    ax.legend(loc="best")
    save_figure(fig, out_dir, "cost_vs_step")

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for r, lab, st in ((before, "MPC before tuning", "s-"), (after, "MPC after tuning", "o-")):
        x = np.asarray(r.rollout.x[0])
        ax.plot(x[:, 0], x[:, 1], st, ms=3, label=lab)
    ax.plot(np.asarray(x_opt)[:, 0], np.asarray(x_opt)[:, 1], "k-", lw=1,
            label=f"CLQR optimum (J = {J_opt:.2f})")
    ax.set(xlabel="$x_1$", ylabel="$x_2$",
           title=f"closed loops from [-15, 1] (our LMPC: J = {J_lmpc:.2f})")
    ax.legend(loc="best", fontsize=8)
    save_figure(fig, out_dir, "trajectories_before_after")
