"""The SQP's speed paths (issue 19): the DAQP backend against IPOPT, the block-diagonal
Hessian modification, batch padding (`num_problems`) and the elastic limit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jlmpc.nlp import Guess, NLPStatus, SQPSettings, make_bounds, solve_ocp, solve_ocp_batch
from jlmpc.nlp import functions as fn
from jlmpc.nlp.dubins import quadratic_dubins_ocp
from jlmpc.nlp.subproblem import _convexify, _convexify_blocks, stage_blocks

casadi = pytest.importorskip("casadi")
from tests.nlp.test_sqp import (  # noqa: E402
    U_LB,
    U_UB,
    N,
    _instance,
    _terminal_point_ocp,
    check_matches_ipopt,
)

DAQP = SQPSettings(backend="daqp")


@pytest.mark.parametrize("seed", range(3))
def test_daqp_backend_matches_ipopt(seed):
    """The same tolerances as the Clarabel test (tests/nlp/test_sqp.py)."""
    check_matches_ipopt(seed, DAQP)


@pytest.mark.parametrize("limit", [None, 4])
def test_daqp_feasibility_verdicts_and_elastic_limit(limit):
    """Reachable / unreachable terminal points as IPOPT classifies them (the test of
    test_sqp.py), with DAQP, with and without the elastic limit."""
    ocp, obs = _terminal_point_ocp()
    x0 = np.array([10.0, 10.0, 2.0])
    gx = np.array([x0 + k * np.array([2.0, 0.0, 0.0]) for k in range(N + 1)])
    gu = np.zeros((N, 2))
    s = SQPSettings(backend="daqp", elastic_limit=limit)
    for point, expected in ((np.array([22.0, 10.0, 2.0]), True),
                            (np.array([60.0, 10.0, 0.0]), False)):
        b = make_bounds(ocp, u_lb=U_LB, u_ub=U_UB,
                        x_lb=np.vstack([np.full((N, 3), -np.inf), point]),
                        x_ub=np.vstack([np.full((N, 3), np.inf), point]))
        r = solve_ocp(ocp, x0, None, b, Guess(gx, gu, np.zeros(0)), settings=s)
        assert (r.status == NLPStatus.CONVERGED) == expected
        if expected:
            np.testing.assert_allclose(r.x[-1], point, atol=1e-9)
        else:
            assert r.status == NLPStatus.INFEASIBLE and r.violation > 1.0
            if limit is not None:
                assert r.iterations <= limit + 1


@pytest.mark.slow  # ~14 s (CI budget): by default the SQP that uses the block form is checked
# against IPOPT (test_sqp.py)
def test_block_convexification_equals_the_full_one():
    """The Lagrangian Hessian of an FTOCP is block diagonal in (x_k, u_k), (x_N, w); the
    per-block eigenvalue modification gives the full one's matrix."""
    ocp = quadratic_dubins_ocp(N)
    rng = np.random.default_rng(0)
    _, p, _, _ = _instance(rng)
    p = {k: jnp.asarray(v) for k, v in p.items()}
    z = jnp.asarray(rng.uniform(-3, 3, ocp.num_variables))
    x0 = jnp.asarray(rng.uniform(-1, 1, 3))
    ye = jnp.asarray(rng.standard_normal(3 * (N + 1)))
    yi = jnp.asarray(rng.uniform(0, 2, N))
    H = jax.hessian(lambda v: fn.objective(ocp, v, p) + ye @ fn.equalities(ocp, v, x0, p)
                    + yi @ fn.inequalities(ocp, v, p))(z)
    stage, last = stage_blocks(ocp)
    mask = np.zeros(H.shape, bool)
    for idx in (*stage, last):
        mask[np.ix_(idx, idx)] = True
    assert float(jnp.max(jnp.abs(jnp.where(mask, 0.0, H)))) == 0.0
    for reg in (1e-6, 1e-1):
        a, b = _convexify(H, reg), _convexify_blocks(H, reg, (stage, last))
        np.testing.assert_allclose(b, a, atol=1e-12 * float(jnp.max(jnp.abs(a))))


def test_padding_slots_are_not_solved():
    rng = np.random.default_rng(3)
    ocp = quadratic_dubins_ocp(N)
    inst = [_instance(rng) for _ in range(2)]
    inst = inst + [inst[-1], inst[-1]]
    b = make_bounds(ocp, u_lb=U_LB, u_ub=U_UB)
    params = {k: jnp.asarray(np.stack([i[1][k] for i in inst])) for k in inst[0][1]}
    x0 = np.stack([i[0] for i in inst])
    full = solve_ocp_batch(ocp, x0, params, b)
    pad = solve_ocp_batch(ocp, x0, params, b, num_problems=2)
    assert list(pad.status[2:]) == [NLPStatus.NOT_RUN] * 2 and list(pad.iterations[2:]) == [0, 0]
    np.testing.assert_array_equal(pad.status[:2], full.status[:2])
    np.testing.assert_array_equal(pad.x[:2], full.x[:2])
    with pytest.raises(ValueError, match="argument 'num_problems' must be an int in 1..4"):
        solve_ocp_batch(ocp, x0, params, b, num_problems=5)


def test_bad_settings_name_the_argument():
    with pytest.raises(ValueError, match="argument 'elastic_limit' must be None or an int"):
        SQPSettings(elastic_limit=0)
