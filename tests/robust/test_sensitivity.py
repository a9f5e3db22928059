"""Gradients of the robust closed loops (jlmpc/robust/sensitivity.py) against central finite
differences on the same samples (common random numbers), the valid mask on an infeasible
member, the LP's affine dependence on the bound, and the bad-input errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.examples import robust_double_integrator
from jlmpc.robust.sensitivity import loop_model, sensitivity
from jlmpc.solvers import IPM, IPMSettings, Status
from jlmpc.terminals import polyhedral_terminal
from rollouts.disturbances import box_uniform
from tests.test_annotations import check

WBAR = 0.1
IPM_TIGHT = IPM(IPMSettings(eps=1e-10, max_iter=40))


@pytest.fixture(scope="module")
def case():
    prob = robust_double_integrator(2, 1.0, 1.0, 1e-2)
    term = polyhedral_terminal(prob.O)
    xi = box_uniform(jax.random.PRNGKey(3), [-1.0, -1.0], [1.0, 1.0], (2, 4))
    return prob, term, xi


def test_bound_lp_is_the_lp_of_the_scaled_vertices(case):
    prob, term, _ = case
    m = loop_model(prob, term, WBAR, regularisation=1e-3)
    ref = prob.ctrl.lp(term)
    lp = m.blp.at(WBAR)
    np.testing.assert_allclose(lp.l, ref.l, rtol=0, atol=1e-12)
    np.testing.assert_allclose(lp.u, ref.u, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(lp.A, ref.A)
    n = prob.ctrl.n
    assert float(jnp.abs(jnp.diag(lp.P)[:n]).max()) == 0.0
    assert np.allclose(jnp.diag(lp.P)[n:], 1e-3)
    assert float(jnp.abs(m.blp.du).max() + jnp.abs(m.blp.dl).max()) > 0   # the bound enters


def _perturbed(x0, xi, h):
    """The 2 (1 + n) R loops of central differences in wbar and each x0 coordinate."""
    R, _, n = xi.shape
    E = np.vstack([np.zeros((1, n)), h * np.eye(n)])
    Dw = np.concatenate([[h], np.zeros(n)])
    W = np.concatenate([WBAR + s * np.repeat(Dw, R) for s in (1, -1)])
    X = np.concatenate([np.asarray(x0)[None] + s * np.repeat(E, R, axis=0) for s in (1, -1)])
    return jnp.asarray(W), jnp.asarray(X), jnp.tile(xi, (2 * (1 + n), 1, 1))


def test_gradient_matches_central_differences(case):
    """One compiled `sensitivity` of the 2 (1 + n) R perturbed loops gives both the central
    differences (from its costs) and the gradients at +h and -h, whose mean is the derivative
    at the centre to O(h^2) where the loop is smooth (the test stays under one compilation;
    `finite_differences` itself is exercised by the sensitivity-ch6 run)."""
    prob, term, xi = case
    m = loop_model(prob, term, WBAR, regularisation=1e-3)
    x0 = jnp.array([-1.0, 0.0])
    h = 1e-5
    W, X, XI = _perturbed(x0, xi, h)
    s = sensitivity(m, W, X, XI, IPM_TIGHT)
    check(s)   # the jaxtyping annotations (tests/test_annotations.py)
    R, n = xi.shape[0], 2
    assert int(s.n_valid) == 2 * (1 + n) * R
    J = np.asarray(s.cost).reshape(2, 1 + n, R)
    fd = (J[0] - J[1]) / (2 * h)                                   # [1 + n, R]
    gw = np.asarray(s.grad_wbar).reshape(2, 1 + n, R)[:, 0].mean(0)
    gx = np.asarray(s.grad_x0).reshape(2, 1 + n, R, n)[:, 1:].mean(0)   # [n, R, n]
    gx = np.stack([gx[j, :, j] for j in range(n)])                 # [n, R]
    assert np.abs(gw).max() > 1e-3 and np.abs(gx).max() > 1e-3
    # no active-set change between the + and - loops of each pair (else: a kink in between)
    act = np.asarray(s.info.active).reshape((2, 1 + n, R, -1))
    same = np.all(act[0] == act[1], axis=-1)                       # [1 + n, R]
    assert same.any()
    np.testing.assert_allclose(gw[same[0]], fd[0][same[0]], rtol=1e-5, atol=1e-7)
    for j in range(n):
        np.testing.assert_allclose(gx[j][same[1 + j]], fd[1 + j][same[1 + j]], rtol=1e-5,
                                   atol=1e-7)


def test_valid_mask_on_an_infeasible_member(case):
    prob, term, xi = case
    m = loop_model(prob, term, WBAR, regularisation=1e-3)
    W, X, XI = _perturbed(jnp.array([-1.0, 0.0]), xi, 1e-5)   # the shapes compiled above
    bad = X.at[1].set(jnp.array([-9.0, 0.0]))                   # member 1: outside the domain
    s = sensitivity(m, W, bad, XI, IPM_TIGHT)
    ok = sensitivity(m, W, X, XI, IPM_TIGHT)
    B = X.shape[0]
    assert bool(ok.valid.all())
    np.testing.assert_array_equal(s.valid, np.arange(B) != 1)
    assert int(s.n_valid) == B - 1
    assert not bool(jnp.any(s.info.status[1] == int(Status.SOLVED)))   # its LPs failed
    assert float(s.cost[1]) == 0.0 and float(s.grad_wbar[1]) == 0.0
    assert bool(jnp.all(s.grad_x0[1] == 0.0))
    # the other members are unchanged by the infeasible one
    keep = np.arange(B) != 1
    np.testing.assert_array_equal(s.grad_wbar[keep], ok.grad_wbar[keep])
    np.testing.assert_array_equal(s.grad_x0[keep], ok.grad_x0[keep])
    np.testing.assert_allclose(s.mean()[1], ok.grad_wbar[keep].mean(), rtol=1e-12)


def test_bad_input(case):
    prob, term, xi = case
    m = loop_model(prob, term, WBAR)
    with pytest.raises(ValueError, match="'backend'.*jax-ipm"):
        sensitivity(m, WBAR, jnp.zeros(2), xi, "clarabel")
    with pytest.raises(ValueError, match="'xi'"):
        sensitivity(m, WBAR, jnp.zeros(2), xi[0])
    with pytest.raises(ValueError, match="'x0'"):
        sensitivity(m, WBAR, jnp.zeros(3), xi)
    with pytest.raises(ValueError, match="'bound'"):
        loop_model(prob, term, 0.0)
    with pytest.raises(TypeError, match="'model'"):
        sensitivity(prob, WBAR, jnp.zeros(2), xi)
