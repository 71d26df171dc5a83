"""Small dense linear algebra called straight through LAPACK, for the solvers' hot paths.

``numpy.linalg`` wraps each LAPACK call in a generalised ufunc (broadcasting,
error-state handling, a copy), which on the 6x7 to 13x7 matrices of one IK step
costs more than the factorisation itself: an SVD of a 13x7 matrix takes about
17 us through ``numpy.linalg.svd`` and 11 us through ``dgesdd`` directly. These
helpers call SciPy's LAPACK wrappers (the same routines numpy uses) on arrays
the caller has already checked, and fall back on ``numpy.linalg`` when LAPACK
reports a failure, so that a failure raises numpy's ``LinAlgError``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

_gesdd = lapack.dgesdd
_gesvd = lapack.dgesvd
_posv = lapack.dposv

#: Largest dimension for which :func:`svd` calls ``dgesvd`` rather than ``dgesdd``.
SMALL = 16


def svd(A: np.ndarray, full_matrices: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(U, s, Vt)`` with ``A = U diag(s) Vt``, ``s`` descending (``numpy.linalg.svd``).

    Args:
        A: A finite float64 matrix (m, n); an empty one goes to numpy (LAPACK rejects it).
        full_matrices: ``U`` (m, m) and ``Vt`` (n, n) when True, else (m, k) and (k, n),
            ``k = min(m, n)``.

    Raises:
        numpy.linalg.LinAlgError: The SVD did not converge.
    """
    if A.size == 0:
        return np.linalg.svd(A, full_matrices=full_matrices)
    # On the steps' matrices (up to 16 rows or columns) QR iteration (dgesvd) is about
    # 0.5 us faster than divide and conquer (dgesdd), which wins on larger ones.
    gesvd = _gesvd if max(A.shape) <= SMALL else _gesdd
    U, s, Vt, info = gesvd(A, compute_uv=1, full_matrices=int(full_matrices))
    if info != 0:
        return np.linalg.svd(A, full_matrices=full_matrices)  # raises LinAlgError
    return U, s, Vt


def singular_values(A: np.ndarray) -> np.ndarray:
    """Return the ``min(m, n)`` singular values of ``A``, descending (no singular vectors).

    Without singular vectors ``dgesvd`` (QR iteration on the bidiagonal form) is
    cheaper than ``dgesdd`` on these small matrices (about 3.5 against 4 to 6 us
    on a 6x7); both are backward stable, so the two agree to ``eps sigma_max``.

    Raises:
        numpy.linalg.LinAlgError: The SVD did not converge.
    """
    if A.size == 0:
        return np.linalg.svd(A, compute_uv=False)
    _, s, _, info = _gesvd(A, compute_uv=0)
    if info != 0:
        return np.linalg.svd(A, compute_uv=False)
    return s


def solve_positive_definite(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return ``x`` with ``A x = b`` for a symmetric positive-definite ``A`` (Cholesky, ``dposv``).

    Args:
        A: A finite float64 SPD matrix (m, m), m >= 1 (only its lower triangle is read).
        b: The right-hand side (m,).

    Raises:
        numpy.linalg.LinAlgError: ``A`` is singular (then ``numpy.linalg.solve`` is
            tried, which solves an indefinite but regular ``A`` and raises otherwise).
    """
    _, x, info = _posv(A, b)
    if info != 0:
        return np.linalg.solve(A, b)
    return x
