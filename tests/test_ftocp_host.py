"""`build_ftocp(..., host=True)` (NumPy) builds the same QP as the jitted JAX builder, bit
for bit, for every terminal block, horizon and set kind (and a time-varying, offset model)."""

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jlmpc.costs import quadratic_cost
from jlmpc.examples import clqr_problem
from jlmpc.ftocp import (
    NoTerminal,
    TerminalEpigraph,
    TerminalPoint,
    TerminalSet,
    build_ftocp,
)
from jlmpc.sets import box, polytope
from jlmpc.terminals import padded_hull

PROB = clqr_problem()
A, B = np.asarray(PROB.system.A), np.asarray(PROB.system.B)
PTS = np.array([[0.0, 0.0], [-4.0, 1.0], [-8.0, 2.0], [-2.0, -1.0], [3.0, -1.5]])
DARE = scipy.linalg.solve_discrete_are(A, B, np.eye(2), np.eye(1))
TERMINALS = {
    "none": NoTerminal(),
    "zero": TerminalSet(box(0.0, 0.0, dim=2)),
    "dare": TerminalSet(box(-np.inf, np.inf, dim=2), DARE),
    "point": TerminalPoint(jnp.array([1.0, -0.5])),
    "hull": padded_hull(PTS, np.arange(5.0) * 7),
    "epigraph": TerminalEpigraph(jnp.eye(2), jnp.ones(2), jnp.array([[1.0, 2.0]]),
                                 jnp.array([0.5])),
}


@pytest.mark.parametrize("name", list(TERMINALS))
@pytest.mark.parametrize("N", [1, 3, 10])
def test_the_host_build_is_the_jitted_build(name, N):
    x0 = np.array([-15.0, 1.0])
    cost = quadratic_cost(np.diag([1.0, 2.0]), np.eye(1), x_ref=np.array([0.5, 0.0]))
    for X in (PROB.state_set, polytope(np.array([[1.0, 1.0], [-1.0, 0.0]]), np.ones(2))):
        want, lay = build_ftocp(PROB.system, cost, X, PROB.input_set, N, x0, TERMINALS[name])
        got, lay2 = build_ftocp(PROB.system, cost, X, PROB.input_set, N, x0, TERMINALS[name],
                                host=True)
        assert lay2 == lay
        for a, b in zip(got, want):
            assert isinstance(a, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
            assert np.array_equal(a, np.asarray(b))


def test_time_varying_dynamics_with_offset():
    As = np.stack([A, 1.1 * A, A])
    Bs = np.stack([B, B, 0.5 * B])
    c = np.array([[0.1, 0.0], [0.0, -0.2], [0.3, 0.3]])
    args = ((As, Bs), PROB.cost, PROB.state_set, PROB.input_set, 3, np.zeros(2))
    want, _ = build_ftocp(*args, offset=c)
    got, _ = build_ftocp(*args, offset=c, host=True)
    for a, b in zip(got, want):
        assert np.array_equal(a, np.asarray(b))
