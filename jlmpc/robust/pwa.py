"""The 1-norm distance |x|_P = min_{d in P} |x - d|_1 of Section 6.1 as exact max-affine
pieces (`jlmpc.terminals.MaxAffine`), for Chapter 6's LPs: by LP duality
|x|_P = max_{|y|_inf <= 1} y'x - h_P(y), a concave piecewise-linear maximisation whose optimum
lies at a vertex of a cell {|y|_inf <= 1} ∩ N_P(v) (N_P(v) the normal cone of P at its vertex
v), where h_P(y) = y'v; so the pieces are (y, h_P(y)) over those cell vertices. The lower
envelope of Q~ and the facet-form terminal live in `jlmpc.terminals` (shared with Ch. 4).
"""

from __future__ import annotations

import numpy as np

from jlmpc.polytopes import vertices
from jlmpc.sets import Box, Polytope, polytope
from jlmpc.terminals import MaxAffine


def distance_1norm_pieces(P: Box | Polytope) -> MaxAffine:
    """|x|_P = min_{d in P} |x - d|_1 (Section 6.1) as exact max-affine pieces (see module
    docstring). P bounded and full-dimensional; host-side (qhull)."""
    V = vertices(P)
    n = V.shape[1]
    Y = []
    eye = np.eye(n)
    for i, v in enumerate(V):
        others = np.delete(V, i, axis=0)
        # cell: |y|_inf <= 1 and y'v >= y'v' for every other vertex v'
        H = np.vstack([eye, -eye, others - v])
        h = np.concatenate([np.ones(2 * n), np.zeros(len(others))])
        Y.append(vertices(polytope(H, h)))
    Y = np.vstack(Y)
    hP = np.max(Y @ V.T, axis=1)                 # support function at every y
    return MaxAffine.unique(Y, hP)
