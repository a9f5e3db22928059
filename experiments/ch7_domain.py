"""Section 7.5.2: domain enlargement. CS^0 = O, Q^0 = 0; at iteration j the initial state is the
furthest point of C^j (7.25) along a^j = [(-1)^j, 0] (moved inside by 1e-4), the closed loop
of (7.1), (7.24) runs under uniform disturbances on W, and CS^j, Q^j grow from the stored
predictions. Checked: CS^j nested, Q^{j+1} <= Q^j on CS^j (grid), and Monte Carlo closed loops
of the last iteration's LMPC with no constraint violation. Figures 7.4-7.6."""

from __future__ import annotations

import numpy as np

from experiments import _ch7
from experiments._args import positive_int
from experiments._compare import Equal, Holds, row
from experiments._output import save_figure

DESCRIPTION = "Sec. 7.5.2: robust LMPC domain enlargement (12 iterations), Figs. 7.4-7.6"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)
THESIS = {"iterations": 12, "monte_carlo": 100, "violations": 0}


def add_arguments(parser):
    parser.add_argument("--quick", action="store_true", help="3 iterations, 10 loops")
    parser.add_argument("--iterations", type=positive_int, default=12)
    parser.add_argument("--loops", type=positive_int, default=100)
    parser.add_argument("--steps", type=positive_int, default=40)
    parser.add_argument("--seed", type=int, default=0)


def run(args) -> dict:
    problem = _ch7.setup()
    from jlmpc.policy_robust.iteration import closed_loop
    from jlmpc.policy_robust.lmpc import algorithm1_problems, safe_set_forms
    from jlmpc.policy_robust.vertex_set import hull_hform

    iters = 3 if args.quick else args.iterations
    loops_n = 10 if args.quick else args.loops
    history, records = _ch7.domain_iterations(args, problem, iters, args.seed, args.steps)
    nested = []
    for a, b in zip(history, history[1:]):
        nested.append(bool(np.all(hull_hform(np.asarray(b.X)).contains(np.asarray(a.X), 1e-7))))
    g, Qg, _ = _ch7.q_grid(history[1:])
    q_mono, q_excess, q_missing = [], [], []
    for a, b in zip(Qg, Qg[1:]):
        m = np.isfinite(a)
        q_mono.append(bool(np.all(b[m] <= a[m] + 1e-6 * (1 + np.abs(a[m])))))   # NaN: False
        q_excess.append(float(np.nanmax(np.where(m, (b - a) / (1 + np.abs(a)), -np.inf)))
                        if m.any() else None)
        q_missing.append(int(np.sum(m & ~np.isfinite(b))))       # in CS^j, no Q^{j+1}
    bad = [(j + 1, e) for j, (ok, e) in enumerate(zip(q_mono, q_excess)) if not ok]
    q_note = "every consecutive pair" if not bad else (
        "fails for (j, j+1) = " + ", ".join(
            f"({j}, {j + 1}): max (Q^{{j+1}} - Q^j)/(1 + |Q^j|) = {e:.2e}, grid points "
            f"without Q^{{j+1}} {q_missing[j - 1]}" for j, e in bad[:4])
        + " (not investigated further)")
    done = [r for r in records if "failure" not in r]
    failure = next((r for r in records if "failure" in r), None)
    if not done:
        raise RuntimeError(f"ch7-domain: iteration 1 failed: {failure['failure']}")
    forms = safe_set_forms(history[-2])            # the LMPC of the last completed iteration
    alg = algorithm1_problems(problem, forms)
    x0 = np.array(done[-1]["x0"])
    rng = np.random.default_rng(args.seed + 1)
    mc, viol, arrived = [], 0, 0
    for _ in range(loops_n):
        ws = rng.uniform(-0.1, 0.1, size=(args.steps, 2))
        loop = closed_loop(problem, alg, forms, x0, ws, steps=args.steps, keep_trees=False)
        viol += int(np.sum(np.abs(loop.x) > 10 + 1e-9) + np.sum(np.abs(loop.u) > 1 + 1e-9))
        arrived += int(loop.arrival >= 0)
        mc.append(loop.x)
    _plot(args.out, history, g, Qg, mc)
    comparison = [
        row("x0^j along a^j", [r["x0"][0] for r in records], None, None,
            "the thesis gives no numbers for x0^j"),
        row("CS^j nested", all(nested), True, Holds(all(nested), "vertices of CS^j in CS^j+1")),
        row("Q^{j+1} <= Q^j on CS^j (41x41 grid)", all(q_mono), True,
            Holds(all(q_mono), "every consecutive pair"), "" if all(q_mono) else q_note),
        row("iterations completed", len(done), iters, Equal(),
            "" if failure is None else f"iteration {failure['j']}: {failure['failure'][:160]}"),
        row(f"constraint violations in {loops_n} Monte Carlo loops (iteration {len(done)})",
            viol, 0, Equal()),
        row("Monte Carlo loops that reach O", arrived, loops_n, Equal(),
            f"within {args.steps} steps"),
    ]
    return {"x0": [r["x0"] for r in records], "iterations": records,
            "iterations_completed": len(done), "failure": failure,
            "nested": nested, "q_non_increasing": q_mono, "q_max_relative_increase": q_excess,
            "q_grid_points_missing": q_missing,
            "monte_carlo_loops": loops_n,
            "violations": viol, "arrived": arrived, "thesis": THESIS, "comparison": comparison}


def _plot(out, history, g, Qg, mc):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4.2))
    for j, cs in enumerate(history):
        P = _ch7.hull_polygon(cs)
        ax.plot(P[:, 0], P[:, 1], lw=0.8, label=f"$\\mathcal{{CS}}^{{{j}}}$" if j % 3 == 0
                else None)
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")
    ax.legend(fontsize=7)
    save_figure(fig, out, "fig7_5_safe_sets")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 4.2))
    k = g.size // 2
    for j, q in enumerate(Qg):
        ax.plot(g, q[k], lw=0.8, label=f"$Q^{{{j + 1}}}(x_1, 0)$")
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$Q^j$")
    ax.legend(fontsize=6)
    save_figure(fig, out, "fig7_4_q_functions")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 4.2))
    for x in mc:
        ax.plot(x[:, 0], x[:, 1], lw=0.5)
    P = _ch7.hull_polygon(history[-1])
    ax.plot(P[:, 0], P[:, 1], "k", lw=0.8)
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")
    save_figure(fig, out, "fig7_6_monte_carlo")
    plt.close(fig)
