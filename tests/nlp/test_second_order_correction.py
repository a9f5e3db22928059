"""The SQP's second-order correction (`SQPSettings.second_order_correction`) on the Maratos
example of Nocedal and Wright (Example 15.4): min 2 (|x|^2 - 1) - x_1 s.t. |x|^2 = 1, solution
(1, 0), where the l1 merit rejects the full steps from points on the circle."""

import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.nlp import OCP, Guess, NLPStatus, SQPSettings, make_bounds, solve_ocp, solve_ocp_batch

#: x_1 = x_0 + u from x_0 = 0, so x_1 = u is the free point of the example
MARATOS = OCP(n=2, m=2, N=1, dynamics=lambda x, u, p: x + u,
              terminal_cost=lambda x, w, p: 2.0 * (x @ x - 1.0) - x[0],
              terminal_eq=lambda x, w, p: jnp.atleast_1d(x @ x - 1.0))
ANGLES = (0.05, 0.2, 0.5)


def _on_circle(theta):
    x1 = np.array([np.cos(theta), np.sin(theta)])
    return Guess(np.stack([np.zeros(2), x1]), x1[None], np.zeros(0))


@pytest.mark.parametrize("theta", ANGLES)
def test_the_correction_converges_to_the_same_point_in_fewer_iterations(theta):
    runs = [solve_ocp(MARATOS, np.zeros(2), None, make_bounds(MARATOS), _on_circle(theta),
                      SQPSettings(second_order_correction=soc)) for soc in (False, True)]
    for r in runs:
        assert r.status == NLPStatus.CONVERGED
        np.testing.assert_allclose(r.x[1], [1.0, 0.0], atol=1e-8)
        assert r.violation <= SQPSettings().tol_feas
    plain, corrected = runs
    assert corrected.iterations < plain.iterations
    np.testing.assert_allclose(corrected.objective, plain.objective, atol=1e-8)


def test_a_batch_with_the_correction_equals_its_single_solves():
    g = [_on_circle(t) for t in ANGLES]
    guess = Guess(*(np.stack([getattr(gi, f) for gi in g]) for f in ("x", "u", "w")))
    s = SQPSettings(second_order_correction=True)
    batch = solve_ocp_batch(MARATOS, np.zeros(2), None, make_bounds(MARATOS), guess, s,
                            batch_size=len(ANGLES))
    for b, gi in enumerate(g):
        one = solve_ocp(MARATOS, np.zeros(2), None, make_bounds(MARATOS), gi, s)
        assert int(batch.status[b]) == int(one.status)
        assert int(batch.iterations[b]) == int(one.iterations)
        np.testing.assert_allclose(batch.x[b], one.x, atol=1e-12)


def test_steps_the_line_search_accepts_are_unchanged():
    """A convex problem (linear dynamics, quadratic cost): every full step passes, so the
    correction never runs and the iterates are the plain SQP's."""
    ocp = OCP(n=2, m=1, N=5, dynamics=lambda x, u, p: jnp.array([x[0] + x[1], x[1] + u[0]]),
              stage_cost=lambda x, u, p: x @ x + u @ u, terminal_cost=lambda x, w, p: 10 * x @ x)
    b = make_bounds(ocp, u_lb=np.array([-0.5]), u_ub=np.array([0.5]))
    x0 = np.array([2.0, -1.0])
    r0, r1 = (solve_ocp(ocp, x0, None, b, settings=SQPSettings(second_order_correction=s))
              for s in (False, True))
    assert r0.status == r1.status == NLPStatus.CONVERGED
    assert r0.iterations == r1.iterations
    np.testing.assert_array_equal(r0.u, r1.u)
