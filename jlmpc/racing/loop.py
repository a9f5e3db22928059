"""The racing loop (Section 9.4): path-following laps first, then LMPC laps, every lap stored.

The plant runs in unwrapped arc length (s grows past L, 2L, ...); lap j starts at the first
state with s >= j L. Stored iteration i is the closed loop from lap i's start on, in lap i's
coordinates (s - i L), continued into lap i + 1 as far as it has been driven (Section 9.4:
"each iteration collects the data of two consecutive laps"), with the signed cost-to-go
T^i - t (steps to the finish line, negative after it). During lap j the LMPC uses iterations
j - I .. j - 1 (Table 9.1: l = j - 2, I = 2) for the safe set and Q-function, and all
transitions from lap j - I's start up to now for the regression (9.13) ("iterations l to j").

Failures are statuses: a QP that is not solved falls back to the previous plan shifted by
one step (reported); after `max_fallbacks` consecutive fallbacks, or when a lap leaves the
track, the loop stops, keeps everything computed and says why. A lap that left the track is
never used by the controller (the loop ends with it).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from jlmpc.racing.config import RacingConfig
from jlmpc.racing.databased import DataBasedConfig, DataBasedRacer
from jlmpc.racing.lmpc import RacingLMPC, StepData
from jlmpc.solvers import Status, usable
from rollouts.envs import track as trk
from rollouts.envs.path_follower import PathFollowerParams


class RaceResult(NamedTuple):
    """states [T, 6] (unwrapped s), inputs [T-1, 2]; lap_starts [laps+1] state indices;
    lap_times [laps] (interpolated finish-line crossings) [s]; lap_kind [laps] ('path' or
    'lmpc'); lap_violations [laps] (states with |e_y| > half width); steps: per LMPC step
    dicts (lap, status, times, slacks, iterations); points_used [laps] stored states in the
    iterations that defined each LMPC lap's safe set (Figure 9.5; a data-based lap: its M K
    samples); messages; completed; data_steps: per data-based step dicts (lap, step, status of
    (10.11), lmpc: the LMPC's step was taken instead, rejected: why (None, "status",
    "residual", "spread": `DataBasedRacer.rejection`), value, residual, spread, times)."""

    states: np.ndarray
    inputs: np.ndarray
    lap_starts: list
    lap_times: list
    lap_kind: list
    lap_violations: list
    steps: list
    points_used: list
    messages: list
    completed: bool
    data_steps: list = []


class RaceState(NamedTuple):
    """The race after a completed lap (`race`'s `checkpoint`; `start=` continues from it):
    the closed loop so far, states [T, 6] and inputs [T-1, 2]; the lap records (as in
    `RaceResult`); the path follower's random generator (`bit_generator.state`); the LMPC's
    candidate trajectory plan [N+1, 6] and inputs plan_u [N, 2] (in the next lap's
    coordinates), the last input u_prev [2] (None before the first LMPC lap) and the count of
    consecutive QP fallbacks; the data-based steps so far. Every LMPC lap starts from a reset
    controller, so this is all that a lap depends on."""

    states: np.ndarray
    inputs: np.ndarray
    lap_starts: list
    lap_kind: list
    lap_violations: list
    steps: list
    points_used: list
    messages: list
    rng: dict
    plan: np.ndarray | None
    plan_u: np.ndarray | None
    u_prev: np.ndarray | None
    fallbacks: int
    data_steps: list = []


def crossing_times(s, length, n_laps, dt):
    """Times [s] at which s (T,) first reaches k L, k = 1..n_laps (linear interpolation)."""
    out = []
    for k in range(1, n_laps + 1):
        idx = np.nonzero(s >= k * length)[0]
        if idx.size == 0 or idx[0] == 0:
            out.append(np.nan if idx.size == 0 else 0.0)
            continue
        j = idx[0]
        frac = (k * length - s[j - 1]) / max(s[j] - s[j - 1], 1e-12)
        out.append((j - 1 + frac) * dt)
    return np.asarray(out)


class _History:
    """Growing closed-loop record (numpy, preallocated)."""

    def __init__(self, x0, capacity, u=None):
        """From x0 [6], or from states x0 [T, 6] and inputs u [T-1, 2] (a resumed race)."""
        x0 = np.asarray(x0, float).reshape(-1, 6)
        capacity = max(capacity, 2 * len(x0))
        self.x = np.zeros((capacity, 6))
        self.u = np.zeros((capacity, 2))
        self.x[: len(x0)] = x0
        if u is not None:
            self.u[: len(u)] = u
        self.n = len(x0)

    def append(self, u, x_next):
        if self.n >= self.x.shape[0]:
            self.x = np.concatenate([self.x, np.zeros_like(self.x)])
            self.u = np.concatenate([self.u, np.zeros_like(self.u)])
        self.u[self.n - 1] = u
        self.x[self.n] = x_next
        self.n += 1


def _iteration(hist, lap_starts, i, length, t_cap):
    """Stored iteration i in its lap coordinates: (states [t_cap, 6], ctg [t_cap], len)."""
    a = lap_starts[i]
    b = min(a + t_cap, hist.n)
    st = np.zeros((t_cap, 6))
    st[: b - a] = hist.x[a:b]
    st[: b - a, 4] -= i * length
    T_i = lap_starts[i + 1] - a
    ctg = (T_i - np.arange(t_cap)).astype(float)
    return st, ctg, b - a


def race(plant: Callable, track: trk.Track, config: RacingConfig = RacingConfig(), *,
         n_path_laps: int = 2, n_lmpc_laps: int = 30, x0=None, backend: str = "osqp",
         path_params: PathFollowerParams = PathFollowerParams(), dither=(0.05, 0.1),
         seed: int = 0, t_cap: int = 256, w_cap: int = 640, max_fallbacks: int | None = None,
         max_lap_steps: int = 600, controller: RacingLMPC | None = None,
         n_data_laps: int = 0, data_config: DataBasedConfig = DataBasedConfig(),
         progress: Callable | None = None, start: RaceState | None = None,
         checkpoint: Callable | None = None) -> RaceResult:
    """Runs `n_path_laps` path-following laps, then `n_lmpc_laps` LMPC laps, then
    `n_data_laps` laps of the local data-based policy (10.11)-(10.12) on the latest
    `data_config.laps` laps (`jlmpc.racing.databased`; where it has no input, the LMPC's step).

    plant: (x [6], u [2]) -> x_next [6], s unwrapped (e.g. a jitted bicycle or MJX step bound
    to the track); dither: std of the (delta, a) excitation added to the path follower (the
    public code's PID adds noise for identification), clipped at 2 std; t_cap: states stored
    per iteration (lap + continuation); w_cap: transitions in the regression window;
    controller: an existing RacingLMPC to reuse (its compiled build); progress(lap, time,
    kind, violations) after each lap. checkpoint(state): a `RaceState` after each lap the
    race goes on from; `start=` it continues the race from there (same arguments), with the
    result of a race that never stopped.
    """
    if not isinstance(n_path_laps, int) or n_path_laps < config.num_iterations:
        raise ValueError(f"race: argument 'n_path_laps' must be an int >= num_iterations "
                         f"({config.num_iterations}), got {n_path_laps!r}")
    if not isinstance(n_lmpc_laps, int) or n_lmpc_laps < 0:
        raise ValueError(f"race: argument 'n_lmpc_laps' must be an int >= 0, got {n_lmpc_laps!r}")
    if not isinstance(n_data_laps, int) or n_data_laps < 0:
        raise ValueError(f"race: argument 'n_data_laps' must be an int >= 0, got {n_data_laps!r}")
    if n_data_laps and n_path_laps + n_lmpc_laps < data_config.laps:
        raise ValueError(f"race: the data-based laps use the latest {data_config.laps} laps "
                         f"(data_config.laps), but only {n_path_laps + n_lmpc_laps} come before")
    if n_data_laps and n_lmpc_laps < 1:
        raise ValueError("race: the data-based laps need at least one LMPC lap before them "
                         "(argument 'n_lmpc_laps'; the LMPC is their fallback)")
    N = config.horizon
    max_fallbacks = N - 1 if max_fallbacks is None else max_fallbacks
    L = float(track.length)
    hw = float(track.half_width)
    dt = config.dt
    x0 = np.zeros(6) if x0 is None else np.asarray(x0, float)
    rng = np.random.default_rng(seed)
    if start is None:
        hist = _History(x0, 4096)
        lap_starts = [0]
        messages, steps, points_used, lap_kind, violations = [], [], [], [], []
        data_steps = []
        plan = plan_u = u_prev = None
        fallbacks = 0
    else:
        if len(start.lap_kind) > n_path_laps + n_lmpc_laps + n_data_laps or \
                (start.plan is None) != (len(start.lap_kind) <= n_path_laps):
            raise ValueError(f"race: argument 'start' ({len(start.lap_kind)} laps) is not a "
                             f"state of a race with {n_path_laps} + {n_lmpc_laps} laps")
        hist = _History(start.states, 4096, start.inputs)
        lap_starts, lap_kind = list(start.lap_starts), list(start.lap_kind)
        messages, steps, points_used = list(start.messages), list(start.steps), \
            list(start.points_used)
        violations = list(start.lap_violations)
        rng.bit_generator.state = start.rng
        plan, plan_u, u_prev = start.plan, start.plan_u, start.u_prev
        fallbacks = int(start.fallbacks)
        data_steps = list(start.data_steps)

    import jax

    from rollouts.envs.path_follower import path_follower
    pf = jax.jit(path_follower)
    dstd = np.asarray(dither, float)

    def lap_done(j):
        return hist.x[hist.n - 1, 4] >= (j + 1) * L

    def stop():
        """Ends the race early (the reason is the last message); returns what was stored."""
        return _result(hist, lap_starts, L, dt, lap_kind, violations, steps, points_used,
                       messages, False, data_steps)

    def close_lap(j, kind):
        lap_starts.append(hist.n - 1)
        a, b = lap_starts[j], lap_starts[j + 1]
        viol = int(np.sum(np.abs(hist.x[a:b + 1, 5]) > hw))
        violations.append(viol)
        lap_kind.append(kind)
        if progress is not None:
            progress(j, (b - a) * dt, kind, viol)
        return viol

    def save():
        if checkpoint is not None:
            checkpoint(RaceState(hist.x[: hist.n].copy(), hist.u[: hist.n - 1].copy(),
                                 list(lap_starts), list(lap_kind), list(violations), list(steps),
                                 list(points_used), list(messages), rng.bit_generator.state,
                                 None if plan is None else plan.copy(),
                                 None if plan_u is None else plan_u.copy(),
                                 None if u_prev is None else u_prev.copy(), fallbacks,
                                 list(data_steps)))

    completed = True
    # --- path following laps (iteration 0 .. n_path_laps-1) -------------------------------
    for j in range(len(lap_kind), n_path_laps):
        k = 0
        while not lap_done(j):
            x = hist.x[hist.n - 1]
            u = np.asarray(pf(path_params, track, x))
            u = u + np.clip(rng.normal(0.0, 1.0, 2), -2, 2) * dstd
            u = np.clip(u, [-config.steer_max, config.accel_min],
                        [config.steer_max, config.accel_max])
            hist.append(u, np.asarray(plant(x, u)))
            k += 1
            if k > max_lap_steps:
                messages.append(f"path-following lap {j} did not finish in {max_lap_steps} steps")
                return stop()
        if close_lap(j, "path"):
            messages.append(f"path-following lap {j} left the track; stopping")
            return stop()
        if lap_starts[j + 1] - lap_starts[j] + N + 2 > t_cap:
            raise ValueError(f"race: argument 't_cap' ({t_cap}) is too small for a "
                             f"{lap_starts[j + 1] - lap_starts[j]}-step path-following lap")
        save()

    # --- LMPC laps --------------------------------------------------------------------------
    ctrl = controller or RacingLMPC(config, track, backend=backend)
    ctrl.reset_warm_start()              # every LMPC lap starts from a reset controller
    I = config.num_iterations
    j0 = n_path_laps
    if plan is None:
        st, _, ln = _iteration(hist, lap_starts, j0 - 1, L, t_cap)
        plan = st[: N + 1].copy()        # candidate trajectory x_bar_{t..t+N} (9.10): z_0 = x_N
        plan_u = hist.u[lap_starts[j0 - 1]: lap_starts[j0 - 1] + N].copy()
        u_prev = hist.u[hist.n - 2].copy()
    def lmpc_step(j, k, x):
        """One LMPC step at state x (unwrapped) in lap j: the input to apply, or None when
        the race must stop (too many consecutive QP failures; the reason is a message)."""
        nonlocal plan, plan_u, fallbacks
        t_start = time.perf_counter()
        x_loc = x.copy()
        x_loc[4] -= j * L
        its = [_iteration(hist, lap_starts, i, L, t_cap) for i in range(j - I, j)]
        a = lap_starts[j - I]
        b = hist.n - 1                            # transitions a..b-1
        a = max(a, b - w_cap)
        W = b - a
        sx = np.zeros((w_cap, 6))
        su = np.zeros((w_cap, 2))
        sxn = np.zeros((w_cap, 6))
        sx[:W], su[:W], sxn[:W] = hist.x[a:b], hist.u[a:b], hist.x[a + 1:b + 1]
        mask = np.arange(w_cap) < W
        x_lin = plan[:N].copy()
        x_lin[0] = x_loc
        d = StepData(x=x_loc, x_lin=x_lin, z=plan[N], u_prev=u_prev,
                     ss_states=np.stack([i[0] for i in its]),
                     ss_ctg=np.stack([i[1] for i in its]),
                     ss_len=np.asarray([i[2] for i in its], np.int32),
                     sid_x=sx, sid_u=su, sid_xn=sxn, sid_mask=mask,
                     u_lin=None if getattr(ctrl, "model", None) is None else plan_u.copy())
        t_prep = time.perf_counter() - t_start
        sol, _ = ctrl.solve(d)
        ok = bool(usable(sol.status))
        if ok:
            fallbacks = 0
            u = np.clip(sol.U[0], [-config.steer_max, config.accel_min],
                        [config.steer_max, config.accel_max])
            plan = np.concatenate([sol.X[1:], sol.z_next[None]])
            plan_u = np.concatenate([sol.U[1:], sol.U[-1:]])
        else:
            fallbacks += 1
            messages.append(f"lap {j}, step {k}: QP status {Status(sol.status).name}; "
                            f"fell back to the shifted previous plan")
            u = plan_u[0].copy()
            plan = np.concatenate([plan[1:], plan[-1:]])
            plan_u = np.concatenate([plan_u[1:], plan_u[-1:]])
        steps.append(dict(lap=j, step=k, status=int(sol.status), fallback=not ok,
                          time_prep=t_prep, time_build=sol.time_build,
                          time_solve=sol.time_solve, iterations=sol.iterations,
                          lane_slack=float(np.nanmax(sol.sigma_lane)) if ok else np.nan,
                          terminal_slack=float(np.nanmax(np.abs(sol.sigma_term)))
                          if ok else np.nan,
                          pred_next=sol.X[1].copy() if ok else np.full(6, np.nan),
                          ay_slack=float(np.max(sol.sigma_ay)) if ok and sol.sigma_ay
                          is not None and sol.sigma_ay.size else 0.0,
                          time_total=time.perf_counter() - t_start))
        if fallbacks > max_fallbacks:
            messages.append(f"lap {j}, step {k}: {fallbacks} consecutive QP failures at "
                            f"state {np.round(x, 3).tolist()}; stopping")
            return None
        return u

    def end_lap(j, kind) -> bool:
        """Closes an LMPC or data-based lap: False (a message) if it left the track, else
        the LMPC's plan goes to the next lap's coordinates and the race is saved."""
        if close_lap(j, kind):
            messages.append(f"{'LMPC' if kind == 'lmpc' else 'data-based'} lap {j} left the "
                            f"track ({violations[-1]} states with |e_y| > {hw} m); stopping, "
                            f"the lap is not used")
            return False
        plan[:, 4] -= L
        ctrl.reset_warm_start()
        save()
        return True

    for j in range(len(lap_kind), j0 + n_lmpc_laps):
        used = [lap_starts[i + 1] - lap_starts[i] for i in range(j - I, j)]
        points_used.append(int(sum(used)))
        k = 0
        while not lap_done(j):
            x = hist.x[hist.n - 1].copy()
            u = lmpc_step(j, k, x)
            if u is None:
                return stop()
            u_prev = u
            hist.append(u, np.asarray(plant(x, u)))
            k += 1
            if k > max_lap_steps:
                messages.append(f"LMPC lap {j} did not finish in {max_lap_steps} steps")
                return stop()
        if not end_lap(j, "lmpc"):
            return stop()

    # --- data-based laps (Section 10.4.2): the local data-based policy (10.11)-(10.12) ------
    racer = DataBasedRacer(data_config) if n_data_laps else None
    if n_data_laps and data_config.lmpc_backend is not None:
        # the LMPC's steps of the data-based laps by their own solver (`lmpc_step` and
        # `end_lap` use `ctrl`): e.g. an interior point, whose step does not depend on a warm
        # start that each hand-over from data-based steps would reset
        ctrl = RacingLMPC(ctrl.config, ctrl.track, backend=data_config.lmpc_backend,
                          model=ctrl.model)      # the same controller but for its QP solver
    lmpc_last = len(lap_kind) < j0 + n_lmpc_laps or lap_kind[-1] == "lmpc"   # plan is current
    for j in range(len(lap_kind), j0 + n_lmpc_laps + n_data_laps):
        racer.start_lap(hist.x[: hist.n], hist.u[: hist.n - 1], lap_starts, j, L, t_cap,
                        lap_kind)
        points_used.append(data_config.laps * data_config.points)
        last_data = None                    # (multipliers, selection) of the last data step
        k = 0
        while not lap_done(j):
            t_start = time.perf_counter()
            x = hist.x[hist.n - 1].copy()
            x_loc = x.copy()
            x_loc[4] -= j * L
            s, t_sel, t_lp = racer.step(x_loc)
            spread = racer.spread(s) if usable(s.status) else np.full(2, np.nan)
            why = racer.rejection(x_loc, s, spread)
            ok = why is None
            if ok:
                u = np.clip(s.u, [-config.steer_max, config.accel_min],
                            [config.steer_max, config.accel_max])
                last_data = (s.lam, racer.selected)   # for the plan at the hand-over
            else:                           # no data-based input: the LMPC's step
                if not lmpc_last:           # after data-based steps: a candidate from data
                    if data_config.lmpc_plan == "data" and last_data is not None:
                        plan, plan_u = racer.plan(last_data[0], N, last_data[1])
                    else:
                        plan, plan_u = _plan_from_lap(hist, lap_starts, j - 1, L, x_loc, N)
                    ctrl.reset_warm_start()
                last_data = None
                u = lmpc_step(j, k, x)
                if u is None:
                    return stop()
            lmpc_last = not ok
            data_steps.append(dict(lap=j, step=k, status=int(s.status), lmpc=not ok,
                                   value=float(s.value), residual=float(s.residual),
                                   rejected=why, spread=spread.tolist(),
                                   time_select=t_sel, time_solve=t_lp,
                                   time_total=time.perf_counter() - t_start))
            u_prev = u
            hist.append(u, np.asarray(plant(x, u)))
            k += 1
            if k > max_lap_steps:
                messages.append(f"data-based lap {j} did not finish in {max_lap_steps} steps")
                return stop()
        if not end_lap(j, "data"):
            return stop()
    return _result(hist, lap_starts, L, dt, lap_kind, violations, steps, points_used,
                   messages, completed, data_steps)


def _plan_from_lap(hist, lap_starts, i, L, x_loc, N):
    """A candidate plan for the LMPC in lap i + 1 from stored lap i: its N + 1 states from the
    one nearest in s to x_loc (lap coordinates) and their inputs (the LMPC's initial
    candidate, as at the first LMPC lap)."""
    a, b = lap_starts[i], lap_starts[i + 1]
    k = a + int(np.argmin(np.abs(hist.x[a:b, 4] - i * L - x_loc[4])))
    idx = np.minimum(np.arange(k, k + N + 1), hist.n - 2)
    plan = hist.x[idx].copy()
    plan[:, 4] -= i * L
    return plan, hist.u[idx[:N]].copy()


def _result(hist, lap_starts, L, dt, lap_kind, violations, steps, points_used, messages,
            completed, data_steps=()):
    xs = hist.x[: hist.n].copy()
    n_laps = len(lap_starts) - 1
    times = crossing_times(xs[:, 4], L, n_laps, dt)
    lap_times = np.diff(np.concatenate([[0.0], times])).tolist()
    return RaceResult(xs, hist.u[: hist.n - 1].copy(), list(lap_starts), lap_times, lap_kind,
                      violations, steps, points_used, messages, completed, list(data_steps))
