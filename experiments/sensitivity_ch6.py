"""Issue 17: d(iteration cost)/d(disturbance bound) and d/d(x0) of the robust closed loops of
Chapter 6, by the implicit adjoint of the JAX interior point, against central finite
differences on the same samples.

Set-up (Section 6.6.4's): example (6.26) with |w|_inf <= wbar (wbar0 = 0.1), iteration 0 from
a robust linear controller u = K x (R0 loops from x0), then iteration 1: the LP (6.12) with
CS~^0, Q~^0 from those loops, held fixed. Differentiated (jlmpc/robust/sensitivity.py): the
realised cost J_i = sum_{t<T} h(x_t, u_t) of R closed loops driven by w_t = wbar xi_{i,t},
xi ~ U[-1, 1]^2 fixed (common random numbers), wbar entering both the disturbances and the
scenario tree's vertices; and the same J_i as a function of x0. Two versions of the LP: with a
small proximal term rho/2 |z|^2 that makes its solution unique (the default rho = 1e-3), and
rho = 0, the LP (6.12) itself, whose degenerate optimal face makes the closed loop depend on
the solver's selection (module docstring of the library module; docs/ROBUST.md).
The horizon is N = 2 (the thesis: 3): the adjoint factorises the dense KKT matrix of all
n_z + n_c ~ 1,000 rows per LP (N = 3: 2,500-3,900 already with CS~^0 = O), which is what this
2-core CPU affords.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments import _progress
from experiments._args import finite_float, nonneg_int, positive_float, positive_int
from experiments._compare import AtMost, Holds, row
from experiments._output import save_figure
from jlmpc.examples import ROBUST_W_BOUND, robust_double_integrator
from jlmpc.robust import linear_iteration, next_terminal, robust_linear_gain
from jlmpc.robust.sensitivity import (
    closed_loop_costs,
    finite_differences,
    loop_model,
    sensitivity,
)
from jlmpc.solvers import IPM, IPMSettings, Status
from jlmpc.terminals import polyhedral_terminal
from rollouts.disturbances import box_uniform

TOL = 1e-5   # issue 17: relative 1e-5 where smooth
DESCRIPTION = "Issue 17: d(iteration cost)/d(w bound) and d/d(x0) of Ch. 6 robust loops vs FD"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)


def add_arguments(parser):
    parser.add_argument("--R", type=positive_int, default=24, help="closed loops")
    parser.add_argument("--T", type=positive_int, default=10, help="closed-loop steps")
    parser.add_argument("--R0", type=nonneg_int, default=2,
                        help="iteration-0 (linear controller) loops that build CS~^0, Q~^0 "
                             "(0: CS~^0 = O, Q~^0 = 0)")
    parser.add_argument("--x0", type=finite_float, nargs=2, default=[-4.0, 0.0])
    parser.add_argument("--N", type=positive_int, default=2, help="horizon of (6.12)")
    parser.add_argument("--mrpi-epsilon", type=positive_float, default=1e-2,
                        help="outer approximation error of the mRPI set O")
    parser.add_argument("--regularisation", type=positive_float, default=1e-3,
                        help="rho of the proximal term rho/2 |z|^2 that makes the LP's "
                             "solution unique (the rho = 0 LP is also run)")
    parser.add_argument("--step", type=positive_float, default=1e-5,
                        help="central finite-difference step (wbar and x0)")
    parser.add_argument("--sweep", type=positive_int, default=12,
                        help="bounds in the cost-vs-wbar figure")
    parser.add_argument("--ipm-eps", type=positive_float, default=1e-10,
                        help="tolerance of the JAX interior point (its active set, which the "
                             "adjoint uses, is only as sharp as the solution)")
    parser.add_argument("--ipm-max-iter", type=positive_int, default=100)
    parser.add_argument("--seed", type=nonneg_int, default=0)
    parser.add_argument("--quick", action="store_true", help="R = 4, T = 6, 6 bounds in the sweep")


def _rel(g, fd, floor: float = 1e-6):
    return np.abs(g - fd) / np.maximum(np.maximum(np.abs(fd), np.abs(g)), floor)


def _one(model, wbar0, x0, xi, step, backend):
    """Gradient, finite differences and their comparison for one LoopModel."""
    t0 = time.perf_counter()
    s = jax.block_until_ready(sensitivity(model, wbar0, x0, xi, backend))
    t1 = time.perf_counter()
    fd = jax.block_until_ready(finite_differences(model, wbar0, x0, xi, step, step, backend))
    t2 = time.perf_counter()
    ok = np.asarray(s.valid) & np.asarray(fd.valid)
    gw, fw = np.asarray(s.grad_wbar), np.asarray(fd.fd_wbar)
    gx, fx = np.asarray(s.grad_x0), np.asarray(fd.fd_x0)
    rel_w, rel_x = _rel(gw, fw), _rel(gx, fx)
    chw, chx = np.asarray(fd.changed_wbar), np.asarray(fd.changed_x0)
    k = max(int(ok.sum()), 1)
    mean_g = [float(gw[ok].sum() / k)] + list(gx[ok].sum(0) / k)
    mean_fd = [float(fw[ok].sum() / k)] + list(fx[ok].sum(0) / k)
    smooth_w, smooth_x = ok & ~chw, ok[:, None] & ~chx

    def stat(r, mask):
        return {"median": float(np.median(r[mask])) if mask.any() else None,
                "max": float(np.max(r[mask])) if mask.any() else None, "loops": int(mask.sum())}

    return {
        "cost": np.asarray(s.cost), "grad_wbar": gw, "fd_wbar": fw, "grad_x0": gx, "fd_x0": fx,
        "valid": np.asarray(s.valid), "n_valid": int(s.n_valid),
        "fd_valid": np.asarray(fd.valid), "changed_wbar": chw, "changed_x0": chx,
        "inaccurate_steps": (np.asarray(s.info.status) == int(Status.SOLVED_INACCURATE)).sum(1),
        "mean_cost": float(np.asarray(s.cost)[ok].sum() / k),
        "mean_grad": mean_g, "mean_fd": mean_fd,
        "rel_err": {"mean_grad": list(_rel(np.array(mean_g), np.array(mean_fd))),
                    "wbar_unchanged": stat(rel_w, smooth_w),
                    "wbar_changed": stat(rel_w, ok & chw),
                    "x0_unchanged": stat(rel_x, smooth_x),
                    "x0_changed": stat(rel_x, ok[:, None] & chx)},
        "rel_err_wbar": rel_w, "rel_err_x0": rel_x,
        "above_tol": int((rel_w[smooth_w] > TOL).sum() + (rel_x[smooth_x] > TOL).sum()),
        "derivatives": int(smooth_w.sum() + smooth_x.sum()),
        "active_set_changes": {"wbar": int((ok & chw).sum()),
                               "x0": [int((ok & chx[:, j]).sum()) for j in range(gx.shape[1])]},
        "seconds": {"gradient": t1 - t0, "finite_differences": t2 - t1},
        "_info": s.info,
    }


def run(args) -> dict:
    if args.quick:
        args.R, args.T, args.sweep = min(args.R, 4), min(args.T, 6), min(args.sweep, 6)
    wbar0 = float(ROBUST_W_BOUND)
    prob = robust_double_integrator(args.N, 1.0, 1.0, args.mrpi_epsilon)
    x0 = np.asarray(args.x0, float)
    key = jax.random.PRNGKey(args.seed)
    k0, k1 = jax.random.split(key)
    if args.R0 > 0:
        K, _ = robust_linear_gain(prob, x0, 120)
        lifted, _, _ = linear_iteration(prob, K, x0, box_uniform(
            k0, [-wbar0] * 2, [wbar0] * 2, (args.R0, 120)))
        terminal = next_terminal([lifted])
    else:
        terminal = polyhedral_terminal(prob.O)
    xi = box_uniform(k1, [-1.0] * 2, [1.0] * 2, (args.R, args.T))
    x0j = jnp.asarray(x0)
    backend = IPM(IPMSettings(max_iter=args.ipm_max_iter, eps=args.ipm_eps))
    out, infos = {}, {}
    for name, rho in (("regularised", args.regularisation), ("lp", 0.0)):
        model = loop_model(prob, terminal, wbar0, rho)
        _progress.note(args, f"sensitivity-ch6: {name} (rho = {rho:g}), R = {args.R}, "
                             f"T = {args.T}, LP {model.blp.lp.A.shape}")
        res = _one(model, wbar0, x0j, xi, args.step, backend)
        infos[name] = res.pop("_info")
        out[name] = res
        if name == "regularised":
            res["sweep"] = _sweep(model, wbar0, x0j, xi, args.sweep, backend)
            res["lp_shape"] = list(model.blp.lp.A.shape)
    reg, lp = out["regularised"], out["lp"]
    arr = _arrival(prob, infos["regularised"])
    ru = reg["rel_err"]
    rows = [
        row("valid loops (every LP usable), rho > 0 / rho = 0",
            f"{reg['n_valid']} / {lp['n_valid']} of {args.R}",
            note="invalid loops are zeroed and counted, never averaged in"),
        row("rel. error of the mean gradient [d/dwbar, d/dx0_1, d/dx0_2] vs FD, rho > 0",
            max(reg["rel_err"]["mean_grad"]), TOL, AtMost(),
            f"central differences, step {args.step:g}, same samples; the mean includes the "
            f"loops of the next rows"),
        row("per-loop rel. error, loops without an active-set change (rho > 0), median",
            _max(ru["wbar_unchanged"]["median"], ru["x0_unchanged"]["median"]), TOL, AtMost(),
            "the larger of the d/dwbar and d/dx0 medians"),
        row("per-loop rel. error, loops without an active-set change (rho > 0), max",
            _max(ru["wbar_unchanged"]["max"], ru["x0_unchanged"]["max"]), TOL, AtMost(),
            f"{reg['above_tol']} of {reg['derivatives']} loop derivatives above {TOL:g}: "
            f"steps with linearly dependent active rows (the tree LP is primally "
            f"degenerate), where the adjoint's regularised KKT solve is a least-squares "
            f"compromise (docs/ROBUST.md)"),
        row("loops whose active set or cost piece changed between +/- (wbar, x0_1, x0_2)",
            [reg["active_set_changes"]["wbar"]] + reg["active_set_changes"]["x0"],
            note="kinks between the two evaluations: the difference quotient is not a "
                 "derivative there (rel. errors reported separately)"),
        row("rel. error of the mean gradient vs FD, rho = 0 (the LP (6.12) itself)",
            max(lp["rel_err"]["mean_grad"]),
            note="degenerate LP: the interior point's point of the optimal face moves with the "
                 "data, the adjoint differentiates its active set (docs/ROBUST.md)"),
        row("mean cost rho > 0 vs rho = 0 (relative change)",
            abs(reg["mean_cost"] - lp["mean_cost"]) / max(abs(lp["mean_cost"]), 1e-12),
            note="the proximal term's price in the realised cost"),
        row("loops reached O within T (rho > 0)", f"{int((arr >= 0).sum())} of {args.R}",
            note="J is summed over all T steps; h is 0 in O with u in KO"),
        row("gradients finite on every valid loop", bool(np.all(np.isfinite(reg["grad_x0"]))
                                                       and np.all(np.isfinite(reg["grad_wbar"]))),
            None, Holds(bool(np.all(np.isfinite(reg["grad_x0"])) and
                             np.all(np.isfinite(reg["grad_wbar"]))), "no NaN/inf")),
    ]
    plot(reg, lp, wbar0, args.out)
    result = {k: reg[k] for k in ("grad_wbar", "fd_wbar", "grad_x0", "fd_x0", "rel_err", "valid",
                                  "n_valid")}
    result.update({"regularised": {k: v for k, v in reg.items() if k not in result},
                   "lp": lp, "wbar0": wbar0, "x0": x0, "regularisation": args.regularisation,
                   "N": args.N, "R": args.R, "T": args.T, "R0": args.R0,
                   "arrival": arr, "comparison": rows})
    return result


def _sweep(model, wbar0, x0, xi, count, backend):
    """Mean cost over the loops valid at every bound of wbar0 [0.5, 1.5], in chunks of
    2 (1 + n) bounds: the batch shape of `finite_differences`, so nothing recompiles."""
    R, _, n = xi.shape
    chunk = 2 * (1 + n)
    ws = wbar0 * np.linspace(0.5, 1.5, count)
    pad = np.concatenate([ws, np.full(-count % chunk, wbar0)])
    J, v = [], []
    for i in range(0, len(pad), chunk):
        Ji, info = closed_loop_costs(model, jnp.repeat(jnp.asarray(pad[i:i + chunk]), R), x0,
                                     jnp.tile(xi, (chunk, 1, 1)), backend)
        J.append(np.asarray(Ji).reshape(chunk, R))
        v.append(np.asarray(info.valid).reshape(chunk, R))
    J, v = np.concatenate(J)[:count], np.concatenate(v)[:count]
    both = v.all(0)     # the loops valid at every bound of the sweep
    return {"wbar": ws, "mean_cost": J[:, both].mean(1) if both.any() else np.full(count, np.nan),
            "loops": int(both.sum()), "valid_per_bound": v.sum(1)}


def _max(*v):
    v = [x for x in v if x is not None]
    return max(v) if v else None


def _arrival(prob, info):
    """First t with x_t in O per loop (-1 if never)."""
    x = np.asarray(info.x)
    inside = np.asarray(prob.O.contains(jnp.asarray(x), 1e-9))
    return np.where(inside.any(1), np.argmax(inside, 1), -1)


def plot(reg, lp, wbar0, out):
    import matplotlib.pyplot as plt

    sw = reg["sweep"]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(sw["wbar"], sw["mean_cost"], "o-", label=f"mean realised cost ({sw['loops']} loops)")
    m = np.asarray(reg["valid"]) & np.asarray(reg["fd_valid"])
    J0 = float(np.mean(np.asarray(reg["cost"])[m])) if m.any() else np.nan
    g = np.mean(np.asarray(reg["grad_wbar"])[m]) if m.any() else np.nan
    w = np.asarray(sw["wbar"])
    ax.plot(w, J0 + g * (w - wbar0), "--", color="tab:red",
            label=r"tangent from the gradient at $\bar w_0$")
    ax.axvline(wbar0, color="tab:gray", lw=0.8)
    ax.set(xlabel=r"disturbance bound $\bar w$", ylabel="mean iteration cost",
           title=r"Iteration cost vs disturbance bound ($\rho > 0$)")
    ax.legend(loc="best")
    save_figure(fig, out, "cost_vs_wbar")

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, res, title in ((axes[0], reg, r"$\rho > 0$ (unique solution)"),
                           (axes[1], lp, r"$\rho = 0$ (the LP (6.12))")):
        ok = np.asarray(res["valid"]) & np.asarray(res["fd_valid"])
        ch = np.asarray(res["changed_wbar"])
        fw, gw = np.asarray(res["fd_wbar"]), np.asarray(res["grad_wbar"])
        fx, gx = np.asarray(res["fd_x0"]), np.asarray(res["grad_x0"])
        chx = np.asarray(res["changed_x0"])
        ax.plot(fw[ok & ~ch], gw[ok & ~ch], "o", label=r"$dJ_i/d\bar w$")
        ax.plot(fw[ok & ch], gw[ok & ch], "x", label=r"$dJ_i/d\bar w$, active set changed")
        for j in range(fx.shape[1]):
            mj = ok & ~chx[:, j]
            ax.plot(fx[mj, j], gx[mj, j], "s", ms=4, label=f"$dJ_i/dx_{{0,{j + 1}}}$")
        v = np.concatenate([fw[ok], gw[ok], fx[ok].ravel(), gx[ok].ravel()])
        if v.size:
            lim = [float(v.min()), float(v.max())]
            ax.plot(lim, lim, "-", color="tab:gray", lw=0.8, label="gradient = FD")
        ax.set(xlabel="central finite difference", ylabel="gradient (implicit adjoint)",
               title=title)
        ax.legend(loc="best", fontsize=7)
    save_figure(fig, out, "gradient_vs_fd")
