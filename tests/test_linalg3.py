"""The compiled 3x3 solve against the LAPACK solve it stands in for, bit for bit."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from hawkeye.linalg3 import solve3_inplace


@numba.njit(cache=True)
def _solve3_batch(A, b):
    """(N, 3) solutions of A (N, 3, 3) x = b (N, 3) by solve3_inplace and by np.linalg.solve."""
    mine, lapack = np.empty_like(b), np.empty_like(b)
    a, x = np.empty((3, 3)), np.empty(3)
    for n in range(A.shape[0]):
        a[:] = A[n]
        x[:] = b[n]
        solve3_inplace(a, x)
        mine[n] = x
        lapack[n] = np.linalg.solve(A[n], b[n])
    return mine, lapack


@pytest.mark.parametrize("kind", ["general", "spd"])
def test_solve3_is_lapack_to_the_bit(kind):
    rng = np.random.default_rng(7)
    A = rng.normal(size=(20000, 3, 3)) * np.exp(rng.uniform(-5.0, 10.0, (20000, 1, 1)))
    if kind == "spd":  # the refinement's damped normal equations, the gate's S = P + R
        A = A @ np.swapaxes(A, 1, 2) + 1e-9 * np.eye(3)
    b = rng.normal(size=(20000, 3))
    mine, lapack = _solve3_batch(A, b)
    assert np.array_equal(mine, lapack)
    assert np.array_equal(mine, np.linalg.solve(A, b[..., None])[..., 0])  # numpy's too


def test_solve3_raises_on_a_singular_matrix():
    with pytest.raises(np.linalg.LinAlgError):
        solve3_inplace(np.zeros((3, 3)), np.ones(3))
