"""Gradients of the robust closed loops (jlmpc/robust/sensitivity.py) against central finite
differences on the same samples, the valid mask on an infeasible member, the LP's affine
dependence on the bound, and the bad-input errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.examples import robust_double_integrator
from jlmpc.robust.sensitivity import (
    closed_loop_costs,
    finite_differences,
    loop_model,
    sensitivity,
)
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
    xi = box_uniform(jax.random.PRNGKey(3), [-1.0, -1.0], [1.0, 1.0], (3, 4))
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


def test_gradient_matches_central_differences(case):
    prob, term, xi = case
    m = loop_model(prob, term, WBAR, regularisation=1e-3)
    x0 = jnp.array([-1.0, 0.0])
    s = sensitivity(m, WBAR, x0, xi, IPM_TIGHT)
    fd = finite_differences(m, WBAR, x0, xi, 1e-5, 1e-5, IPM_TIGHT)
    check(s)   # the jaxtyping annotations (tests/test_annotations.py)
    check(fd)
    assert int(s.n_valid) == xi.shape[0] and bool(fd.valid.all())
    assert float(jnp.abs(s.grad_wbar).max()) > 1e-3 and float(jnp.abs(s.grad_x0).max()) > 1e-3
    smooth_w = np.asarray(~fd.changed_wbar)
    smooth_x = np.asarray(~fd.changed_x0)
    assert smooth_w.any() and smooth_x.any()       # something is checked
    gw, fw = np.asarray(s.grad_wbar), np.asarray(fd.fd_wbar)
    gx, fx = np.asarray(s.grad_x0), np.asarray(fd.fd_x0)
    np.testing.assert_allclose(gw[smooth_w], fw[smooth_w], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(gx[smooth_x], fx[smooth_x], rtol=1e-5, atol=1e-7)
    # the forward costs equal the costs returned with the gradient
    J, _ = closed_loop_costs(m, WBAR, x0, xi, IPM_TIGHT)
    np.testing.assert_allclose(J, s.cost, rtol=1e-12, atol=0)


def test_valid_mask_on_an_infeasible_member(case):
    prob, term, xi = case
    m = loop_model(prob, term, WBAR, regularisation=1e-3)
    x0 = jnp.array([[-1.0, 0.0], [-9.0, 0.0], [-0.9, 0.1]])   # member 1: outside the domain
    s = sensitivity(m, WBAR, x0, xi, IPM_TIGHT)
    np.testing.assert_array_equal(s.valid, [True, False, True])
    assert int(s.n_valid) == 2
    assert not bool(jnp.any(s.info.status[1] == int(Status.SOLVED)))   # its LPs failed
    assert float(s.cost[1]) == 0.0 and float(s.grad_wbar[1]) == 0.0
    assert bool(jnp.all(s.grad_x0[1] == 0.0))
    # the valid members are unchanged by the infeasible one (same batch, member 1 feasible)
    ok = sensitivity(m, WBAR, x0.at[1].set(x0[0]), xi, IPM_TIGHT)
    assert int(ok.n_valid) == 3
    keep = jnp.array([0, 2])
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
