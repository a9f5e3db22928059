"""Section 7.5.3: the safe policy (7.21). CS^J from the domain-enlargement iterations (Section
7.5.2; J = 12, --quick 3); Monte Carlo closed loops of (7.1), (7.21) from random x0 in CS^J
(uniform, by rejection), all loops batched in one LP call per step; Table 7.2: the
LMPC (7.24) against the safe policy on the same x0 and disturbances (a subset of loops: the
LMPC takes 4 LPs per state)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments import _ch7
from experiments._args import positive_int
from experiments._compare import Equal, row
from experiments._output import save_figure

DESCRIPTION = "Sec. 7.5.3: the safe policy (7.21), 1000 Monte Carlo loops, Table 7.2, Fig. 7.7"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)
THESIS = {"loops": 1000, "violations": 0, "time_lmpc_s": 4.6, "time_safe_s": 5e-3,
          "cost_lmpc": 77.1, "cost_safe": 80.0}


def add_arguments(parser):
    parser.add_argument("--quick", action="store_true", help="3 iterations, 100 loops, 5 LMPC")
    parser.add_argument("--iterations", type=positive_int, default=12)
    parser.add_argument("--loops", type=positive_int, default=1000)
    parser.add_argument("--lmpc-loops", type=positive_int, default=30)
    parser.add_argument("--steps", type=positive_int, default=60)
    parser.add_argument("--seed", type=int, default=0)


def safe_loops(problem, cs, x0, ws):
    """All loops at once, the safe policy (7.21) from Q's precomputed facets (exact; the
    batched LP is timed separately): x [R, T+1, n], u [R, T, m], cost [R], per-step time."""
    from jlmpc.policy_robust.qfunction import safe_policy_envelope, safe_policy_facets

    env = safe_policy_facets(cs)
    policy = jax.jit(lambda Z: safe_policy_envelope(env, Z))
    x = np.array(x0)
    R, T = ws.shape[:2]
    xs, us, cost, t_eval = [x], [], np.zeros(R), []
    done = problem.in_goal(x)
    for t in range(T):
        t0 = time.perf_counter()
        u, _, st = jax.block_until_ready(policy(jnp.asarray(x)))
        u = np.asarray(u)
        t_eval.append(time.perf_counter() - t0)
        if np.any(np.asarray(st)[~done] != 0):
            raise RuntimeError("safe_loops: a state left CS (the safe policy has no input)")
        Kx = x @ problem.K.T                           # in O: u = K x (zero cost), Prop. 8
        u = np.where(done[:, None], Kx, u)
        cost += np.where(done, 0.0, np.asarray(problem.stage_cost(jnp.asarray(x), jnp.asarray(u))))
        x = x @ problem.A.T + u @ problem.B.T + ws[:, t]
        xs.append(x)
        us.append(u)
        done = done | problem.in_goal(x)
    return np.stack(xs, 1), np.stack(us, 1), cost, done, np.array(t_eval)


def uniform_in(cs, R, rng):
    """R states uniform in CS (rejection from its bounding box, by its facets)."""
    from jlmpc.policy_robust.vertex_set import hull_hform

    X = np.asarray(cs.X)
    hf = hull_hform(X)
    lo, hi = X.min(0), X.max(0)
    out = []
    while sum(len(o) for o in out) < R:
        P = rng.uniform(lo, hi, size=(4 * R, X.shape[1]))
        out.append(P[hf.contains(P, -1e-6)])
    return np.concatenate(out)[:R]


def run(args) -> dict:
    problem = _ch7.setup()
    from jlmpc.policy_robust.iteration import closed_loop
    from jlmpc.policy_robust.lmpc import LMPCInfeasible, algorithm1_problems, safe_set_forms

    iters = 3 if args.quick else args.iterations
    R = 100 if args.quick else args.loops
    RL = 5 if args.quick else args.lmpc_loops
    history, records = _ch7.domain_iterations(args, problem, iters, args.seed, 40)
    cs = history[-1]                    # CS of the last completed iteration
    done_iters = sum("failure" not in r for r in records)
    failure = next((r for r in records if "failure" in r), None)
    rng = np.random.default_rng(args.seed + 7)
    x0 = uniform_in(cs, R, rng)
    ws = rng.uniform(-0.1, 0.1, size=(R, args.steps, 2))
    x, u, cost, done, t_eval = safe_loops(problem, cs, x0, ws)
    viol = int(np.sum(np.abs(x) > 10 + 1e-9) + np.sum(np.abs(u) > 1 + 1e-9))
    forms = safe_set_forms(cs)
    alg = algorithm1_problems(problem, forms)
    lm_cost, lm_time, lm_idx, lm_failed = [], [], [], []
    for i in range(RL):
        t0 = time.perf_counter()
        try:
            loop = closed_loop(problem, alg, forms, x0[i], ws[i], steps=args.steps,
                               keep_trees=False)
        except LMPCInfeasible as e:        # no usable LP at a step: counted, reported
            lm_failed.append({"loop": i, "error": str(e)[:300]})
            continue
        if len(loop.u):
            lm_time.append((time.perf_counter() - t0) / len(loop.u))
        lm_cost.append(float(np.sum(loop.cost)))
        lm_idx.append(i)
    per_state_facets = float(np.median(t_eval[1:]) / R) if len(t_eval) > 1 \
        else float(t_eval[0] / R)
    from jlmpc.policy_robust.qfunction import safe_policy
    from jlmpc.policy_robust.vertex_set import padded

    pc = padded(cs)                                # (7.21) by the batched LP, timed on x0
    jax.block_until_ready(safe_policy(pc, jnp.asarray(x0)))
    t_lp = []
    for _ in range(3):
        t0 = time.perf_counter()
        _, _, st_lp = jax.block_until_ready(safe_policy(pc, jnp.asarray(x0)))
        t_lp.append(time.perf_counter() - t0)
    per_state = float(np.median(t_lp) / R)
    lp_solved = int(np.sum(np.asarray(st_lp) == 0))
    _plot(args.out, cs, x)
    comparison = [
        row("iterations completed (CS^j used)", done_iters, iters, Equal(),
            "" if failure is None else f"iteration {failure['j']}: {failure['failure'][:160]}"),
        row(f"safe-policy loops reaching O ({R})", int(done.sum()), R, Equal()),
        row("constraint violations (safe policy)", viol, 0, Equal()),
        row("Table 7.2: time per evaluation, LMPC (s)",
            float(np.median(lm_time)) if lm_time else None,
            THESIS["time_lmpc_s"], None, "one state, 4 LPs batched (jax-ipm, CPU)"),
        row("Table 7.2: time per evaluation, safe policy (s)", per_state,
            THESIS["time_safe_s"], None, f"per state, batched LP over the {R} initial states "
            f"(CPU; {lp_solved} of {R} SOLVED)"),
        row("Table 7.2: time per evaluation, safe policy from Q's facets (s)", per_state_facets,
            THESIS["time_safe_s"], None, f"per state, batched over {R} states (CPU); "
            "the same policy, the one the loops use (docs/POLICY_ROBUST.md)"),
        row("LMPC loops without a usable LP at some step", len(lm_failed), 0, Equal(),
            "" if not lm_failed else f"of the first {RL}; e.g. {lm_failed[0]['error'][:160]}"),
        row("Table 7.2: mean closed-loop cost, LMPC", float(np.mean(lm_cost)) if lm_cost
            else None, THESIS["cost_lmpc"], None,
            f"the {len(lm_idx)} completed of the first {RL} of the {R} loops"),
        row("Table 7.2: mean closed-loop cost, safe policy (same loops)",
            float(np.mean(cost[lm_idx])) if lm_idx else None, THESIS["cost_safe"], None,
            f"all {R} loops: {float(np.mean(cost)):.2f}"),
    ]
    return {"loops": R, "arrived": int(done.sum()), "violations": viol,
            "safe_policy_cost_mean": float(np.mean(cost)),
            "safe_policy_cost_mean_lmpc_subset": float(np.mean(cost[lm_idx])) if lm_idx
            else None,
            "lmpc_cost_mean": float(np.mean(lm_cost)) if lm_cost else None, "lmpc_loops": RL,
            "lmpc_failed_loops": lm_failed,
            "time_per_evaluation_s": {"lmpc": float(np.median(lm_time)) if lm_time else None,
                                      "safe": per_state,
                                      "safe_facets": per_state_facets},
            "iterations_completed": done_iters, "failure": failure,
            "iterations": records, "thesis": THESIS, "comparison": comparison}


def _plot(out, cs, x):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4.2))
    for xi in x[:200]:
        ax.plot(xi[:, 0], xi[:, 1], lw=0.4)
    P = _ch7.hull_polygon(cs)
    ax.plot(P[:, 0], P[:, 1], "k", lw=0.8)
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")
    save_figure(fig, out, "fig7_7_safe_policy")
    plt.close(fig)
