"""The jaxtyping shape annotations of the public types, checked at test time: each type is
built by the library (not by hand) and every annotated field is checked with
`jaxtyped(typechecker=beartype)`, dimensions shared across the fields of one value (e.g. a
QP's nz in P, q and A)."""

from __future__ import annotations

import typing

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from beartype import beartype
from jaxtyping import TypeCheckError, jaxtyped

from jlmpc.costs import quadratic_cost
from jlmpc.examples import clqr_first_trajectory, clqr_problem, double_integrator
from jlmpc.ftocp import build_ftocp
from jlmpc.learning import Trajectory, run_closed_loop
from jlmpc.memory import add_iteration, empty_memory
from jlmpc.policies import MPC
from jlmpc.safe_sets import local_safe_set
from jlmpc.sets import box
from jlmpc.solvers import solve_qp
from jlmpc.terminals import polyhedral_terminal, terminal_epigraph, terminal_hull
from rollouts import batch_rollouts, host_rollout, rollout, rollout_batch


def check(value):
    """Checks the annotated fields of a NamedTuple `value` (one shape memo for all fields)."""
    hints = typing.get_type_hints(type(value))
    fields = [f for f in value._fields if f in hints]
    src = f"def _check({', '.join(fields)}):\n    return None\n"
    ns = {}
    exec(src, ns)  # noqa: S102  (a checker function with one parameter per field)
    fn = ns["_check"]
    fn.__annotations__ = {f: hints[f] for f in fields}
    jaxtyped(typechecker=beartype)(fn)(**{f: getattr(value, f) for f in fields})
    for f in value._fields:       # nested annotated values (Solution.stats)
        v = getattr(value, f)
        if isinstance(v, tuple) and hasattr(v, "_fields") and typing.get_type_hints(type(v)):
            check(v)


@pytest.fixture(scope="module")
def clqr():
    problem = clqr_problem()
    traj = clqr_first_trajectory(problem)
    mem = add_iteration(empty_memory(2, len(traj.x), 2, 1), problem.cost, traj.x, traj.u)
    return problem, traj, mem


def test_qp_and_solutions_of_every_backend():
    sys = double_integrator()
    qp, _ = build_ftocp(sys, quadratic_cost(np.eye(2), np.eye(1)), box(-5.0, 5.0, dim=2),
                        box(-1.0, 1.0, dim=1), 4, jnp.array([1.0, 0.5]))
    check(qp)
    for backend in ("osqp", "clarabel", "jax", "jax-ipm"):
        check(solve_qp(*qp, backend=backend))
    Q = jnp.stack([qp.q, 2 * qp.q])
    check(solve_qp(qp.P, Q, qp.A, qp.l, qp.u, backend="jax"))       # batched: *batch
    check(solve_qp(np.asarray(qp.P), np.asarray(Q), np.asarray(qp.A), np.asarray(qp.l),
                   np.asarray(qp.u), backend="clarabel"))


def test_memory_terminals_and_safe_sets(clqr):
    problem, traj, mem = clqr
    check(mem)
    check(traj)
    hull = terminal_hull(mem, problem.goal, prune=True)
    check(hull)
    check(terminal_epigraph(hull))
    check(polyhedral_terminal(box(-1.0, 1.0, dim=2)))
    check(local_safe_set(mem, jnp.array([-1.0, 0.5]), 3, 1))


def test_rollouts(clqr):
    problem, _, _ = clqr
    A, B = jnp.asarray(problem.system.A), jnp.asarray(problem.system.B)

    def dyn(x, u):
        return A @ x + B @ u

    def pol(x):
        return jnp.clip(jnp.array([-0.4, -1.2]) @ x, -1.0, 1.0)[None], ()

    check(rollout(dyn, pol, jnp.array([1.0, 0.0]), 10))
    check(rollout_batch(dyn, jax.vmap(pol), jnp.ones((3, 2)), 10))
    ws = jnp.zeros((4, 10, 2))
    check(batch_rollouts(lambda x, u: dyn(x, u), pol, jnp.array([1.0, 0.0]), ws))
    hr = host_rollout(lambda x, u, t: np.asarray(dyn(x, u)),
                      lambda s, x, t: (np.asarray(pol(jnp.asarray(x))[0]), s, None),
                      np.array([1.0, 0.0]), 12, lambda x: float(x @ x) < 1e-6)
    check(hr)
    mpc = MPC(problem.system, problem.cost, problem.state_set, problem.input_set, 3)
    traj, _, failure = run_closed_loop(mpc.host("clarabel").solve, problem,
                                       np.array([-2.0, 1.0]), 1e-8, 100)
    assert failure is None
    check(traj)


def test_the_checker_can_fail():
    """A value whose fields disagree on a shared dimension (or have the wrong rank) fails."""
    good = Trajectory(np.zeros((5, 2)), np.zeros((4, 1)))
    check(good)
    with pytest.raises(TypeCheckError):
        check(Trajectory(np.zeros((5, 2)), np.zeros((4,))))              # u must be [L, m]
    qp, _ = build_ftocp(double_integrator(), quadratic_cost(np.eye(2), np.eye(1)),
                        box(-5.0, 5.0, dim=2), box(-1.0, 1.0, dim=1), 3, jnp.zeros(2))
    with pytest.raises(TypeCheckError):
        check(qp._replace(q=qp.q[:-1]))                               # nz disagrees
