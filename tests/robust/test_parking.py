"""Section 6.6.5: the parking problem -- DP against brute force, the JAX simulator against
exact expectations, the LMPC iteration against DP, and input checks."""

import itertools

import jax
import numpy as np
import pytest

from jlmpc.robust.parking import (
    ParkingProblem,
    cell_statistics,
    evaluate_policy,
    garage_policy,
    lmpc_policy,
    optimal_policy,
    pooled_q,
    run_lmpc,
    simulate,
    threshold_of,
    threshold_policy,
)


def brute_force_costs(prob, masks):
    """Exact expected cost of each park mask [M, S1] by enumerating every availability
    pattern of spaces 1..n+1 (2^(n+1) of them): independent of the DP recursion."""
    S = prob.n + 1
    pats = np.array(list(itertools.product([False, True], repeat=S)))     # [Pn, S] for s=1..S
    prob_pat = np.prod(np.where(pats, prob.p, 1 - prob.p), axis=1)
    out = []
    for m in masks:
        cost = np.full(len(pats), prob.C)
        done = np.zeros(len(pats), bool)
        for s in range(S, 0, -1):                  # the driver meets s = n+1 first
            take = ~done & pats[:, s - 1] & m[s]
            cost[take] = s
            done |= take
        out.append(float(prob_pat @ cost))
    return np.array(out)


def test_dp_matches_brute_force_over_all_policies():
    prob = ParkingProblem(n=6, p=0.3, C=12.0)
    masks = [np.array((True,) + bits) for bits in itertools.product([False, True], repeat=7)]
    bf = brute_force_costs(prob, masks)
    ev = np.array([evaluate_policy(prob, m).arrive[-1] for m in masks])
    np.testing.assert_allclose(ev, bf, rtol=1e-12)        # policy evaluation, every mask
    park, V = optimal_policy(prob)
    assert V.arrive[-1] == pytest.approx(bf.min(), rel=1e-12)
    best = bf.argmin()
    assert bf[[i for i, m in enumerate(masks) if np.array_equal(m, park)][0]] == \
        pytest.approx(bf[best], rel=1e-12)
    # the optimum is a threshold policy, and the best threshold is the DP's
    thr = [brute_force_costs(prob, [threshold_policy(prob, t)])[0] for t in range(prob.n + 2)]
    assert int(np.argmin(thr)) == threshold_of(park)
    assert np.array_equal(park, threshold_policy(prob, threshold_of(park)))


def test_simulator_mean_matches_exact_expected_cost():
    """Statistical: |mean - E| < 4 standard errors (false alarm ~6e-5 per check)."""
    prob = ParkingProblem(n=49, p=0.1, C=60.0)
    opt, _ = optimal_policy(prob)
    for park in (opt, threshold_policy(prob, 40), garage_policy(prob)):
        ro = simulate(prob, park, jax.random.PRNGKey(3), 20000)
        cost = np.asarray(ro.cost)
        exact = evaluate_policy(prob, park).arrive[-1]
        se = cost.std(ddof=1) / np.sqrt(cost.size)
        assert abs(cost.mean() - exact) <= 4 * max(se, 1e-12), (cost.mean(), exact, se)
        # (6.21): the realised cost-to-go of every visited state is the driver's cost
        ctg = np.asarray(ro.ctg)
        vis = np.asarray(ro.visited)
        assert np.allclose(ctg[vis], np.broadcast_to(cost[:, None], ctg.shape)[vis])
        assert vis[:, -1].all()
    a = simulate(prob, opt, jax.random.PRNGKey(5), 500)
    b = simulate(prob, opt, jax.random.PRNGKey(5), 500)
    assert np.array_equal(np.asarray(a.avail), np.asarray(b.avail))
    assert np.array_equal(np.asarray(a.cost), np.asarray(b.cost))


def test_cell_means_estimate_policy_values():
    prob = ParkingProblem(n=19, p=0.2, C=30.0)
    park = threshold_policy(prob, 12)
    sums, counts = cell_statistics(simulate(prob, park, jax.random.PRNGKey(1), 20000))
    Q, _ = pooled_q(park[None], np.asarray(sums)[None], np.asarray(counts)[None])
    V = evaluate_policy(prob, park)
    Q = np.asarray(Q)
    ok = np.asarray(counts)[:, 0] > 2000
    assert ok.sum() > 10
    np.testing.assert_allclose(Q[ok, 0], V.occupied[ok], atol=0.5)
    np.testing.assert_allclose(Q[1:13, 1], np.arange(1, 13))     # parks: cost s exactly


def test_pooling_and_min_over_policy_classes():
    prob = ParkingProblem(n=3, p=0.5, C=10.0)
    m1, m2 = threshold_policy(prob, 1), threshold_policy(prob, 3)
    sums = np.zeros((2, 5, 2))
    counts = np.ones((2, 5, 2))
    sums[0], sums[1] = 4.0, 2.0
    Q, rep = pooled_q(np.stack([m1, m2]), sums, counts)
    Q, rep = np.asarray(Q), np.asarray(rep)
    # same tail on 1..s (s <= 1 for free, s <= 2 for occupied): pooled mean 3
    assert Q[1, 1] == 3.0 and Q[2, 0] == 3.0 and not rep[1, 1, 1]
    # different tails: minimum over the two classes
    assert Q[2, 1] == 2.0 and Q[4, 0] == 2.0 and rep[1, 4, 0]


def test_lmpc_policy_is_one_step_lookahead():
    prob = ParkingProblem(n=29, p=0.1, C=50.0)
    _, V = optimal_policy(prob)
    Q = np.stack([V.occupied, V.free], axis=1)
    park, go = lmpc_policy(prob, Q)
    opt, _ = optimal_policy(prob)
    assert np.array_equal(park, opt)                    # exact Q* gives the DP policy
    np.testing.assert_allclose(go[1:], V.arrive[:-1])


@pytest.mark.parametrize("union", ["min", "current"])
def test_lmpc_converges_to_dp_policy(union):
    prob = ParkingProblem(n=19, p=0.2, C=30.0)           # DP margins >= 0.43, see docs
    opt, V = optimal_policy(prob)
    recs = run_lmpc(prob, jax.random.PRNGKey(0), R=1000, iterations=8, union=union)
    assert recs[0].threshold == 0 and recs[0].mean_cost == prob.C
    assert np.array_equal(recs[-1].park, opt)
    assert recs[-1].exact_cost == pytest.approx(V.arrive[-1])
    assert all(r.stored_statistics <= r.processed_total for r in recs)
    assert recs[-1].q_points <= 2 * prob.S1


def test_lmpc_resumed_from_a_checkpoint_equals_an_uninterrupted_run():
    """`start=` the state given to `checkpoint` after iteration 1: the later records (their
    policies, estimates and the key's draws) are those of the run that never stopped."""
    prob = ParkingProblem(n=19, p=0.2, C=30.0)
    states = []
    full = run_lmpc(prob, jax.random.PRNGKey(1), R=1000, iterations=4, checkpoint=states.append)
    assert len(states) == 5 and len(states[-1].records) == len(full)
    resumed = run_lmpc(prob, jax.random.PRNGKey(99), R=1000, iterations=4, start=states[1])
    assert resumed[1] is states[1].records[1]              # not run again
    assert len(resumed) == len(full)
    for a, b in zip(full, resumed):
        for x, y in zip(a, b):
            assert np.array_equal(x, y)


@pytest.mark.parametrize("kw, name", [({"p": 0.0}, "'p'"), ({"p": 1.0}, "'p'"),
                                      ({"p": -0.2}, "'p'"), ({"n": -1}, "'n'"),
                                      ({"n": 2.5}, "'n'"), ({"C": 0.0}, "'C'"),
                                      ({"C": float("inf")}, "'C'")])
def test_bad_problem_raises(kw, name):
    with pytest.raises(ValueError, match=name):
        ParkingProblem(**kw)


def test_bad_arguments_raise():
    prob = ParkingProblem(n=4, p=0.5, C=10.0)
    with pytest.raises(ValueError, match="'R'"):
        simulate(prob, garage_policy(prob), jax.random.PRNGKey(0), 0)
    with pytest.raises(ValueError, match="'park'"):
        simulate(prob, np.ones(3, bool), jax.random.PRNGKey(0), 10)
    with pytest.raises(ValueError, match="'union'"):
        run_lmpc(prob, jax.random.PRNGKey(0), 10, 1, union="max")
    with pytest.raises(ValueError, match="'threshold'"):
        threshold_policy(prob, 9)
