"""The parking problem of Section 6.6.5 (Bertsekas 2018, "Biased Aggregation, Rollout, and
Enhanced Policy Improvement for Reinforcement Learning", LIDS report 3273, Section 3).

Spaces s = n+1, n, ..., 1 and the garage s = 0. The driver starts at s = n+1; at each space it
learns whether the space is free (probability p, independently) and, if it is, may park there
(cost s) or drive on to s-1; at s = 0 it must park in the garage (cost C). Goal: the minimum
EXPECTED cost.

Index convention: arrays over spaces have length S1 = n+2 and index s (entry 0 is the garage).
A policy is a park mask `park [S1] bool`: park at a free space s iff park[s] (park[0] is forced
True). Availability b is 0 (occupied) or 1 (free); the garage is always free.

Contents
- `ParkingProblem`: the data (n, p, C), checked.
- Exact dynamic programming: `evaluate_policy` (expected cost of any mask) and
  `optimal_policy` (Bellman recursion; the optimal policy is a threshold policy).
- `simulate`: R drivers under a mask, one `lax.scan` over the spaces `vmap`ped over drivers,
  availability drawn from a `jax.random` key; realised costs-to-go (6.21).
- The sample-based Q-function of Section 6.5 adapted to the discrete states (see
  `pooled_q`) and the LMPC iteration (`lmpc_policy`, `run_lmpc`).

Discrete analogue of (6.18)-(6.24), as implemented here
- (6.18): at time t every driver that has not parked is at space s = n+1-t, so the
  approximated reachable set R~_t is the set of visited cells {(s, 0), (s, 1)}.
- (6.22) with the EMPIRICAL MEAN instead of an upper bound (thesis text of 6.6.5): the
  least-squares hyperplane a_t x + b_t over the stored states of R~_t, which take only the
  two values (s, 0) and (s, 1), interpolates exactly the mean realised cost-to-go of each of
  the two cells. So L~ (6.23) at a visited cell is the cell's empirical mean; +inf elsewhere.
- Convexification in (6.24): conv over the segment {s} x [0, 1] is harmless (L~ is affine
  there), but conv across spaces s is NOT applied: states are lattice points, a convex
  combination of two spaces is no state, and the lower convex envelope of a non-convex
  cost-to-go (e.g. the garage policy's successors, or any threshold policy above the optimal
  one: increasing then flat in s) would under-estimate it and change the policy.
- Union over iterations in (6.24) = pointwise minimum over iterations. For an expected cost,
  the minimum of several noisy means of the SAME quantity is biased low (about
  -sigma * sqrt(2 ln K) for K replicates). The realised cost-to-go from a cell (s, b)
  depends only on the policy on the spaces the driver can still use (1..s if free, 1..s-1
  if occupied); iterations whose masks agree there sample the same distribution, so their
  samples are POOLED into one mean, and the minimum is taken over the classes of distinct
  policy tails only. This keeps the union's "best stored policy from here" meaning while the
  estimate stays consistent.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class ParkingProblem:
    """n+1 spaces (s = 1..n+1), garage s = 0 with fee C, each space free w.p. p."""

    n: int = 199
    p: float = 0.05
    C: float = 100.0

    def __post_init__(self):
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 0:
            raise ValueError(f"ParkingProblem: argument 'n' must be an integer >= 0, "
                             f"got {self.n!r}")
        if not (isinstance(self.p, (int, float, np.floating)) and 0.0 < float(self.p) < 1.0):
            raise ValueError(f"ParkingProblem: argument 'p' must be a probability in (0, 1), "
                             f"got {self.p!r}")
        if not (isinstance(self.C, (int, float, np.floating)) and np.isfinite(self.C)
                and float(self.C) > 0.0):
            raise ValueError(f"ParkingProblem: argument 'C' must be a finite fee > 0, "
                             f"got {self.C!r}")

    @property
    def S1(self) -> int:
        """Number of indices s = 0..n+1."""
        return self.n + 2

    def stage_costs(self) -> np.ndarray:
        """h(s, park) [S1]: C at the garage, s at space s (cost of going on is 0)."""
        h = np.arange(self.S1, dtype=float)
        h[0] = self.C
        return h


def _check_mask(prob: ParkingProblem, park) -> np.ndarray:
    park = np.asarray(park)
    if park.shape != (prob.S1,) or park.dtype != bool:
        raise ValueError(f"argument 'park' must be a bool mask of shape ({prob.S1},), "
                         f"got shape {park.shape} and dtype {park.dtype}")
    park = park.copy()
    park[0] = True
    return park


def threshold_policy(prob: ParkingProblem, threshold: int) -> np.ndarray:
    """park [S1]: park at the first free space s <= threshold (threshold 0: garage only)."""
    if not 0 <= int(threshold) <= prob.n + 1:
        raise ValueError(f"argument 'threshold' must be in [0, {prob.n + 1}], got {threshold}")
    s = np.arange(prob.S1)
    return (s <= threshold)


def garage_policy(prob: ParkingProblem) -> np.ndarray:
    """Iteration 0 of Section 6.6.5: never park on the street, pay C at the garage."""
    return threshold_policy(prob, 0)


class Values(NamedTuple):
    """Expected costs of a policy (exact).

    arrive [S1]: E[cost | arriving at s, availability not yet seen] (arrive[0] = C);
    free [S1], occupied [S1]: the value of the cell (s, 1) and (s, 0) (both C at s = 0)."""

    arrive: np.ndarray
    free: np.ndarray
    occupied: np.ndarray


def evaluate_policy(prob: ParkingProblem, park) -> Values:
    """Exact policy evaluation by the backward recursion over spaces (Bellman equation for a
    fixed policy; the expected analogue of the cost-to-go (6.9)):
    V_occ(s) = A(s-1), V_free(s) = s if park[s] else A(s-1), A(s) = p V_free + (1-p) V_occ,
    A(0) = C."""
    park = _check_mask(prob, park)
    p, S1 = prob.p, prob.S1
    A, Vf, Vo = np.empty(S1), np.empty(S1), np.empty(S1)
    A[0] = Vf[0] = Vo[0] = prob.C
    for s in range(1, S1):
        Vo[s] = A[s - 1]
        Vf[s] = float(s) if park[s] else A[s - 1]
        A[s] = p * Vf[s] + (1 - p) * Vo[s]
    return Values(A, Vf, Vo)


def optimal_policy(prob: ParkingProblem) -> tuple[np.ndarray, Values]:
    """Dynamic programming (Bertsekas 2018, Sec. 3): V_free(s) = min(s, A(s-1)); park at a
    free s iff s <= A(s-1) (ties park: the cost is the same). Returns (park [S1], Values)."""
    p, S1 = prob.p, prob.S1
    A, Vf, Vo = np.empty(S1), np.empty(S1), np.empty(S1)
    park = np.zeros(S1, bool)
    park[0] = True
    A[0] = Vf[0] = Vo[0] = prob.C
    for s in range(1, S1):
        park[s] = s <= A[s - 1]
        Vo[s] = A[s - 1]
        Vf[s] = min(float(s), A[s - 1])
        A[s] = p * Vf[s] + (1 - p) * Vo[s]
    return park, Values(A, Vf, Vo)


def threshold_of(park) -> int:
    """The largest s >= 1 with park[s] (0 when the policy only uses the garage)."""
    idx = np.nonzero(np.asarray(park)[1:])[0]
    return int(idx.max() + 1) if idx.size else 0


def decision_margins(prob: ParkingProblem, values: Values) -> np.ndarray:
    """[S1] A(s-1) - s: how much cheaper going on would have to be to flip the optimal
    decision at a free space s (entry 0 is nan). Small |margin| = noise-sensitive decision."""
    m = np.full(prob.S1, np.nan)
    m[1:] = values.arrive[:-1] - np.arange(1, prob.S1)
    return m


# ---------------------------------------------------------------- batched simulation (JAX)

class Rollouts(NamedTuple):
    """R roll-outs of one iteration (6.17), indexed by space s (time t = n+1-s).

    avail [R, S1] bool (avail[:, 0] True), visited [R, S1] bool (the driver reached s),
    h [R, S1] stage costs paid at s, ctg [R, S1] realised cost-to-go (6.21) (+inf where not
    visited), cost [R] total cost."""

    avail: jax.Array
    visited: jax.Array
    h: jax.Array
    ctg: jax.Array
    cost: jax.Array


def _driver(park, h_park, avail):
    """One driver: scan over s = n+1, ..., 0. park [S1], h_park [S1], avail [S1] ->
    (visited [S1], h [S1])."""

    def step(parked, xs):
        a, pk, c = xs
        visit = ~parked
        do = visit & a & pk
        return parked | do, (visit, jnp.where(do, c, 0.0))

    xs = (avail[::-1], park[::-1], h_park[::-1])
    _, (visited, h) = jax.lax.scan(step, jnp.asarray(False), xs)
    return visited[::-1], h[::-1]


def simulate(prob: ParkingProblem, park, key, R: int) -> Rollouts:
    """R drivers under `park` [S1]; availability ~ Bernoulli(p) from `key` (same key, same
    roll-outs). One `lax.scan` over spaces, `vmap` over drivers, jit-compiled."""
    if isinstance(R, bool) or not isinstance(R, (int, np.integer)) or R < 1:
        raise ValueError(f"argument 'R' must be a positive integer, got {R!r}")
    park = jnp.asarray(_check_mask(prob, park))
    h_park = jnp.asarray(prob.stage_costs())
    return _rollouts(key, park, h_park, jnp.asarray(prob.p, h_park.dtype), int(R))


@partial(jax.jit, static_argnums=4)
def _rollouts(key, park, h_park, p, R):
    """key, park [S1], h_park [S1], p, R (static) -> Rollouts."""
    avail = jax.random.bernoulli(key, p, (R, park.shape[0]))
    avail = avail.at[:, 0].set(True)
    visited, h = jax.vmap(_driver, in_axes=(None, None, 0))(park, h_park, avail)
    ctg = jnp.where(visited, jnp.cumsum(h, axis=1), jnp.inf)   # (6.21): sum over s' <= s
    return Rollouts(avail, visited, h, ctg, h.sum(axis=1))


def cell_statistics(ro: Rollouts):
    """Sufficient statistics of (6.22) with the empirical mean: per cell (s, b),
    sums [S1, 2] of realised costs-to-go and counts [S1, 2] of visits (b = 0 occupied,
    b = 1 free)."""
    b = ro.avail.astype(jnp.int32)
    visited = ro.visited[..., None].astype(ro.h.dtype)
    onehot = jax.nn.one_hot(b, 2, dtype=ro.h.dtype) * visited               # [R, S1, 2]
    ctg = jnp.where(ro.visited, ro.ctg, 0.0)
    return (onehot * ctg[..., None]).sum(0), onehot.sum(0)


# ---------------------------------------------------------------- sample-based Q (6.22)-(6.24)

def tail_equal(masks):
    """masks [P, S1] -> (eq_free, eq_occ) [P, P, S1] bool: policies k, k' agree on every
    space a driver in cell (s, free) (spaces 1..s) resp. (s, occupied) (1..s-1) can still
    use, i.e. their realised costs-to-go from that cell have the same distribution."""
    m = jnp.asarray(masks).at[:, 0].set(True)
    same = m[:, None, :] == m[None, :, :]                     # [P, P, S1]
    eq_free = jnp.cumprod(same, axis=-1).astype(bool)
    eq_occ = jnp.concatenate([jnp.ones_like(eq_free[..., :1]), eq_free[..., :-1]], axis=-1)
    return eq_free, eq_occ


def pooled_q(masks, sums, counts, current: int | None = None):
    """Q~ [S1, 2] (b = 0 occupied, 1 free) from the stored statistics of P distinct policies:
    masks [P, S1], sums/counts [P, S1, 2].

    Discrete (6.22)-(6.24): for each cell, the mean realised cost-to-go pooled over all
    policies with the same tail (`tail_equal`), then the minimum over the tail classes
    (the union over iterations of (6.24)); +inf at cells never visited ((6.23) outside S~).
    With `current` = k (union="current" of `run_lmpc`), a cell takes the pooled mean of
    policy k's own class where that class has data (on-policy evaluation: approximate policy
    iteration) and the minimum over classes only elsewhere.
    Returns (Q [S1, 2], representatives [P, S1, 2] bool: the first policy of each class with
    data, i.e. the statistics a merged representation must store)."""
    eq_free, eq_occ = tail_equal(masks)
    eq = jnp.stack([eq_occ, eq_free], axis=-1).astype(sums.dtype)   # [P, P, S1, 2]
    psum = jnp.einsum("kjsb,jsb->ksb", eq, sums)
    pcnt = jnp.einsum("kjsb,jsb->ksb", eq, counts)
    mean = jnp.where(pcnt > 0, psum / jnp.where(pcnt > 0, pcnt, 1.0), jnp.inf)
    Q = mean.min(axis=0)
    if current is not None:
        Q = jnp.where(jnp.isfinite(mean[current]), mean[current], Q)
    P = eq.shape[0]
    earlier = jnp.tril(jnp.ones((P, P), bool), k=-1)                  # j < k
    has = counts > 0
    dup = jnp.einsum("kjsb,jsb->ksb", eq * earlier[:, :, None, None].astype(eq.dtype),
                     has.astype(eq.dtype)) > 0
    return Q, has & ~dup


def q_points(Q) -> int:
    """Number of stored values that define Q~ (one per visited cell)."""
    return int(np.isfinite(np.asarray(Q)).sum())


def lmpc_policy(prob: ParkingProblem, Q) -> tuple[np.ndarray, np.ndarray]:
    """The LMPC (6.12)/(6.14) with horizon 1 and the EXPECTATION over the successor's
    availability (the model p is known, as W is in Chapter 6): at a free space s,
    park  -> h = s, successor terminal (Q = 0);
    go on -> h = 0, successor (s-1, b'), b' ~ Bernoulli(p): p Q~(s-1, 1) + (1-p) Q~(s-1, 0)
    (at s-1 = 0 the garage, Q~(0, 1)). Park iff s <= go-on value (ties park, as the DP);
    a successor outside the safe set (+inf) means park. Q [S1, 2] ->
    (park [S1], go_on [S1] (entry 0 nan))."""
    Q = np.asarray(Q, dtype=float)
    go = np.full(prob.S1, np.nan)
    nxt_free, nxt_occ = Q[:-1, 1], Q[:-1, 0]
    with np.errstate(invalid="ignore"):
        go[1:] = prob.p * nxt_free + (1 - prob.p) * nxt_occ
    go[1] = Q[0, 1]
    park = np.ones(prob.S1, bool)
    park[1:] = np.arange(1, prob.S1) <= go[1:]
    return park, go


def lmpc_value_at_start(prob: ParkingProblem, Q) -> float:
    """LMPC estimate of the expected cost at the start s = n+1: p Q~(n+1,1)+(1-p) Q~(n+1,0)."""
    Q = np.asarray(Q)
    return float(prob.p * Q[-1, 1] + (1 - prob.p) * Q[-1, 0])


class IterationRecord(NamedTuple):
    iteration: int
    park: np.ndarray              # [S1] policy used in this iteration
    threshold: int
    mean_cost: float              # realised mean cost of the R drivers
    std_cost: float
    exact_cost: float             # exact expected cost of `park` (DP policy evaluation)
    processed: int                # visited states of this iteration (data points processed)
    processed_total: int          # cumulative
    stored_statistics: int        # (cell, tail class) statistics of the representation
    q_points: int                 # values defining Q~ after this iteration
    Q: np.ndarray                 # [S1, 2] Q~^j after this iteration
    q_start: float                # LMPC estimate of the expected cost at s = n+1


UNIONS = ("min", "current")


class LMPCState(NamedTuple):
    """`run_lmpc`'s loop after an iteration: its records, the statistics (one row per
    distinct policy: masks [P, S1], sums and counts [P, S1, 2]), the next policy and key."""

    records: list
    masks: list
    sums: list
    counts: list
    park: np.ndarray
    key: object


def run_lmpc(prob: ParkingProblem, key, R: int = 1000, iterations: int = 20,
             union: str = "min", start: LMPCState | None = None, checkpoint=None):
    """Section 6.5 iterated on the parking problem. Iteration 0: `garage_policy`, R drivers;
    iteration j >= 1: the policy of `lmpc_policy` on Q~^{j-1}; after each iteration the
    realised costs-to-go (6.21) of all visited states are added to the statistics of the
    iteration's policy (a policy seen before accumulates into the same row) and Q~^j is
    rebuilt by `pooled_q`: union="min" is (6.24)'s union over iterations (minimum over the
    tail classes), union="current" evaluates the policy just run (see `pooled_q`).
    Returns a list of IterationRecord (iterations + 1 entries). checkpoint(state): the
    `LMPCState` after each iteration; `start=` it continues from there (its key), with the
    records of a run that never stopped."""
    if union not in UNIONS:
        raise ValueError(f"argument 'union' must be one of {UNIONS}, got {union!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) \
            or iterations < 0:
        raise ValueError(f"argument 'iterations' must be an integer >= 0, got {iterations!r}")
    if start is None:
        masks, sums, counts, records = [], [], [], []
        park = garage_policy(prob)
    else:
        records, masks = list(start.records), list(start.masks)
        sums, counts, park, key = list(start.sums), list(start.counts), start.park, start.key
    total = records[-1].processed_total if records else 0
    for j in range(len(records), iterations + 1):
        key, sub = jax.random.split(key)
        ro = simulate(prob, park, sub, R)
        s_j, c_j = (np.asarray(a) for a in cell_statistics(ro))
        row = next((k for k, m in enumerate(masks) if np.array_equal(m, park)), None)
        if row is None:
            masks.append(park.copy())
            sums.append(s_j)
            counts.append(c_j)
            row = len(masks) - 1
        else:
            sums[row] = sums[row] + s_j
            counts[row] = counts[row] + c_j
        Q, rep = pooled_q(np.stack(masks), np.stack(sums), np.stack(counts),
                          row if union == "current" else None)
        Q = np.asarray(Q)
        processed = int(np.asarray(ro.visited).sum())
        total += processed
        cost = np.asarray(ro.cost)
        records.append(IterationRecord(
            iteration=j, park=park.copy(), threshold=threshold_of(park),
            mean_cost=float(cost.mean()), std_cost=float(cost.std(ddof=1)),
            exact_cost=float(evaluate_policy(prob, park).arrive[-1]),
            processed=processed, processed_total=total,
            stored_statistics=int(np.asarray(rep).sum()), q_points=q_points(Q), Q=Q,
            q_start=lmpc_value_at_start(prob, Q)))
        park, _ = lmpc_policy(prob, Q)
        if checkpoint is not None:
            checkpoint(LMPCState(list(records), list(masks), list(sums), list(counts), park,
                                 key))
    return records


def converged_iteration(records) -> int:
    """Smallest j such that the policies of iterations j..last are all the same."""
    last = records[-1].park
    j = len(records) - 1
    while j > 0 and np.array_equal(records[j - 1].park, last):
        j -= 1
    return records[j].iteration
