"""Per-frame matching of predicted vehicles to ground truth on the ground plane (frame F).

Per frame, predictions and ground-truth vehicles are paired by the Hungarian algorithm
(``scipy.optimize.linear_sum_assignment``) on the Euclidean ground distance between centres,
in metres; pairs farther apart than ``gate_m`` (default 2 m) are not matches. Ground-truth
vehicles that the visibility rules exclude (outside the FoV, occluded: ``evaluated = False``)
take part in the assignment as *don't care* objects: a prediction matched to one is neither a
true nor a false positive, and the vehicle is not a miss. Likewise an unmatched prediction with
``evaluated = False`` (its centre outside the evaluated region, FoV ∩ detector grid, where no
ground truth is ever counted) is not a false positive.

Identity: for every evaluated ground-truth vehicle, the track id of its match is followed over
frames; a change of the matched track id between two matched frames is one *id switch* (the
CLEAR-MOT definition; a gap of unmatched frames in between does not reset the last id).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from ..errors import EvaluationError

__all__ = ["Objects", "FrameMatch", "match_frame", "count_id_switches"]

_BIG = 1e9


@dataclass(frozen=True)
class Objects:
    """Vehicles of one frame (predicted or ground truth). Arrays have shape (n,) or (n, 2).

    ``ids``: int64 track ids (predictions) or vehicle ids (ground truth). ``speed_mps`` NaN
    where unknown. ``evaluated``: False for don't-care ground truth / predictions outside the
    evaluated region. ``near_edge``: True near the FoV entry/exit (see :mod:`.truth`).
    """

    ids: NDArray[np.int64]
    xy_m: NDArray[np.float64]
    yaw_rad: NDArray[np.float64]
    width_m: NDArray[np.float64]
    length_m: NDArray[np.float64]
    speed_mps: NDArray[np.float64]
    evaluated: NDArray[np.bool_]
    near_edge: NDArray[np.bool_]

    def __post_init__(self) -> None:
        n = self.ids.shape[0]
        if self.xy_m.shape != (n, 2):
            raise EvaluationError(f"Objects.xy_m shape {self.xy_m.shape!r}; expected ({n}, 2)")
        for name in ("yaw_rad", "width_m", "length_m", "speed_mps", "evaluated", "near_edge"):
            if getattr(self, name).shape != (n,):
                raise EvaluationError(f"Objects.{name} shape {getattr(self, name).shape!r}; "
                                      f"expected ({n},)")

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    @staticmethod
    def build(ids: object, xy_m: object, yaw_rad: object, width_m: object, length_m: object,
              speed_mps: object | None = None, evaluated: object | None = None,
              near_edge: object | None = None) -> Objects:
        """Objects from array-likes; missing speed -> NaN, evaluated -> True, edge -> False."""
        i = np.asarray(ids, dtype=np.int64).reshape(-1)
        n = i.shape[0]
        f = lambda a: np.asarray(a, dtype=np.float64).reshape(n)  # noqa: E731
        return Objects(
            ids=i, xy_m=np.asarray(xy_m, dtype=np.float64).reshape(n, 2), yaw_rad=f(yaw_rad),
            width_m=f(width_m), length_m=f(length_m),
            speed_mps=np.full(n, np.nan) if speed_mps is None else f(speed_mps),
            evaluated=(np.ones(n, bool) if evaluated is None
                       else np.asarray(evaluated, dtype=bool).reshape(n)),
            near_edge=(np.zeros(n, bool) if near_edge is None
                       else np.asarray(near_edge, dtype=bool).reshape(n)))

    @staticmethod
    def empty() -> Objects:
        return Objects.build([], np.zeros((0, 2)), [], [], [])


class FrameMatch(NamedTuple):
    """Result of one frame: index pairs into (pred, gt) and the leftovers."""

    pairs: list[tuple[int, int]]  # (pred index, gt index) of true positives
    ignored: list[tuple[int, int]]  # matched to a don't-care ground truth
    false_pos: list[int]  # unmatched evaluated prediction indices
    false_neg: list[int]  # unmatched evaluated ground-truth indices
    ignored_pred: list[int] = []  # unmatched predictions outside the evaluated region


def match_frame(pred: Objects, gt: Objects, gate_m: float = 2.0) -> FrameMatch:
    """Hungarian matching on ground distance with a gate (see the module docstring)."""
    if not gate_m > 0:
        raise EvaluationError(f"match gate_m={gate_m!r}; expected > 0")
    pairs: list[tuple[int, int]] = []
    ignored: list[tuple[int, int]] = []
    matched_p: set[int] = set()
    matched_g: set[int] = set()
    if len(pred) and len(gt):
        d = np.linalg.norm(pred.xy_m[:, None, :] - gt.xy_m[None, :, :], axis=2)
        cost = np.where(d <= gate_m, d, _BIG)
        rows, cols = linear_sum_assignment(cost)
        for p, g in zip(rows.tolist(), cols.tolist(), strict=True):
            if d[p, g] > gate_m:
                continue
            (pairs if gt.evaluated[g] else ignored).append((p, g))
            matched_p.add(p)
            matched_g.add(g)
    unmatched = [p for p in range(len(pred)) if p not in matched_p]
    false_pos = [p for p in unmatched if pred.evaluated[p]]
    ignored_pred = [p for p in unmatched if not pred.evaluated[p]]
    false_neg = [g for g in range(len(gt)) if g not in matched_g and gt.evaluated[g]]
    return FrameMatch(pairs, ignored, false_pos, false_neg, ignored_pred)


def count_id_switches(sequence: list[tuple[int, int]]) -> dict[int, int]:
    """Id switches per ground-truth vehicle from time-ordered ``(vehicle_id, track_id)`` pairs."""
    last: dict[int, int] = {}
    switches: dict[int, int] = {}
    for vid, tid in sequence:
        switches.setdefault(vid, 0)
        if vid in last and last[vid] != tid:
            switches[vid] += 1
        last[vid] = tid
    return switches
