"""Detection and state-error metrics over a sequence of frames (paper Sec. IV error figures).

Per matched pair (see :mod:`.matching`):

- position error: ground distance between centres, metres;
- size error: ``hypot(Δwidth, Δlength)`` in metres (and |Δwidth|, |Δlength| separately);
- yaw error Δψ = ``angle_diff(ψ, ψ_gt)`` (wrapped to (−π, π]); statistics use |Δψ| in degrees,
  ``bias_deg`` is the signed mean, ``flipped_fraction`` the share with |Δψ| > 90° (front/back
  confusion);
- speed error Δv = ``v − v_gt`` (tracker Kalman speed vs. smoothed ground-truth speed), m/s;
  statistics use |Δv|; pairs without a predicted speed are left out.

Errors are those of the matches, so they are truncated at the gate: a detector that finds only
the easy half of the vehicles shows small errors. Beside them, the *ungated* forms count every
evaluated ground-truth vehicle, a miss at the largest error the gate allows:
``position_error_m_ungated`` (misses at ``gate_m``) and ``yaw_error_deg_ungated`` (misses at
180°). With recall r, their median equals the gated one's quantile 0.5 / r, and exceeds the gate
once r < 0.5; they are the figures to compare between models of different recall.

Statistics are ``{n, mean, median, p95, max}`` (None when n = 0). Precision = TP/(TP+FP),
recall = TP/(TP+FN), coverage of a vehicle = matched frames / evaluated frames. Results are
given overall, per vehicle, and split into ``near_fov_edge`` (ground truth flagged near the FoV
entry/exit; false positives flagged by the caller) and ``inside`` (the rest).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from ..geometry import angle_diff
from .matching import FrameMatch, Objects, count_id_switches, match_frame

__all__ = ["Frame", "MatchRow", "evaluate_frames", "summarize", "stats", "ungated",
           "MISSED_YAW_DEG"]

MISSED_YAW_DEG = 180.0  # |Δψ| a miss counts as in the ungated yaw statistics


class Frame(NamedTuple):
    """One evaluated roadside frame."""

    index: int
    stamp_ns: int
    pred: Objects
    gt: Objects


class MatchRow(NamedTuple):
    """One object of one frame: a true positive, false positive, miss, or don't-care match."""

    frame: int
    stamp_ns: int
    kind: str  # "tp" | "fp" | "fn" | "ignored" (don't-care match or outside the region)
    vehicle_id: int  # -1 for a false positive / an ignored unmatched prediction
    track_id: int  # -1 for a miss
    near_edge: bool
    gt_x_m: float
    gt_y_m: float
    gt_yaw_rad: float
    gt_speed_mps: float
    gt_width_m: float
    gt_length_m: float
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    width_m: float
    length_m: float
    position_error_m: float
    yaw_error_rad: float  # signed, wrapped: angle_diff(yaw, gt_yaw)
    speed_error_mps: float  # signed: speed - gt_speed
    size_error_m: float


_NAN6 = (np.nan,) * 6


def _obj(o: Objects, i: int) -> tuple[float, ...]:
    return (float(o.xy_m[i, 0]), float(o.xy_m[i, 1]), float(o.yaw_rad[i]),
            float(o.speed_mps[i]), float(o.width_m[i]), float(o.length_m[i]))


def _rows(frame: Frame, m: FrameMatch) -> list[MatchRow]:
    p, g = frame.pred, frame.gt
    out: list[MatchRow] = []
    head = (frame.index, frame.stamp_ns)
    for kind, pairs in (("tp", m.pairs), ("ignored", m.ignored)):
        for pi, gi in pairs:
            gv, pv = _obj(g, gi), _obj(p, pi)
            err = (float(np.hypot(pv[0] - gv[0], pv[1] - gv[1])),
                   float(angle_diff(pv[2], gv[2])), pv[3] - gv[3],
                   float(np.hypot(pv[4] - gv[4], pv[5] - gv[5])))
            out.append(MatchRow(*head, kind, int(g.ids[gi]), int(p.ids[pi]),
                                bool(g.near_edge[gi]), *gv, *pv, *err))
    for kind, idx in (("fp", m.false_pos), ("ignored", m.ignored_pred)):
        for pi in idx:
            out.append(MatchRow(*head, kind, -1, int(p.ids[pi]), bool(p.near_edge[pi]),
                                *_NAN6, *_obj(p, pi), *(np.nan,) * 4))
    for gi in m.false_neg:
        out.append(MatchRow(*head, "fn", int(g.ids[gi]), -1, bool(g.near_edge[gi]),
                            *_obj(g, gi), *_NAN6, *(np.nan,) * 4))
    return out


def evaluate_frames(frames: Sequence[Frame], gate_m: float = 2.0) -> list[MatchRow]:
    """Match every frame; rows in frame order (tp, ignored, fp, fn within a frame)."""
    rows: list[MatchRow] = []
    for frame in frames:
        rows.extend(_rows(frame, match_frame(frame.pred, frame.gt, gate_m)))
    return rows


def stats(values: Sequence[float] | np.ndarray) -> dict[str, float | int | None]:
    """``{n, mean, median, p95, max}`` of the finite values (None entries when empty)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None, "max": None}
    return {"n": int(v.size), "mean": float(v.mean()), "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95)), "max": float(v.max())}


def ungated(errors: Sequence[float] | np.ndarray, n_missed: int, miss_value: float
            ) -> dict[str, float | int | None]:
    """:func:`stats` of the matched ``errors`` plus ``n_missed`` entries of ``miss_value`` (the
    largest error the gate allows): every evaluated truth counts (module docstring)."""
    v = np.asarray(errors, dtype=np.float64).reshape(-1)
    return stats(np.concatenate([v, np.full(int(n_missed), float(miss_value))]))


def _errors(rows: Sequence[MatchRow], gate_m: float) -> dict[str, Any]:
    tp = [r for r in rows if r.kind == "tp"]
    n_fn = sum(1 for r in rows if r.kind == "fn")
    dyaw = np.degrees([r.yaw_error_rad for r in tp])
    dv = np.array([r.speed_error_mps for r in tp], dtype=np.float64)
    yaw = stats(np.abs(dyaw))
    yaw["bias_deg"] = float(np.mean(dyaw)) if len(tp) else None
    yaw["flipped_fraction"] = float(np.mean(np.abs(dyaw) > 90.0)) if len(tp) else None
    speed = stats(np.abs(dv))
    speed["bias_mps"] = float(np.nanmean(dv)) if np.isfinite(dv).any() else None
    size = stats([r.size_error_m for r in tp])
    size["width_abs"] = stats([abs(r.width_m - r.gt_width_m) for r in tp])
    size["length_abs"] = stats([abs(r.length_m - r.gt_length_m) for r in tp])
    pos = [r.position_error_m for r in tp]
    return {"position_error_m": stats(pos),
            "position_error_m_ungated": ungated(pos, n_fn, gate_m),
            "size_error_m": size, "yaw_error_deg": yaw,
            "yaw_error_deg_ungated": ungated(np.abs(dyaw), n_fn, MISSED_YAW_DEG),
            "speed_error_mps": speed}


def _counts(rows: Sequence[MatchRow]) -> dict[str, Any]:
    n = {k: sum(1 for r in rows if r.kind == k) for k in ("tp", "fp", "fn", "ignored")}
    prec = n["tp"] / (n["tp"] + n["fp"]) if n["tp"] + n["fp"] else None
    rec = n["tp"] / (n["tp"] + n["fn"]) if n["tp"] + n["fn"] else None
    return {"counts": n, "precision": prec, "recall": rec}


def _vehicle(rows: Sequence[MatchRow], switches: int, gate_m: float) -> dict[str, Any]:
    c = _counts(rows)
    evaluated = c["counts"]["tp"] + c["counts"]["fn"]
    tids = sorted({r.track_id for r in rows if r.kind == "tp"})
    return {"frames": evaluated, "matched": c["counts"]["tp"],
            "coverage": c["counts"]["tp"] / evaluated if evaluated else None,
            "recall": c["recall"], "id_switches": switches, "track_ids": tids,
            **_errors(rows, gate_m)}


def summarize(rows: Sequence[MatchRow], n_frames: int, gate_m: float = 2.0) -> dict[str, Any]:
    """metrics.json content (the caller adds run information such as ``stopped_at``);
    ``gate_m``: the gate ``rows`` were matched with (:func:`evaluate_frames`), the value a miss
    counts as in ``position_error_m_ungated``."""
    seq = [(r.vehicle_id, r.track_id) for r in rows if r.kind == "tp"]
    switches = count_id_switches(seq)
    vids = sorted({r.vehicle_id for r in rows if r.kind in ("tp", "fn")})
    per_vehicle = {str(v): _vehicle([r for r in rows if r.vehicle_id == v], switches.get(v, 0),
                            gate_m) for v in vids}
    edge = [r for r in rows if r.near_edge]
    inside = [r for r in rows if not r.near_edge]
    return {
        "frames": n_frames,
        **_counts(rows),
        "coverage_per_vehicle": {k: v["coverage"] for k, v in per_vehicle.items()},
        "gate_m": float(gate_m),
        **_errors(rows, gate_m),
        "id_switches": int(sum(switches.values())),
        "per_vehicle": per_vehicle,
        "near_fov_edge": {**_counts(edge), **_errors(edge, gate_m)},
        "inside": {**_counts(inside), **_errors(inside, gate_m)},
    }
