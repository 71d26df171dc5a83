"""Singularity analysis of a Jacobian: singular values, rank, manipulability, subspaces."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SingularityAnalysis:
    """What the SVD ``J = U S V^T`` says about a Jacobian.

    Attributes:
        singular_values: The ``min(m, n)`` singular values, descending.
        rank: Number of singular values above ``tolerance``.
        tolerance: ``max(m, n) * eps * sigma_max`` unless given (numpy's rule).
        manipulability: Yoshikawa's ``sqrt(det(J J^T))`` = product of the
            singular values (for ``m <= n``; for ``m > n``, ``sqrt(det(J^T J))``).
        condition_number: ``sigma_max / sigma_min``; ``inf`` when ``sigma_min`` is 0.
        null_space: ``n x (n - rank)`` orthonormal basis of ``{dq : J dq = 0}``.
        range_space: ``m x rank`` orthonormal basis of the reachable task velocities.
    """

    singular_values: np.ndarray
    rank: int
    tolerance: float
    manipulability: float
    condition_number: float
    null_space: np.ndarray
    range_space: np.ndarray

    @property
    def sigma_min(self) -> float:
        """Smallest singular value (0 for an empty matrix)."""
        return float(self.singular_values[-1]) if self.singular_values.size else 0.0


def analyze(J: np.ndarray, tolerance: float | None = None) -> SingularityAnalysis:
    """Return the :class:`SingularityAnalysis` of an ``m x n`` matrix ``J``."""
    m, n = J.shape
    U, s, Vt = np.linalg.svd(J)
    sigma_max = float(s[0]) if s.size else 0.0
    tol = float(max(m, n) * np.finfo(float).eps * sigma_max) if tolerance is None else tolerance
    rank = int(np.sum(s > tol))
    sigma_min = float(s[-1]) if s.size else 0.0
    condition = sigma_max / sigma_min if sigma_min > 0.0 else float("inf")
    return SingularityAnalysis(
        singular_values=s,
        rank=rank,
        tolerance=tol,
        manipulability=float(np.prod(s)),
        condition_number=condition,
        null_space=Vt[rank:].T.copy(),
        range_space=U[:, :rank].copy(),
    )
