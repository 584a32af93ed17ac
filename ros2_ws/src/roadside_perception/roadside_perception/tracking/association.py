"""Detection-to-track association: Mahalanobis gating + Hungarian assignment.

Cost of pairing track i with detection j: the squared Mahalanobis distance
``d² = (z_j − H x_i)ᵀ S_i⁻¹ (z_j − H x_i)`` with the track's innovation covariance ``S_i``.
Pairs with ``d² > gate_chi2`` (chi-square, 2 dof; 9.21 = 99 %) are forbidden; the remaining
minimum-total-cost assignment comes from ``scipy.optimize.linear_sum_assignment``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

__all__ = ["Assignment", "mahalanobis_sq", "pairwise_mahalanobis_sq", "associate",
           "associate_pairwise"]

Array = NDArray[np.float64]
_FORBIDDEN = 1e9


class Assignment(NamedTuple):
    """``matches``: (track index, detection index) pairs; the rest are unmatched (sorted)."""

    matches: list[tuple[int, int]]
    unmatched_tracks: list[int]
    unmatched_detections: list[int]


def mahalanobis_sq(pred_xy: Array, S: Array, det_xy: Array) -> Array:
    """(T, D) squared distances; ``pred_xy`` (T, 2), ``S`` (T, 2, 2), ``det_xy`` (D, 2)."""
    resid = det_xy[None, :, :] - pred_xy[:, None, :]  # (T, D, 2)
    S_inv = np.linalg.inv(S)  # (T, 2, 2)
    return np.asarray(np.einsum("tdi,tij,tdj->td", resid, S_inv, resid), dtype=np.float64)


def pairwise_mahalanobis_sq(pred_xy: Array, P: Array, det_xy: Array, R: Array) -> Array:
    """(T, D) squared distances with ``S_ij = P_i + R_j``: track position covariance ``P``
    (T, 2, 2) plus each detection's own measurement covariance ``R`` (D, 2, 2)."""
    resid = det_xy[None, :, :] - pred_xy[:, None, :]  # (T, D, 2)
    S_inv = np.linalg.inv(P[:, None, :, :] + R[None, :, :, :])  # (T, D, 2, 2)
    return np.asarray(np.einsum("tdi,tdij,tdj->td", resid, S_inv, resid), dtype=np.float64)


def _assign(cost: Array, gate_chi2: float | Array, allowed: Array | None = None
            ) -> Assignment:
    n_t, n_d = cost.shape
    gate = np.asarray(gate_chi2, dtype=np.float64).reshape(-1, 1) if np.ndim(gate_chi2) \
        else gate_chi2
    ok = cost <= gate
    if allowed is not None:
        ok &= np.asarray(allowed, dtype=bool)
    gated = np.where(ok, cost, _FORBIDDEN)
    rows, cols = linear_sum_assignment(gated)
    matches = [(int(r), int(c)) for r, c in zip(rows, cols, strict=True)
               if gated[r, c] < _FORBIDDEN]
    used_t = {r for r, _ in matches}
    used_d = {c for _, c in matches}
    return Assignment(matches, [i for i in range(n_t) if i not in used_t],
                      [j for j in range(n_d) if j not in used_d])


def associate_pairwise(pred_xy: Array, P: Array, det_xy: Array, R: Array,
                       gate_chi2: float | Array, allowed: Array | None = None) -> Assignment:
    """:func:`associate` with per-detection measurement covariances (``S_ij = P_i + R_j``).

    ``gate_chi2``: one gate, or one per track (T,); ``allowed`` (T, D) bool: pairs that may
    match at all (the tracker forbids a vehicle track a pedestrian's detection)."""
    n_t, n_d = len(pred_xy), len(det_xy)
    if n_t == 0 or n_d == 0:
        return Assignment([], list(range(n_t)), list(range(n_d)))
    return _assign(pairwise_mahalanobis_sq(pred_xy, P, det_xy, R), gate_chi2, allowed)


def associate(pred_xy: Array, S: Array, det_xy: Array, gate_chi2: float) -> Assignment:
    """Gated minimum-cost assignment of T predicted tracks to D detections."""
    n_t, n_d = len(pred_xy), len(det_xy)
    if n_t == 0 or n_d == 0:
        return Assignment([], list(range(n_t)), list(range(n_d)))
    return _assign(mahalanobis_sq(pred_xy, S, det_xy), gate_chi2)
