"""Section 10.4.1: the data-based policy (10.8)-(10.10) on the CLQR (10.18).

The optimal trajectory (10.19) from x0 = [-1, 3] is computed independently (a horizon-100 QP
with the DARE cost-to-go as terminal cost, Clarabel; cut where |x|^2 <= 1e-10) and stored
(M = 1). From x0 and the 10 initial states of Table 10.1 the data-based policy runs in closed
loop (host, persistent DAQP model) until |x|^2 <= 1e-10: realised cost J(x0) against
Q^M(x0) (Proposition 3), constraints (Proposition 1), convergence (Proposition 2), and the
loop from x0 against the optimal trajectory. Table 10.2: Q^{M_1} from the optimal trajectory
and the 10 closed loops, Q^{M_2} from two optimal trajectories (x0 and [2.9033, 1.2959]).
Propositions 1 and 3 are also checked on random states of CS^M, with the batched policy
(the JAX interior point) compared with the host one. Figure 10.1.
"""

from __future__ import annotations

import time

import numpy as np

from experiments import _progress
from experiments._args import positive_int
from experiments._compare import Close, Equal, Holds, row
from experiments._output import save_figure

DESCRIPTION = "Sec. 10.4.1: data-based policy on the CLQR (10.18), Tables 10.1-10.2, Fig. 10.1"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)

THESIS = {
    "x0": [-1.0, 3.0],
    # Table 10.1: J(x0), Q^M(x0) for x0 and the 10 initial states (same order)
    "J": [112.53, 78.60, 62.00, 66.45, 62.96, 50.37, 63.11, 52.12, 58.04, 59.22, 63.34],
    "Q": [112.53, 89.60, 73.97, 79.23, 76.79, 63.69, 78.18, 65.74, 76.85, 74.06, 80.50],
    # Table 10.2: J^1, Q^{M_1}, J^2, Q^{M_2}
    "J1": [112.53, 78.60, 62.00, 66.45, 62.96, 50.37, 63.11, 52.12, 58.04, 59.22, 63.34],
    "QM1": [112.53, 78.60, 62.00, 66.45, 62.96, 50.37, 63.11, 52.12, 58.04, 59.22, 63.34],
    "J2": [112.53, 72.89, 59.43, 61.86, 58.97, 49.24, 58.76, 50.73, 53.85, 55.81, 58.63],
    "QM2": [112.53, 72.89, 62.12, 66.39, 64.38, 54.57, 65.04, 55.86, 62.65, 62.12, 65.74],
}
EPS = 1e-10          # |x|^2 <= EPS: the trajectory (10.19) and every closed loop end there
TOL = 1e-7           # slack of the checked inequalities (the LPs are solved to ~1e-9)


def add_arguments(parser):
    parser.add_argument("--quick", action="store_true", help="fewer random states (200)")
    parser.add_argument("--samples", type=positive_int, default=2000,
                        help="random states of CS^M for Propositions 1 and 3 (batched)")
    parser.add_argument("--max-steps", type=positive_int, default=400,
                        help="closed-loop steps before a loop counts as not converged")
    parser.add_argument("--optimal-N", type=positive_int, default=100,
                        help="horizon of the QP that computes the optimal trajectories")


def _memory(problem, trajectories):
    from jlmpc.memory import add_iteration, empty_memory

    steps = max(len(x) for x, _ in trajectories)
    mem = empty_memory(len(trajectories), steps, problem.system.n, problem.system.m)
    for x, u in trajectories:
        mem = add_iteration(mem, problem.cost, x, u)
    return mem


def _cost(x, u):
    """Realised cost (10.17) of a loop that ends at |x_L|^2 <= EPS: sum_k |x_k|^2 + |u_k|^2
    over the loop, plus h(x_L, 0) (the stored trajectories' terminal term)."""
    return float(np.sum(x ** 2) + np.sum(u ** 2))


def closed_loop(problem, data, x0, max_steps):
    """The data-based policy from x0 on the host: (x [L+1, n], u [L, m], Q^M(x0), statuses,
    step times, stop reason)."""
    from jlmpc.databased import HostDataPolicy
    from rollouts.host import host_rollout

    A, B = np.asarray(problem.system.A), np.asarray(problem.system.B)
    policy = HostDataPolicy(data)
    r = host_rollout(lambda x, u, t: A @ x + B @ u, policy.step, x0, max_steps,
                     goal=lambda x: float(x @ x) <= EPS, m=problem.system.m)
    x, u = r.trajectory()
    info = r.infos()
    if r.length:
        q0 = float(info["value"][0])
    elif r.stop == "goal":   # x0 is already in the goal ball: no step was taken
        q0 = float(policy(np.asarray(x0)).value)
    else:
        q0 = float(r.last_info["value"])
    status = np.asarray(info["status"]) if info is not None else np.zeros(0, int)
    return x, u, q0, status, r.step_time[: r.length], r.stop


def table(problem, data, starts, max_steps):
    rows = []
    for x0 in starts:
        x, u, q0, status, times, stop = closed_loop(problem, data, np.asarray(x0), max_steps)
        rows.append({"x0": list(map(float, x0)), "J": _cost(x, u), "Q": q0, "steps": len(u),
                     "stop": stop, "max_abs_x": float(np.abs(x).max()),
                     "max_abs_u": float(np.abs(u).max()) if len(u) else 0.0,
                     "statuses": sorted(set(map(int, status))), "_x": x, "_u": u,
                     "_times": times})
    return rows


def constraints_ok(problem, rows) -> bool:
    X, U = problem.state_set, problem.input_set
    return all(bool(np.all(np.asarray(X.contains(r["_x"], tol=TOL))))
               and bool(np.all(np.asarray(U.contains(r["_u"], tol=TOL)))) for r in rows)


def random_states(data, count, seed=0):
    """count states of CS^M: random convex combinations of 1-3 stored states (mixtures of
    sparse and spread weights, so the boundary is sampled too)."""
    rng = np.random.default_rng(seed)
    pts = np.asarray(data.x)[np.asarray(data.mask)]
    idx = np.argsort(rng.random((count, len(pts))), axis=1)[:, :3]   # 3 distinct per state
    w = rng.dirichlet(np.ones(3), size=count)
    k = rng.integers(1, 4, count)                       # how many of the 3 points are used
    w = np.where(np.arange(3)[None, :] < k[:, None], w, 0.0)
    w /= w.sum(axis=1, keepdims=True)
    return np.einsum("bk,bkn->bn", w, pts[idx])


def propositions(problem, data, X0, max_steps, loops=40):
    """Proposition 1 (x+ in CS^M, u in U) on the states X0 [S, n] with the batched JAX policy
    (against the host one), and Proposition 3 (J <= Q^M) on `loops` of them in closed loop."""
    import jax
    import jax.numpy as jnp

    from jlmpc.databased import HostDataPolicy, data_policy_batch, envelope, envelope_policy

    A, B = np.asarray(problem.system.A), np.asarray(problem.system.B)
    batch = jax.jit(lambda X: data_policy_batch(data, X))
    jX = jnp.asarray(X0)
    s = jax.block_until_ready(batch(jX))
    t0 = time.perf_counter()
    s = jax.block_until_ready(batch(jX))
    batch_time = time.perf_counter() - t0
    ok = np.isin(np.asarray(s.status), (0, 1))
    u = np.asarray(s.u)
    Xn = X0 @ A.T + u @ B.T
    s_next = batch(jnp.asarray(np.where(ok[:, None], Xn, 0.0)))
    host = HostDataPolicy(data)
    hs = [host(x) for x in X0[: min(len(X0), 200)]]
    hv = np.array([h.value for h in hs])
    hu = np.array([h.u for h in hs])
    k = len(hs)
    Uset = problem.input_set
    loops_rows = table(problem, data, X0[:loops], max_steps)
    env = envelope(data)
    fast = jax.jit(lambda X: envelope_policy(env, X))
    e = jax.block_until_ready(fast(jX))
    t0 = time.perf_counter()
    e = jax.block_until_ready(fast(jX))
    env_time = time.perf_counter() - t0
    return {
        "envelope_facets": int(np.shape(env.G)[0]),
        "envelope_vs_lp_max_value_diff": float(np.max(np.abs(np.asarray(e.value)[ok]
                                                             - np.asarray(s.value)[ok]))),
        "envelope_vs_lp_max_input_diff": float(np.max(np.abs(np.asarray(e.u)[ok] - u[ok]))),
        "envelope_evaluations_per_s": len(X0) / env_time,
        "states": len(X0),
        "usable": int(ok.sum()),
        "inputs_in_U": int(np.sum(np.asarray(Uset.contains(u[ok], tol=TOL)))),
        "next_in_CS": int(np.sum(np.isin(np.asarray(s_next.status)[ok], (0, 1)))),
        "next_in_X": int(np.sum(np.asarray(problem.state_set.contains(Xn[ok], tol=TOL)))),
        "batch_vs_host_max_value_diff": float(np.max(np.abs(np.asarray(s.value)[:k] - hv))),
        "batch_vs_host_max_input_diff": float(np.max(np.abs(u[:k] - hu))),
        "batch_evaluations_per_s": len(X0) / batch_time,
        "J_le_Q": int(sum(r["J"] <= r["Q"] + TOL * max(1.0, r["Q"]) for r in loops_rows)),
        "J_le_Q_loops": len(loops_rows),
        "converged": int(sum(r["stop"] == "goal" for r in loops_rows)),
        "max_J_minus_Q": float(max(r["J"] - r["Q"] for r in loops_rows)),
    }


def plot(problem, data, rows, x_opt, out_dir, tables):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.spatial import ConvexHull

    pts = np.asarray(data.x)[np.asarray(data.mask)]
    hull = pts[ConvexHull(pts).vertices]
    fig, ax = plt.subplots(figsize=(6.5, 4.5), layout="constrained")
    ax.fill(hull[:, 0], hull[:, 1], color="tab:blue", alpha=0.12,
            label="convex safe set $\\mathcal{CS}^M$ (10.6)")
    ax.plot(x_opt[:, 0], x_opt[:, 1], "o-", color="k", ms=4, lw=1,
            label="stored optimal trajectory (10.19)")
    for i, r in enumerate(rows):
        ax.plot(r["_x"][:, 0], r["_x"][:, 1], "s--", ms=3, lw=0.8, color="tab:red",
                label="data-based policy, closed loop" if i == 0 else None)
    ax.set(xlabel="$x_1$", ylabel="$x_2$",
           title="Fig. 10.1 analogue: closed loops of the data-based policy")
    ax.legend(fontsize=8, loc="best")
    save_figure(fig, out_dir, "fig10_1_closed_loops")

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4), layout="constrained")
    idx = np.arange(len(rows))
    for name, key, mk in (("$J(x_0)$", "J", "o"), ("$Q^M(x_0)$", "Q", "s")):
        a1.plot(idx, [r[key] for r in rows], mk, label=f"ours {name}")
        a1.plot(idx, THESIS[key], mk, mfc="none", color="gray", label=f"thesis {name}")
    a1.set(xlabel="initial state (Table 10.1 order)", ylabel="cost",
           title="Table 10.1: realised cost and Q-function")
    a1.legend(fontsize=8)
    for key, mk, lab in (("J1", "o", "$J^1$"), ("QM1", "s", "$Q^{M_1}$"), ("J2", "^", "$J^2$"),
                         ("QM2", "v", "$Q^{M_2}$")):
        a2.plot(idx, tables[key], mk, label=f"ours {lab}")
    a2.set(xlabel="initial state (Table 10.1 order)", ylabel="cost",
           title="Table 10.2: more data ($M_1$) vs optimal data ($M_2$)")
    a2.legend(fontsize=8, ncol=2)
    save_figure(fig, out_dir, "table10_costs")


def run(args) -> dict:
    import jax

    from jlmpc.databased import policy_data
    from jlmpc.examples import (
        DATABASED_START,
        DATABASED_STARTS,
        clqr_trajectory,
        databased_problem,
    )

    jax.config.update("jax_enable_x64", True)
    samples = min(args.samples, 200) if args.quick else args.samples
    problem = databased_problem()
    starts = np.vstack([DATABASED_START, DATABASED_STARTS])
    _progress.note(args, "ch10-double-integrator: the optimal trajectory (10.19)")
    x_opt, u_opt, J_star = clqr_trajectory(problem, DATABASED_START, args.optimal_N, EPS)
    x_2N, _, J_star_2N = clqr_trajectory(problem, DATABASED_START, 2 * args.optimal_N, EPS)
    data = policy_data(_memory(problem, [(x_opt, u_opt)]))

    _progress.note(args, "ch10-double-integrator: Table 10.1 (11 closed loops)")
    rows = table(problem, data, starts, args.max_steps)
    loop0 = rows[0]
    dev = float(np.abs(loop0["_x"] - x_opt[: len(loop0["_x"])]).max()) \
        if len(loop0["_x"]) == len(x_opt) else float("inf")

    _progress.note(args, "ch10-double-integrator: Table 10.2 (Q^M1, Q^M2)")
    data1 = policy_data(_memory(problem, [(x_opt, u_opt)] +
                                [(r["_x"], r["_u"]) for r in rows[1:]]))
    x_b, u_b, _ = clqr_trajectory(problem, DATABASED_STARTS[0], args.optimal_N, EPS)
    data2 = policy_data(_memory(problem, [(x_opt, u_opt), (x_b, u_b)]))
    rows1 = table(problem, data1, starts, args.max_steps)
    rows2 = table(problem, data2, starts, args.max_steps)
    tables = {"J1": [r["J"] for r in rows1], "QM1": [r["Q"] for r in rows1],
              "J2": [r["J"] for r in rows2], "QM2": [r["Q"] for r in rows2]}

    _progress.note(args, f"ch10-double-integrator: Propositions 1 and 3 on {samples} random "
                         "states of CS^M (batched)")
    props = propositions(problem, data, random_states(data, samples), args.max_steps)
    times = np.concatenate([r["_times"] for r in rows])
    plot(problem, data, rows, x_opt, args.out, tables)

    J = [r["J"] for r in rows]
    Q = [r["Q"] for r in rows]
    gap_note = (f"(10.18) as printed gives the optimal cost J*(x0) = {J_star:.4f} (horizons "
                f"{args.optimal_N} and {2 * args.optimal_N} agree); the thesis prints 112.53 "
                "for the same quantity, so its CLQR differs from the printed one (not "
                f"identified: sum |x_k|^2 alone is {float(np.sum(x_opt ** 2)):.2f}); every "
                "other entry inherits that difference")
    J_le_Q = [j <= q + TOL * max(1.0, q) for j, q in zip(J, Q)]
    comparison = [
        row("optimal cost J*(x0) of (10.18), horizon N vs 2N", J_star_2N, J_star,
            Close(rtol=1e-9), "the optimal trajectory (10.19), two horizons"),
        row("Table 10.1: J(x0) (11 initial states)", [round(v, 2) for v in J], THESIS["J"],
            Close(rtol=0.01), gap_note),
        row("Table 10.1: Q^M(x0)", [round(v, 2) for v in Q], THESIS["Q"], Close(rtol=0.01),
            gap_note),
        row("Proposition 3: J(x0) <= Q^M(x0), all 11", all(J_le_Q), True,
            Holds(all(J_le_Q), "J <= Q^M + 1e-7 |Q^M| at every x0"),
            f"{sum(J_le_Q)} of {len(J_le_Q)}"),
        row("Q^M(x0) = J(x0) = J*(x0) at the stored x0", [Q[0], J[0]], [J_star, J_star],
            Close(rtol=1e-7), "the optimal trajectory is stored"),
        row("closed loop from x0 = the optimal trajectory (max |x - x*|)", dev, 0.0,
            Close(atol=1e-6), "the thesis: 'overlaps with the optimal one'"),
        row("Proposition 1: constraints satisfied on all loops", constraints_ok(problem, rows),
            True, Equal()),
        row("Proposition 2: every loop reaches |x|^2 <= 1e-10",
            all(r["stop"] == "goal" for r in rows), True, Equal(),
            f"steps {[r['steps'] for r in rows]}"),
        row("Table 10.2: J^1 (data: optimal + 10 loops)", [round(v, 2) for v in tables["J1"]],
            THESIS["J1"], Close(rtol=0.01), gap_note),
        row("Table 10.2: Q^{M_1}", [round(v, 2) for v in tables["QM1"]], THESIS["QM1"],
            Close(rtol=0.01), gap_note),
        row("Table 10.2: J^2 (data: two optimal trajectories)",
            [round(v, 2) for v in tables["J2"]], THESIS["J2"], Close(rtol=0.01), gap_note),
        row("Table 10.2: Q^{M_2}", [round(v, 2) for v in tables["QM2"]], THESIS["QM2"],
            Close(rtol=0.01), gap_note),
    ]
    lower = [a <= b + TOL * max(1.0, b) for a, b in zip(tables["QM1"], Q)]
    same = [abs(a - b) <= 1e-6 * max(1.0, b) for a, b in zip(tables["J1"], J)]
    better = [a <= b + TOL * max(1.0, b) for a, b in zip(tables["J2"], J)]
    comparison += [
        row("Q^{M_1} <= Q^M (more data, a lower envelope)", all(lower), True,
            Holds(all(lower), "at all 11 states"), f"{sum(lower)} of 11"),
        row("J^1 = J ('does not improve')", all(same), True,
            Holds(all(same), "|J^1 - J| <= 1e-6 |J| at all 11 states"), f"{sum(same)} of 11"),
        row("J^2 <= J ('improves the closed-loop performance')", all(better), True,
            Holds(all(better), "at all 11 states"), f"{sum(better)} of 11"),
        row(f"Proposition 1 on {props['states']} random states of CS^M: x+ in CS^M, u in U",
            f"{props['next_in_CS']}/{props['usable']} in CS, {props['inputs_in_U']} in U",
            True, Holds(props["usable"] == props["states"] == props["next_in_CS"] ==
                        props["inputs_in_U"], "every state: usable, u in U, x+ in CS^M"),
            "batched policy (JAX interior point)"),
        row(f"Proposition 3 on {props['J_le_Q_loops']} random initial states",
            f"{props['J_le_Q']}/{props['J_le_Q_loops']}", True,
            Holds(props["J_le_Q"] == props["J_le_Q_loops"] == props["converged"],
                  "J <= Q^M and |x|^2 <= 1e-10 reached on every loop"),
            f"max J - Q^M = {props['max_J_minus_Q']:.3g}"),
        row("batched (JAX) vs host (DAQP) policy: max |value| / |u| difference",
            f"{props['batch_vs_host_max_value_diff']:.2g} / "
            f"{props['batch_vs_host_max_input_diff']:.2g}"),
        row("host policy step, median (us)", float(np.median(times) * 1e6),
            note="persistent DAQP model on the dual LP; this 2-core CPU"),
        row("batched policy evaluations per second (CPU)", props["batch_evaluations_per_s"],
            note=f"{props['states']} states in one jitted call"),
        row("precomputed envelope vs LP: max |value| / |u| difference",
            f"{props['envelope_vs_lp_max_value_diff']:.2g} / "
            f"{props['envelope_vs_lp_max_input_diff']:.2g}",
            note=f"{props['envelope_facets']} lower facets of the lifted data "
                 "(jlmpc.databased.envelope)"),
        row("precomputed envelope: evaluations per second (CPU)",
            props["envelope_evaluations_per_s"], note="the same states, one jitted call"),
    ]
    clean = lambda rs: [{k: v for k, v in r.items() if not k.startswith("_")}  # noqa: E731
                        for r in rs]
    return {
        "optimal_cost": J_star,
        "optimal_steps": len(u_opt),
        "table_10_1": [{"x0": r["x0"], "J": r["J"], "Q": r["Q"]} for r in rows],
        "table_10_2": [{"x0": r["x0"], "J1": a, "QM1": b, "J2": c, "QM2": d}
                       for r, a, b, c, d in zip(rows, tables["J1"], tables["QM1"],
                                                tables["J2"], tables["QM2"])],
        "closed_loops": {"M": clean(rows), "M1": clean(rows1), "M2": clean(rows2)},
        "propositions": props,
        "host_step_time_s": {"mean": float(times.mean()), "median": float(np.median(times)),
                             "max": float(times.max())},
        "thesis": THESIS,
        "comparison": comparison,
    }
