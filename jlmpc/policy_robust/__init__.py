"""Chapter 7: robust LMPC by feedback-policy parametrization (docs/POLICY_ROBUST.md).

problem.py     the problem (7.1)-(7.2), Assumptions 9-11 checked; Section 7.5's example
stdlp.py       a batched interior point for small standard-form LPs (the barycentric LPs)
vertex_set.py  the robust convex safe set in vertex form (7.13)-(7.14), U^j (7.19), pruning
qfunction.py   the robust Q-function (7.15)-(7.17) and the safe policy (7.21), batched
lmpc.py        the LMPC (7.23) per N_t, Algorithm 1 as one batched call, exploration
tube.py        a tube robust MPC for iteration 0 (Section 7.5.1)
iteration.py   the closed loop of (7.24) and the update of CS^j, Q^j
"""
