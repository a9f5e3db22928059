"""The local data-based policy (10.11)-(10.12) on racing data (a short race of the racing LMPC
on the bicycle plant): the racer's window selection = `local_data_host`, and its step (DAQP on
the dual, driven directly) = a direct Clarabel solve of the primal LP (10.11) on the same
samples: the same value, and an input that an optimal lambda of Clarabel's LP attains."""

import numpy as np
import pytest

from jlmpc.databased import HostDataPolicy, local_data_host
from jlmpc.qfunctions import barycentric_lp
from jlmpc.solvers import Status, solve_qp, usable

LAPS = 3            # stored laps M of the policy (the thesis' 8: too long a race for a unit test)


@pytest.fixture(scope="module")
def race():
    import jax
    import jax.numpy as jnp

    from jlmpc.racing import RacingConfig, race
    from rollouts.envs import bicycle as bic
    from rollouts.envs import track as trk

    track = trk.get_track("oval")
    bp = bic.BicycleParams()
    f = jax.jit(lambda x, u: bic.step(bp, track, x, u))
    res = race(lambda x, u: np.asarray(f(jnp.asarray(x), jnp.asarray(u))), track,
               RacingConfig(lateral_accel_max=0.9 * 0.8 * 9.81), n_lmpc_laps=LAPS + 1)
    j = len(res.lap_starts) - 2
    L = float(track.length)
    states = res.states[res.lap_starts[j]:res.lap_starts[j + 1]].copy()   # the last LMPC lap
    states[:, 4] -= j * L                                                # in its coordinates
    return res, j, L, states


def _racer(race, **kw):
    from jlmpc.racing import DataBasedConfig, DataBasedRacer

    res, j, length, _ = race
    r = DataBasedRacer(DataBasedConfig(laps=LAPS, **kw))
    r.start_lap(res.states, res.inputs, res.lap_starts, j, length, 256)
    return r


@pytest.mark.parametrize("weight", [None, (0, 0, 0, 0, 1.0, 0), (1.0, 0, 0, 0, 0.5, 2.0)],
                         ids=["default", "s-only", "vx-s-ey"])
def test_window_selection_equals_local_data_host(race, weight):
    r = _racer(race) if weight is None else _racer(race, weight=weight)
    assert r._s is not None                               # the window path is the one tested
    X = race[3]
    X = np.concatenate([X, X + np.random.default_rng(0).normal(scale=0.3, size=X.shape)])
    K = r.config.points
    for x in X:
        a = r.select(x)
        b = local_data_host(x, *r._stack, K, r.config.weight)
        assert a.mask.all() and b.mask.all()
        for i in range(LAPS):                             # the same samples of each lap
            ka = np.lexsort(a.x[i * K:(i + 1) * K].T)
            kb = np.lexsort(b.x[i * K:(i + 1) * K].T)
            for u, v in zip(a, b):
                np.testing.assert_array_equal(np.asarray(u)[i * K:(i + 1) * K][ka],
                                              np.asarray(v)[i * K:(i + 1) * K][kb])


def _clarabel_10_11(data, x):
    P, q, A, l, u = (np.asarray(v) for v in barycentric_lp(data.x, data.cost, data.mask, x))
    return P, q, A, l, u, solve_qp(P, q, A, l, u, backend="clarabel")


def test_step_equals_clarabel_on_the_primal_lp(race):
    """Usable steps: Q value = Clarabel's optimum of (10.11) (DAQP's absolute tolerance 1e-6
    on the dual's rows, relative to the cost scale), and the applied input is one that an
    optimal lambda attains (Clarabel's LP with |sum lam u_k - u| <= 1e-6 added keeps the
    optimum: DAQP's lambda meets the equality rows to ~1e-8, not exactly);
    steps outside the hull: infeasible for both."""
    r = _racer(race)
    used = outside = 0
    stored = r._stack[0][-1, 30:120:9]          # states of the latest stored lap: in the data
    for x in np.concatenate([race[3], stored]):
        step, _, _ = r.step(x)
        data = r._last[0]
        P, q, A, l, u, ref = _clarabel_10_11(data, x)
        if not usable(step.status):
            assert int(step.status) == Status.PRIMAL_INFEASIBLE
            assert int(ref.status) == Status.PRIMAL_INFEASIBLE and np.isnan(step.u).all()
            outside += 1
            continue
        used += 1
        assert usable(ref.status)
        assert abs(float(step.value) - float(ref.obj)) <= 1e-5 * max(1.0, abs(float(ref.obj)))
        Uk = np.asarray(data.u).T                          # [m, K]
        A2 = np.vstack([A, Uk])
        l2, u2 = np.concatenate([l, step.u - 1e-6]), np.concatenate([u, step.u + 1e-6])
        same = solve_qp(P, q, A2, l2, u2, backend="clarabel")
        assert usable(same.status)
        assert abs(float(same.obj) - float(ref.obj)) <= 1e-5 * max(1.0, abs(float(ref.obj)))
    assert used > 0 and outside > 0                       # both branches were exercised


def test_direct_daqp_path_equals_the_solver_layer(race):
    """HostDataPolicy's direct DAQP model against the same policy through the generic solver
    layer with Clarabel, on the racing selections: statuses and values (exact and relaxed)."""
    r = _racer(race)
    for penalty in (None, np.full(6, 100.0)):
        K = LAPS * r.config.points
        first = r.select(race[3][0])
        fast = HostDataPolicy(first, penalty=penalty)
        ref = HostDataPolicy(first, backend="clarabel", penalty=penalty)
        assert fast._model is not None and ref._model is None
        for x in race[3][::3]:
            data = r.select(x)
            fast.set_data(data)
            ref.set_data(data)
            a, b = fast(x), ref(x)
            assert int(a.status) == int(b.status)
            if usable(a.status):
                assert abs(float(a.value) - float(b.value)) <= 1e-5 * max(1.0, abs(b.value))
                assert a.lam.shape == (K,) and float(a.residual) == pytest.approx(
                    np.abs(x - a.lam @ data.x).max())
        bad = fast(np.full(6, np.nan))
        assert int(bad.status) == Status.INVALID_INPUT and np.isnan(bad.u).all()


def test_plan_is_the_multipliers_on_the_stored_successors(race):
    """`DataBasedRacer.plan`: the last step's multipliers on the selected states' successors.
    With a unit multiplier it is that stored state's own next N + 1 states and N inputs in its
    lap; for a usable step it is a convex combination whose first state is that of the
    stored successors (and its value at the current state is the step's input's state)."""
    r = _racer(race)
    N = 12
    x = race[3][40]
    r.select(x)
    flat, mask = r._selected
    states, inputs, _, length = r._stack
    T = states.shape[1]
    for k in (0, len(flat) - 1):
        lam = np.zeros(len(flat))
        lam[k] = 1.0
        xp, up = r.plan(lam, N)
        lap, t = divmod(int(flat[k]), T)
        idx = np.minimum(np.arange(t + 1, t + N + 2), length[lap] - 1)
        np.testing.assert_array_equal(xp, states[lap, idx])
        np.testing.assert_array_equal(up, inputs[lap, idx[:N]])
    stored = r._stack[0][-1, 30:120:9]
    seen = 0
    for x in stored:
        step, _, _ = r.step(x)
        if not usable(step.status):
            continue
        seen += 1
        xp, up = r.plan(step.lam, N)
        data = r._last[0]
        flat, _ = r._selected
        assert xp.shape == (N + 1, 6) and up.shape == (N, 2)
        np.testing.assert_allclose(step.lam @ data.x, x, atol=1e-6)      # the hull's point
        succ = states.reshape(-1, 6)[np.minimum(flat + 1, flat - flat % T + length[flat // T]
                                                - 1)]
        w = np.asarray(step.lam) / np.sum(step.lam)            # plan normalises sum lam = 1
        np.testing.assert_allclose(xp[0], w @ succ, rtol=1e-12, atol=1e-12)
    assert seen > 0


def test_config_rejects_unknown_plan_and_backend():
    from jlmpc.racing import DataBasedConfig

    with pytest.raises(ValueError, match="lmpc_plan"):
        DataBasedConfig(lmpc_plan="shifted")
    with pytest.raises(ValueError, match="lmpc_backend"):
        DataBasedConfig(lmpc_backend="gurobi")
    assert DataBasedConfig(lmpc_backend="clarabel").lmpc_backend == "clarabel"


def test_rejection_reasons_and_the_spread_check(race):
    """`DataBasedRacer.rejection`: at stored states (in the hull) a usable step is accepted
    without a spread bound; its `spread` is sum_k lam_k |u_k - sum_j lam_j u_j| computed here
    from the multipliers; a bound below it rejects the step as "spread", one at or above it
    accepts it; a state far off the data is "status" (exact LP) or "residual" (relaxed LP)."""
    import dataclasses

    r = _racer(race)
    seen = 0
    for x in r._stack[0][-1, 30:120:9]:
        step, _, _ = r.step(x)
        if not usable(step.status):
            continue
        assert r.rejection(x, step) is None and r.inside(x, step)
        data = r._last[0]
        lam = np.asarray(step.lam)
        u = lam @ data.u
        sp = np.array([sum(lam[k] * abs(data.u[k, i] - u[i]) for k in range(len(lam)))
                       for i in range(2)])
        np.testing.assert_allclose(r.spread(step), sp, rtol=1e-12, atol=1e-15)
        if sp[0] > 0:
            seen += 1
            for bound, expected in (((0.5 * sp[0], np.inf), "spread"),
                                    ((sp[0], np.inf), None), ((np.inf, 0.5 * sp[1]),
                                                              "spread" if sp[1] > 0 else None)):
                r.config = dataclasses.replace(r.config, max_spread=bound)
                assert r.rejection(x, step) == expected, bound
            r.config = dataclasses.replace(r.config, max_spread=None)
    assert seen > 0
    far = r._stack[0][-1, 60] + np.array([0, 0, 0, 0, 0, 5.0])      # 5 m off the centre line
    step, _, _ = r.step(far)
    assert r.rejection(far, step) == "status"
    relaxed = _racer(race, penalty=(100.0,) * 6, max_residual=0.05)
    step, _, _ = relaxed.step(far)
    assert usable(step.status) and relaxed.rejection(far, step) == "residual"


def test_config_checks_max_spread():
    from jlmpc.racing import DataBasedConfig

    for bad in ((0.01,), (0.01, -1.0), (np.nan, 1.0)):
        with pytest.raises(ValueError, match="max_spread"):
            DataBasedConfig(max_spread=bad)
    assert DataBasedConfig(max_spread=(0.005, np.inf)).max_spread == (0.005, np.inf)


def test_stored_lmpc_stacks_the_last_lmpc_laps_only(race):
    """DataBasedConfig(stored="lmpc"), the default: Section 10.4.2's SS from the last M LMPC
    laps, skipping data laps among the latest; "latest" takes the M laps before j."""
    from jlmpc.racing import DataBasedConfig, DataBasedRacer
    from jlmpc.racing.databased import stored_lap

    res, last, length, _ = race
    j = last + 1                                           # the lap about to start
    kind = list(res.lap_kind)
    assert len(kind) == j and kind[j - LAPS - 1:] == ["lmpc"] * (LAPS + 1)
    kind[j - 1] = "data"                                   # pretend lap j - 1 was a data lap

    def stacked(i_laps):
        laps = [stored_lap(res.states, res.inputs, res.lap_starts, i, length, 256, 20)
                for i in i_laps]
        return np.stack([lap[0] for lap in laps])

    latest = DataBasedRacer(DataBasedConfig(laps=LAPS, stored="latest"))
    latest.start_lap(res.states, res.inputs, res.lap_starts, j, length, 256, kind)
    np.testing.assert_array_equal(latest._stack[0], stacked(range(j - LAPS, j)))
    lmpc = DataBasedRacer(DataBasedConfig(laps=LAPS))                  # the default
    assert lmpc.config.stored == "lmpc"
    lmpc.start_lap(res.states, res.inputs, res.lap_starts, j, length, 256, kind)
    np.testing.assert_array_equal(lmpc._stack[0], stacked(range(j - LAPS - 1, j - 1)))
    lmpc.start_lap(res.states, res.inputs, res.lap_starts, j, length, 256)   # no kinds given
    np.testing.assert_array_equal(lmpc._stack[0], stacked(range(j - LAPS, j)))
    with pytest.raises(ValueError, match="lap_kind"):
        lmpc.start_lap(res.states, res.inputs, res.lap_starts, j, length, 256, kind[:2])
    kind_path = ["path"] * (j - 2) + ["lmpc", "data"]          # a short race: path laps count
    lmpc.start_lap(res.states, res.inputs, res.lap_starts, j, length, 256, kind_path)
    np.testing.assert_array_equal(lmpc._stack[0], stacked(range(j - LAPS - 1, j - 1)))
    few = ["data"] * len(kind)
    with pytest.raises(ValueError, match="fewer than 3 stored laps before it that are not data"):
        lmpc.start_lap(res.states, res.inputs, res.lap_starts, j, length, 256, few)
    with pytest.raises(ValueError, match="'stored' must be 'latest' or 'lmpc'"):
        DataBasedConfig(stored="all")
