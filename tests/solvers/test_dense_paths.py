"""The host fast paths for small dense data: `dense_csc` (Clarabel's conversion) against
SciPy's, and the whole-matrix PSD test of a small dense P against its eigenvalues."""

import numpy as np
import pytest
import scipy.sparse as sp

from jlmpc.solvers import _validate as val
from jlmpc.solvers._solver.clarabel import dense_csc


@pytest.mark.parametrize("shape", [(40, 40), (60, 25), (0, 5), (3, 0), (1, 1)])
def test_dense_csc_equals_scipy(shape):
    rng = np.random.default_rng(sum(shape))
    M = rng.normal(size=shape)
    M[rng.random(shape) < 0.7] = 0.0
    C, R = dense_csc(M), sp.csc_matrix(M)
    assert C.shape == R.shape and C.has_sorted_indices
    np.testing.assert_array_equal(C.indptr, R.indptr)
    np.testing.assert_array_equal(C.indices, R.indices)
    np.testing.assert_array_equal(C.data, R.data)


def test_small_dense_psd_test_agrees_with_eigenvalues():
    rng = np.random.default_rng(0)
    tol = val.tolerance(np.float64)
    for n in (1, 5, 30, 64):
        for shift in (-1e-3, 0.0, 1e-3):
            X = rng.normal(size=(n, max(1, n // 2)))
            P = X @ X.T
            P = P + shift * np.abs(P).max() * np.eye(n)
            lam = np.linalg.eigvalsh(P).min()
            want = lam >= -tol * np.abs(P).max() * 0.5   # clear of the boundary
            if abs(lam) < 10 * tol * np.abs(P).max():
                continue
            assert (val.p_error(P) is None) == want, (n, shift, lam)
    assert val.p_error(np.zeros((10, 10))) is None           # an LP
