"""The host closed-loop driver (`rollouts.host_rollout`): the same closed loop as the jitted
`rollouts.rollout`, the three stop reasons, the policy state threaded through, per-step info
in preallocated buffers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rollouts import host_rollout, rollout

A = np.array([[1.0, 1.0], [0.0, 1.0]])
B = np.array([[0.0], [1.0]])
K = np.array([[-0.4, -1.2]])


def test_equals_the_jitted_rollout():
    goal = lambda x: float(x @ x) <= 1e-6  # noqa: E731
    r = host_rollout(lambda x, u, t: A @ x + B @ u,
                     lambda s, x, t: (np.clip(K @ x, -1, 1), s, None), np.array([3.0, -1.0]),
                     60, goal)
    assert r.stop == "goal" and r.reached and 0 < r.length < 60
    j = jax.jit(lambda x0: rollout(lambda x, u: jnp.asarray(A) @ x + jnp.asarray(B) @ u,
                                   lambda x: (jnp.clip(jnp.asarray(K) @ x, -1, 1), ()), x0,
                                   60, lambda x: x @ x <= 1e-6))(jnp.array([3.0, -1.0]))
    x, u = r.trajectory()
    L = r.length
    np.testing.assert_allclose(x, np.asarray(j.x)[:L + 1], atol=1e-12)
    np.testing.assert_allclose(u, np.asarray(j.u)[:L], atol=1e-12)
    assert bool(j.done[L]) and not bool(j.done[L - 1])
    assert np.all(np.isnan(r.x[L + 1:])) and r.x.shape == (61, 2)   # preallocated buffers


def test_stop_reasons_state_and_info():
    def policy(count, x, t):
        if t == 5:
            return None, count, {"t": t, "ok": False}      # no input at step 5
        return np.array([0.0]), count + 1, {"t": t, "ok": True}

    r = host_rollout(lambda x, u, t: x + 1.0, policy, np.zeros(2), 20, state=0)
    assert r.stop == "policy" and r.length == 5 and r.state == 5
    assert r.last_info == {"t": 5, "ok": False}
    np.testing.assert_array_equal(r.infos()["t"], np.arange(5))
    np.testing.assert_array_equal(r.trajectory()[0][:, 0], np.arange(6))
    r = host_rollout(lambda x, u, t: x, lambda s, x, t: (np.zeros(1), s, ("step", t)),
                     np.zeros(1), 3)
    assert r.stop == "max_steps" and r.length == 3 and not r.reached
    assert list(r.infos()[0]) == ["step"] * 3                  # strings kept as objects
    r = host_rollout(lambda x, u, t: x, lambda s, x, t: (np.zeros(1), s, None), np.zeros(1),
                     3, goal=lambda x: True)
    assert r.stop == "goal" and r.length == 0
    with pytest.raises(ValueError, match="'max_steps'"):
        host_rollout(lambda x, u, t: x, lambda s, x, t: (x, s, None), np.zeros(1), -1)
