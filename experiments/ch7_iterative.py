"""Section 7.5.1: the iterative task. Iteration 0 by a robust MPC (the tube MPC of
`jlmpc.policy_robust.tube`, the shortest feasible horizon from x0; the thesis does not say
which robust MPC it used), then LMPC iterations (7.23), (7.24) on the certainty-equivalent
system (7.4) from x0 = [5.656, 0]; CS^j, Q^j from the stored predictions. Table 7.1, Fig. 7.3.
"""

from __future__ import annotations

import time

import numpy as np

from experiments import _ch7, _progress
from experiments._args import positive_int
from experiments._compare import Close, Holds, row
from experiments._output import save_figure

DESCRIPTION = "Sec. 7.5.1: robust LMPC by policy parametrization, iterative task, Table 7.1"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)
THESIS = {"iteration_cost": [863.4245, 827.9588, 827.9380, 827.9371, 827.9371]}
X0 = [5.656, 0.0]


def add_arguments(parser):
    parser.add_argument("--quick", action="store_true", help="2 LMPC iterations instead of 4")
    parser.add_argument("--iterations", type=positive_int, default=4)
    parser.add_argument("--steps", type=positive_int, default=60,
                        help="closed-loop steps before a loop counts as not arrived")


def run(args) -> dict:
    problem = _ch7.setup()
    from jlmpc.policy_robust.iteration import closed_loop, stack_trees, update_safe_set
    from jlmpc.policy_robust.lmpc import algorithm1_problems, safe_set_forms
    from jlmpc.policy_robust.tube import shortest_horizon, tube_closed_loop
    from jlmpc.policy_robust.vertex_set import goal_set

    iterations = 2 if args.quick else args.iterations
    x0 = np.array(X0)
    N0 = shortest_horizon(problem, x0)
    xs, us, per = tube_closed_loop(problem, x0, N0, steps=args.steps)
    import jax.numpy as jnp

    cost0 = float(sum(float(problem.stage_cost(jnp.asarray(x), jnp.asarray(u)))
                      for x, u in zip(xs, us)))
    cs0 = goal_set(problem.O_vertices, problem.K)
    cs = update_safe_set(problem, cs0, [stack_trees(per)], safe_set_forms(cs0))
    history, costs, lmpc_costs, q_at_x0, loops = [cs], [cost0], [], [], [xs]
    times = []
    for j in range(1, iterations + 1):
        t0 = time.perf_counter()
        forms = safe_set_forms(cs)
        alg = algorithm1_problems(problem, forms)
        loop = closed_loop(problem, alg, forms, x0, None, steps=args.steps)
        q_at_x0.append(float(np.max(forms.qG @ x0 - forms.qg)))
        cs = update_safe_set(problem, cs, [loop.trees], forms)
        history.append(cs)
        costs.append(float(np.sum(loop.cost)))
        lmpc_costs.append(float(loop.lmpc_cost[0]))
        loops.append(loop.x)
        times.append(time.perf_counter() - t0)
        _progress.note(args, f"ch7-iterative: iteration {j}: cost {costs[-1]:.4f}, "
                             f"Q^(j-1)(x0) {q_at_x0[-1]:.4f}, {times[-1]:.1f} s")
    bound_ok = [c <= q + 1e-6 * max(1.0, q) for c, q in zip(costs[1:], q_at_x0)]
    from jlmpc.policy_robust.bounds import nominal_optimum

    lower = nominal_optimum(problem, x0).cost       # w = 0 optimum: J^j(x0) >= it for every j
    above_lower = all(c >= lower - 1e-6 * max(1.0, lower) for c in costs)
    nonincr = all(b <= a + 1e-6 * max(1.0, a) for a, b in zip(costs, costs[1:]))
    g, Qg, _ = _ch7.q_grid([history[0], history[-1]])
    q_ok = bool(np.all((Qg[1] <= Qg[0] + 1e-6 * (1 + np.abs(Qg[0])))[np.isfinite(Qg[0])]))
    _plot(args.out, history, loops, g, Qg)
    note = (f"iteration 0 is our tube MPC (horizon {N0}), not the thesis' unspecified robust "
            f"MPC; under the typeset h = 10|x|_O + |u|_KO no controller can cost less than the "
            f"w = 0 optimum {lower:.4f}, ~4x below Table 7.1; the thesis' numbers fit a squared "
            "cost (docs/POLICY_ROBUST.md, 'Table 7.1 gap')")
    comparison = [
        row("Table 7.1: iteration cost J^j(x0)", [round(c, 4) for c in costs],
            THESIS["iteration_cost"][:len(costs)], Close(rtol=0.01), note),
        row("non-increasing iteration cost", nonincr, True, Holds(nonincr, "J^{j+1} <= J^j")),
        row("J^j(x0) >= the w = 0 optimum (lower bound)", above_lower, True,
            Holds(above_lower, f"every iteration; bound {lower:.4f}")),
        row("Theorem 19: J^j(x0) <= Q^{j-1}(x0)", all(bound_ok), True,
            Holds(all(bound_ok), "every LMPC iteration")),
        row("Q^last <= Q^first on CS^first (grid)", q_ok, True, Holds(q_ok, "41x41 grid")),
    ]
    return {"iteration_cost": costs, "lmpc_cost_at_x0": lmpc_costs,
            "q_prev_at_x0": q_at_x0, "iteration0_horizon": N0, "nominal_lower_bound": lower,
            "safe_set_columns": [h.size for h in history], "iteration_seconds": times,
            "thesis": THESIS, "comparison": comparison}


def _plot(out, history, loops, g, Qg):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    for cs, lab, c in [(history[0], "$\\mathcal{CS}^1$ (from iteration 0)", "C0"),
                       (history[-1], "$\\mathcal{CS}^{last}$", "C3")]:
        P = _ch7.hull_polygon(cs)
        ax[0].plot(P[:, 0], P[:, 1], color=c, label=lab)
    for i, x in enumerate(loops):
        ax[0].plot(x[:, 0], x[:, 1], ".-", lw=0.8, label=f"iteration {i}" if i < 2 else None)
    ax[0].set_xlabel("$x_1$")
    ax[0].set_ylabel("$x_2$")
    ax[0].legend(fontsize=7)
    for k, (t, v) in enumerate([("first", Qg[0]), ("last", Qg[1])]):
        im = ax[k + 1].contourf(g, g, v, 20)
        fig.colorbar(im, ax=ax[k + 1])
        ax[k + 1].set_title(f"$Q^j$ ({t})")
        ax[k + 1].set_xlabel("$x_1$")
        ax[k + 1].set_ylabel("$x_2$")
    fig.tight_layout()
    save_figure(fig, out, "fig7_3_safe_set_q")
    plt.close(fig)
