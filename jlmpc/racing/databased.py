"""The local data-based policy (10.11)-(10.12) on the racing data (Section 10.4.2).

From lap j on, the input is the convex combination of stored inputs whose stored states
combine to the current state x (in lap j's curvilinear coordinates), with the least
time-to-finish: the LP (10.11) over the K = `points` nearest stored states (in the norm D) of
each of M = `laps` stored laps (80 multipliers with the thesis' M = 8, K = 10): by default
the last M laps of the racing LMPC (Section 9.4), as the thesis builds SS ("the last 8
trajectories performed by the LMPC"); `stored="latest"` takes the M laps before the current
one, data laps included (docs/DATABASED.md compares). Each is stored in its own lap's coordinates,
with the signed cost-to-go T^i - t (steps to the finish line) of Chapter 9; each is extended
backwards by the last `history` states of the lap before it (s < 0 in its coordinates, cost
T^i - t > T^i), so that a state just past the finish line still lies between stored states.
An x outside the convex hull of the selected states has no data-based input (status
PRIMAL_INFEASIBLE): the racing loop then takes the LMPC's step (counted).
"""

from __future__ import annotations

import time
from bisect import bisect_left
from dataclasses import dataclass

import numpy as np

from jlmpc.databased import DataStep, HostDataPolicy, PolicyData, local_indices_host
from jlmpc.solvers import usable


@dataclass(frozen=True)
class DataBasedConfig:
    """laps M, points K per lap (Section 10.4.2: 8 and 10), weight: the diagonal of D (the
    thesis does not give it; default: nearest in s, as the Chapter 9 safe set, Table 9.1;
    docs/DATABASED.md compares nearest in (s, e_y)),
    history: states of the previous lap prepended to each stored lap; backend: the host LP
    solver (DAQP on the dual LP, `jlmpc.databased`); penalty: None for the thesis' LP
    (10.11), or 6 weights of its exact-penalty relaxation (`jlmpc.databased.envelope_lp`),
    which moves a state just outside the hull of the selected states to its nearest point
    (each step's `residual` says how far); max_residual: a step whose residual is larger (one
    number: the largest coordinate; 6 numbers: per coordinate) counts as outside the safe set,
    and the racing loop takes the LMPC's step instead. lmpc_plan: the candidate plan (9.10)
    of an LMPC step that follows data-based steps: "lap" the N + 1 stored states of the last
    lap from the one nearest in s, "data" the data's own prediction (`DataBasedRacer.plan`:
    the last step's multipliers applied to the selected states' successors). lmpc_backend:
    the QP solver of the LMPC's steps in the data-based laps: None (default) the race's
    controller (OSQP, warm-started, eps 1e-3), or a `RacingLMPC` backend, e.g. "clarabel"
    (interior point, no warm start): its step depends on the state and the stored data alone,
    not on the solver's history, which every hand-over from data-based steps resets.
    max_spread: None, or 2 bounds (steering [rad], acceleration [m/s^2]; inf: none) on the
    multipliers' spread of the combined inputs, sum_k lam_k |u_k - u| (`DataBasedRacer.spread`):
    a step that combines inputs farther apart counts as outside the safe set (the LMPC's
    step). Not in the thesis: on a nonlinear plant the combined input reaches the combined
    successor sum lam x_{k+1} only up to a second-order term in that spread (docs/DATABASED.md,
    "The spread check"). stored: which M laps the policy stores: "lmpc" (default) the last M
    laps driven by the racing LMPC, as Section 10.4.2 builds SS ("the last 8 trajectories
    performed by the LMPC"); "latest" the M laps before the current one, data laps included
    from the second data lap on (the default until 2026-12-18; docs/DATABASED.md compares)."""

    laps: int = 8
    points: int = 10
    weight: tuple = (0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    history: int = 20
    backend: str = "daqp"
    penalty: tuple | None = None
    max_residual: float | tuple = 1e-6
    lmpc_plan: str = "lap"
    lmpc_backend: str | None = None
    max_spread: tuple | None = None
    stored: str = "lmpc"

    def __post_init__(self):
        if self.stored not in ("latest", "lmpc"):
            raise ValueError(f"DataBasedConfig: argument 'stored' must be 'latest' or 'lmpc', "
                             f"got {self.stored!r}")
        if self.max_spread is not None:
            ms = np.asarray(self.max_spread, float)
            if ms.shape != (2,) or not np.all(ms >= 0):
                raise ValueError(f"DataBasedConfig: argument 'max_spread' must be None or 2 "
                                 f"numbers >= 0 (steering, acceleration), got "
                                 f"{self.max_spread!r}")
        if self.lmpc_backend not in (None, "osqp", "clarabel", "jax"):
            raise ValueError(f"DataBasedConfig: argument 'lmpc_backend' must be None, 'osqp', "
                             f"'clarabel' or 'jax', got {self.lmpc_backend!r}")
        if self.lmpc_plan not in ("lap", "data"):
            raise ValueError(f"DataBasedConfig: argument 'lmpc_plan' must be 'lap' or 'data', "
                             f"got {self.lmpc_plan!r}")
        for name in ("laps", "points", "history"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < (0 if name == "history" else 1):
                raise ValueError(f"DataBasedConfig: argument {name!r} must be a "
                                 f"{'non-negative' if name == 'history' else 'positive'} int, "
                                 f"got {v!r}")
        mr = np.atleast_1d(np.asarray(self.max_residual, float))
        if mr.shape not in ((1,), (6,)) or not np.all(mr >= 0):
            raise ValueError(f"DataBasedConfig: argument 'max_residual' must be a number >= 0 "
                             f"or 6 of them, got {self.max_residual!r}")
        if self.penalty is not None and (len(self.penalty) != 6
                                         or any(not float(w) > 0 for w in self.penalty)):
            raise ValueError(f"DataBasedConfig: argument 'penalty' must be None or 6 positive "
                             f"numbers, got {self.penalty!r}")
        if len(self.weight) != 6 or any(float(w) < 0 for w in self.weight) \
                or not any(float(w) > 0 for w in self.weight):
            raise ValueError(f"DataBasedConfig: argument 'weight' must be 6 non-negative "
                             f"numbers, not all 0, got {self.weight!r}")


def stored_lap(x, u, lap_starts, i: int, length: float, t_cap: int, history: int):
    """Stored iteration i for the data-based policy: (states [S, 6], inputs [S, 2], cost [S],
    valid count), S = history + t_cap: the last `history` states of lap i - 1, lap i and its
    continuation into lap i + 1 (as far as driven), in lap i's coordinates (s - i L); only
    states whose input is stored (not the very last state of x). x [T, 6] (unwrapped s),
    u [T-1, 2]: the closed loop so far."""
    a = lap_starts[i]
    a0 = max(a - history, 0)
    b = min(a + t_cap, len(u))                  # states with an applied input
    S = history + t_cap
    st, us, ctg = np.zeros((S, 6)), np.zeros((S, 2)), np.zeros(S)
    n = b - a0
    st[:n] = x[a0:b]
    st[:n, 4] -= i * length
    us[:n] = u[a0:b]
    T_i = lap_starts[i + 1] - a
    ctg[:n] = T_i - (np.arange(a0, b) - a)
    return st, us, ctg, n


class DataBasedRacer:
    """The local data-based policy of one lap: `start_lap` stacks the latest M stored laps
    once, `step(x)` selects K^j(x) (10.11), sends the 80 samples to the persistent LP solver
    and returns (DataStep, seconds selecting, seconds solving)."""

    def __init__(self, config: DataBasedConfig = DataBasedConfig()):
        self.config = config
        K = config.laps * config.points
        self._policy = HostDataPolicy(PolicyData(np.zeros((K, 6)), np.zeros((K, 2)),
                                                 np.zeros(K), np.ones(K, bool)),
                                      backend=config.backend, penalty=config.penalty)
        self._stack = None

    def start_lap(self, x, u, lap_starts, j: int, length: float, t_cap: int,
                  lap_kind=None) -> None:
        """Stacks M of the laps before j (x [T, 6] unwrapped, u [T-1, 2]): with
        `config.stored == "lmpc"` the last M whose `lap_kind` is not "data" (the racing
        LMPC's; a race shorter than M LMPC laps adds the path-following laps before them,
        the LMPC's iteration 0 of Chapter 9), with "latest" (or `lap_kind` None: no lap is a
        data lap) laps j - M .. j - 1."""
        M = self.config.laps
        if self.config.stored == "lmpc" and lap_kind is not None:
            if len(lap_kind) < j:
                raise ValueError(f"DataBasedRacer.start_lap: argument 'lap_kind' must name the "
                                 f"{j} laps before lap {j}, got {len(lap_kind)}")
            chosen = [i for i in range(j) if lap_kind[i] != "data"][-M:]
        else:
            chosen = list(range(j - M, j)) if j >= M else []
        if len(chosen) < M:
            which = "" if self.config.stored == "latest" else " that are not data laps"
            raise ValueError(f"DataBasedRacer.start_lap: lap {j} has fewer than {M} stored "
                             f"laps before it{which}")
        laps = [stored_lap(x, u, lap_starts, i, length, t_cap, self.config.history)
                for i in chosen]
        states, inputs, cost = (np.stack([lap[k] for lap in laps]) for k in range(3))
        length_ = np.asarray([lap[3] for lap in laps])
        self._stack = (states, inputs, cost, length_)
        self._finite = bool(np.isfinite(states).all() and np.isfinite(inputs).all()
                            and np.isfinite(cost).all())     # of every selection from them
        # the flat arrays of the selection, made once per lap
        I, T, n = states.shape
        offset_ = T * np.arange(I)[:, None]
        self._flat = (states.reshape(I * T, n), inputs.reshape(I * T, -1), cost.reshape(I * T))
        # With weight on s and s increasing along every stored lap (each at least 2K long),
        # the K nearest states of a lap are found among the 2K around x's place in s, and the
        # window is certified: every state outside it is farther in s alone than the K-th
        # nearest inside it (else the full selection, `local_data_host`).
        w = np.asarray(self.config.weight, float)
        K = self.config.points
        s_lap = np.where(np.arange(T)[None, :] < length_[:, None], states[..., 4], np.inf)
        monotone = all(np.all(np.diff(s_lap[i, : length_[i]]) > 0) for i in range(I))
        self._s = None
        if w[4] > 0 and monotone and length_.min() >= 2 * K:
            # per lap, as Python lists (a step's bisections and bounds are ~20 scalar look-ups,
            # cheaper than NumPy calls on arrays this small): s_t of the valid states, and
            # s_pad[t + 1] = s_t with -inf / +inf beyond both ends
            s_list = [s_lap[i, : length_[i]].tolist() for i in range(I)]
            s_pad = [[-np.inf] + s + [np.inf] for s in s_list]
            self._s = (s_list, s_pad, [int(n) - 2 * K for n in length_],
                       np.arange(2 * K)[None, :] + offset_, np.arange(I)[:, None], w + 1e-9,
                       float(w[4]), np.ones(I * K, bool))

    def select(self, x_loc) -> PolicyData:
        """K^j(x) (10.11) over the stacked laps: the samples of `local_data_host` (tested: the
        same set per lap), found in a certified window of 2K states per lap (`start_lap`)."""
        flat, mask = self._select(x_loc)
        return self._take(flat, mask)

    def _select(self, x_loc):
        """K^j(x) as (flat indices [I * K], mask [I * K])."""
        if self._s is None:
            return local_indices_host(x_loc, self._stack[0], self._stack[3], self.config.points,
                                      self.config.weight)
        s_list, s_pad, last, window, laps, w, w_s, mask = self._s
        K = window.shape[1] // 2
        s = float(x_loc[4])
        start, gap = [], []
        for sl, sp, hi in zip(s_list, s_pad, last):
            a = min(max(bisect_left(sl, s) - K, 0), hi)   # p - K, p = #{t: s_t < s}
            start.append(a)
            gap.append(min(s - sp[a], sp[a + 2 * K + 1] - s))  # to s_{a-1}, s_{a+2K}: outside
        cand = window + np.array(start)[:, None]                   # [I, 2K] flat indices
        diff = self._flat[0][cand] - x_loc
        d = (diff * diff) @ w                                        # [I, 2K]
        pick = np.argpartition(d, K - 1, axis=1)[:, :K]              # [I, K]
        # certified: every state outside the window is farther in s alone than the K-th
        # nearest inside it; else the full selection
        for g, dk in zip(gap, d[laps, pick].max(axis=1).tolist()):
            if not w_s * g * g > dk:
                return local_indices_host(x_loc, self._stack[0], self._stack[3], K,
                                          self.config.weight)
        return cand[laps, pick].ravel(), mask

    def _take(self, flat, mask) -> PolicyData:
        """The samples at flat indices [I * K] of the stacked laps (masked ones zeroed, as
        `local_data_host`); remembered for `plan`."""
        S, U, C = self._flat
        self._selected = (flat, mask)
        if (self._s is not None and mask is self._s[-1]) or mask.all():
            return PolicyData(S[flat], U[flat], C[flat], mask)
        m = mask.astype(float)
        return PolicyData(S[flat] * m[:, None], U[flat] * m[:, None], C[flat] * m, mask)

    @property
    def selected(self):
        """The last selection K^j(x): (flat indices [I * K] into the stacked laps, mask)."""
        return self._selected

    def plan(self, lam, N: int, selected=None):
        """The data's own prediction after a step: sum_k lam_k (x_{k+1}, .., x_{k+N+1}) and
        sum_k lam_k (u_{k+1}, .., u_{k+N}) over the selected stored states' successors in
        their laps (lap coordinates; the last stored state repeats at a lap's end), for the
        step's multipliers lam and its `selected` (default: the last step's). The convex
        combination that gave the input (10.12), one step on: the racing loop's candidate
        plan for an LMPC step after a data-based one. -> (x [N+1, 6], u [N, 2])."""
        states, inputs, _, length = self._stack
        T = states.shape[1]
        flat, mask = self._selected if selected is None else selected
        lap, t = np.divmod(flat, T)
        k = np.minimum(t[:, None] + 1 + np.arange(N + 1)[None, :], length[lap][:, None] - 1)
        w = np.where(mask, np.asarray(lam, float), 0.0)
        w = w / w.sum()
        return (np.einsum("k,kij->ij", w, states[lap[:, None], k]),
                np.einsum("k,kij->ij", w, inputs[lap[:, None], k[:, :N]]))

    def step(self, x_loc) -> tuple[DataStep, float, float]:
        if self._stack is None:
            raise RuntimeError("DataBasedRacer.step: call start_lap first")
        t0 = time.perf_counter()
        data = self.select(x_loc)
        t1 = time.perf_counter()
        self._policy.set_data(data, finite=self._finite)
        s = self._policy(x_loc)
        self._last = (data, s)
        return s, t1 - t0, time.perf_counter() - t1

    def spread(self, step: DataStep):
        """The multipliers' spread of the last step's combined inputs: sum_k lam_k |u_k - u|
        [2] (u = sum_k lam_k u_k, the input (10.10) before clipping)."""
        data = self._last[0]
        lam = np.asarray(step.lam, float)
        return lam @ np.abs(data.u - lam @ data.u)

    def rejection(self, x_loc, step: DataStep, spread=None) -> str | None:
        """Why a step has no data-based input: None (it has one), "status" (the LP has no usable
        solution), "residual" (its state is farther than `max_residual` from the hull of the
        selected states, per coordinate |x - sum lam x_k|) or "spread" (`spread` above
        `max_spread`; pass the step's `spread` if the caller computed it already)."""
        if not usable(step.status):
            return "status"
        data = self._last[0]
        r = np.abs(np.asarray(x_loc) - np.asarray(step.lam) @ data.x)
        if not np.all(r <= np.asarray(self.config.max_residual, float)):
            return "residual"
        if self.config.max_spread is not None:
            spread = self.spread(step) if spread is None else spread
            if not np.all(spread <= np.asarray(self.config.max_spread, float)):
                return "spread"
        return None

    def inside(self, x_loc, step: DataStep) -> bool:
        """Whether a usable step's state counts as inside the safe set: its residual per
        coordinate |x - sum lam x_k| within `max_residual` (and its spread within
        `max_spread`)."""
        return self.rejection(x_loc, step) is None
