"""One iteration of the Chapter 7 design (Section 7.3): the closed loop of Algorithm 1 (7.24),
the stored predicted policies (7.9), then CS^j, U^j, Q^j from them ((7.11)-(7.19)).

    forms = safe_set_forms(cs)                   # data of iteration j - 1
    alg = algorithm1_problems(problem, forms)
    loop = closed_loop(problem, alg, forms, x0, ws)      # ws None: certainty equivalent (7.4)
    cs = update_safe_set(problem, cs, loop.trees)        # (7.13), (7.15)-(7.17), pruned

A stored prediction is checked before it enters the safe set (`check_trees`): its states in X,
inputs in U, level-N states in CS^{j-1} (Assumptions 13-14); a violation raises
InvalidTrajectory before any LP of the Q-function is solved.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jlmpc.policy_robust.lmpc import (
    Algorithm1,
    LMPCInfeasible,
    SafeSetForms,
    algorithm1,
    predicted_tree,
)
from jlmpc.policy_robust.qfunction import Trees, cost_to_go
from jlmpc.policy_robust.vertex_set import VertexSafeSet, append, prune


class InvalidTrajectory(ValueError):
    """A stored trajectory or prediction violates the (robust) constraints."""


class ClosedLoop(NamedTuple):
    """x [T+1, n], u [T, m], cost [T] = h(x_t, u_t), lmpc_cost [T] = J^LMPC(x_t), p [T] the
    chosen N_t, arrival (first t with x_t in O, -1 if never), trees (the predictions)."""

    x: np.ndarray
    u: np.ndarray
    cost: np.ndarray
    lmpc_cost: np.ndarray
    p: np.ndarray
    arrival: int
    trees: Trees | None


def stack_trees(per_step) -> Trees:
    """[(states, inputs)] of one level structure -> Trees with a leading axis T."""
    N = len(per_step[0][1])
    states = tuple(np.stack([s[k] for s, _ in per_step]) for k in range(N + 1))
    inputs = tuple(np.stack([u[k] for _, u in per_step]) for k in range(N))
    return Trees(states, inputs)


def check_trees(problem, forms: SafeSetForms, trees: Trees, tol: float = 1e-7,
                where: str = "check_trees") -> None:
    """The robust constraints of stored predictions: states in X, inputs in U (levels < N),
    level-N states in CS^{j-1}. Raises InvalidTrajectory naming the level."""
    N = trees.horizon
    for k in range(N):
        S, U = np.asarray(trees.states[k]), np.asarray(trees.inputs[k])
        ex = np.max(S @ problem.Hx.T - problem.hx)
        eu = np.max(U @ problem.Hu.T - problem.hu)
        if ex > tol or eu > tol:
            raise InvalidTrajectory(f"{where}: level {k} of a stored prediction leaves "
                                    f"{'X' if ex > tol else 'U'} by {max(ex, eu):.3g}")
    S = np.asarray(trees.states[N]).reshape(-1, problem.n)
    if not np.all(forms.cs.contains(S, tol)):
        raise InvalidTrajectory(f"{where}: a level-{N} predicted state is outside CS^(j-1)")


def closed_loop(problem, alg: Algorithm1, forms: SafeSetForms, x0, ws=None,
                steps: int = 60, fallback: bool = True,
                keep_trees: bool = True) -> ClosedLoop:
    """x_{t+1} = A x_t + B u_t + w_t with u_t from Algorithm 1 (7.24), until x_t in O or
    `steps`; ws [steps, n] or None (the certainty-equivalent system (7.4))."""
    x = np.asarray(x0, float)
    xs, us, cost, jl, ps, per = [x], [], [], [], [], []
    arrival = -1
    for t in range(steps):
        if problem.in_goal(x):
            arrival = t
            break
        try:
            st = algorithm1(alg, x, fallback)
        except LMPCInfeasible as e:
            raise LMPCInfeasible(f"closed_loop: step {t}: {e}") from e
        u = np.asarray(st.u)
        if keep_trees:
            per.append(predicted_tree(problem, alg.problems[st.p], st.z, x, u, forms.data))
        cost.append(float(problem.stage_cost(jnp.asarray(x), jnp.asarray(u))))
        jl.append(st.cost)
        ps.append(st.p)
        us.append(u)
        w = np.zeros(problem.n) if ws is None else np.asarray(ws[t], float)
        x = problem.A @ x + problem.B @ u + w
        xs.append(x)
    else:
        if problem.in_goal(x):
            arrival = steps
    trees = stack_trees(per) if per else None
    return ClosedLoop(np.array(xs), np.array(us).reshape(-1, problem.m), np.array(cost),
                      np.array(jl), np.array(ps, int), arrival, trees)


def update_safe_set(problem, prev: VertexSafeSet, trees_list, forms: SafeSetForms | None = None,
                    do_prune: bool = True) -> VertexSafeSet:
    """CS^j, U^j, J^j from CS^{j-1} and the stored predictions (7.13), (7.15)-(7.16), (7.19);
    one batched LP call per level per tree batch; pruned (`vertex_set.prune`)."""
    cs = prev
    for trees in trees_list:
        if trees is None:
            continue
        if forms is not None:
            check_trees(problem, forms, trees)
        J, _ = cost_to_go(problem, trees, prev)
        X, U = trees.columns()
        Jc = np.concatenate([j.reshape(-1) for j in J[:-1]])
        cs = append(cs, X, U, Jc)
    return prune(cs) if do_prune else cs


class FirstIterations(NamedTuple):
    """Section 7.5.1's first sets: CS^0 = O, CS^1 from iteration 0 (the tube MPC), CS^2 after
    one LMPC iteration (7.24) from x0, the LMPC of iteration 1 (alg1 over CS^1) and its loop."""

    cs0: VertexSafeSet
    cs1: VertexSafeSet
    cs2: VertexSafeSet
    alg1: Algorithm1
    loop: object


def first_iterations(problem, x0, horizon: int = 6) -> FirstIterations:
    """CS^0, CS^1 and CS^2 of Section 7.5.1 from x0 (iteration 0: the tube MPC of `horizon`
    steps; iteration 1: the LMPC on the certainty-equivalent system)."""
    from jlmpc.policy_robust.lmpc import algorithm1_problems, safe_set_forms
    from jlmpc.policy_robust.tube import tube_closed_loop
    from jlmpc.policy_robust.vertex_set import goal_set

    x0 = np.asarray(x0, float)
    _, _, per = tube_closed_loop(problem, x0, horizon)
    cs0 = goal_set(problem.O_vertices, problem.K)
    cs1 = update_safe_set(problem, cs0, [stack_trees(per)], safe_set_forms(cs0))
    f1 = safe_set_forms(cs1)
    alg1 = algorithm1_problems(problem, f1)
    loop = closed_loop(problem, alg1, f1, x0)
    return FirstIterations(cs0, cs1, update_safe_set(problem, cs1, [loop.trees], f1), alg1,
                           loop)
