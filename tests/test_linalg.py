"""qpik.solvers.linalg: LAPACK called directly gives numpy's answers (and lazy_property caches)."""

from __future__ import annotations

import numpy as np
import pytest
from qpik.solvers import linalg
from qpik.solvers.lazy_property import lazy_property

SHAPES = [(6, 7), (7, 7), (13, 7), (1, 6), (6, 1), (3, 3)]


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("full", [True, False])
def test_svd_factors_the_matrix_like_numpy(rng, shape, full):
    A = rng.normal(size=shape)
    U, s, Vt = linalg.svd(A, full_matrices=full)
    U_np, s_np, Vt_np = np.linalg.svd(A, full_matrices=full)
    assert U.shape == U_np.shape and Vt.shape == Vt_np.shape
    np.testing.assert_allclose(s, s_np, rtol=1e-13, atol=1e-14)
    k = s.size
    np.testing.assert_allclose((U[:, :k] * s) @ Vt[:k], A, atol=1e-13)
    np.testing.assert_allclose(U.T @ U, np.eye(U.shape[1]), atol=1e-13)
    np.testing.assert_allclose(Vt @ Vt.T, np.eye(Vt.shape[0]), atol=1e-13)
    np.testing.assert_allclose(linalg.singular_values(A), s_np, rtol=1e-13, atol=1e-14)


def test_svd_of_a_rank_deficient_matrix_has_zero_singular_values(rng):
    B = rng.normal(size=(6, 3))
    A = B @ rng.normal(size=(3, 7))  # rank 3
    _, s, Vt = linalg.svd(A)
    assert np.count_nonzero(s > 1e-12 * s[0]) == 3
    np.testing.assert_allclose(A @ Vt[3:].T, 0.0, atol=1e-12)  # the null space, complete


def test_empty_matrices_go_to_numpy():
    U, s, Vt = linalg.svd(np.zeros((0, 4)))
    assert U.shape == (0, 0) and s.shape == (0,) and Vt.shape == (4, 4)
    assert linalg.singular_values(np.zeros((0, 4))).shape == (0,)


def test_solve_positive_definite_solves_and_falls_back_on_indefinite(rng):
    M = rng.normal(size=(9, 7))
    A = M.T @ M + 1e-3 * np.eye(7)
    b = rng.normal(size=7)
    np.testing.assert_allclose(linalg.solve_positive_definite(A, b), np.linalg.solve(A, b))
    indefinite = np.array([[1.0, 2.0], [2.0, 1.0]])  # regular, not positive definite
    np.testing.assert_allclose(
        linalg.solve_positive_definite(indefinite, np.ones(2)), [1 / 3, 1 / 3]
    )
    with pytest.raises(np.linalg.LinAlgError):
        linalg.solve_positive_definite(np.zeros((2, 2)), np.ones(2))


class _Counted:
    calls = 0

    @lazy_property
    def value(self) -> int:
        """The answer, computed once."""
        type(self).calls += 1
        return 42


def test_lazy_property_computes_once_and_then_is_an_attribute():
    item = _Counted()
    assert "value" not in vars(item)
    assert item.value == 42 and item.value == 42
    assert _Counted.calls == 1 and vars(item)["value"] == 42
    assert _Counted.value.__doc__ == "The answer, computed once."
