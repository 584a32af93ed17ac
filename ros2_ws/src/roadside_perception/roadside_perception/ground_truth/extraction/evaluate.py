"""Score extracted UAV tracks against exact truth (synthetic hover videos, `synth.uav_video`).

Per frame, extracted vehicles are matched to truth vehicles whose footprint is entirely in the
frame (``in_frame``) by the Hungarian assignment on centre distance within ``gate_m``
(:func:`rp.evaluation.matching` style, one truth per extraction). Reported: centre RMS, yaw RMS
(wrapped), per-vehicle size errors (track sizes against the truth sizes), the fraction of truth
vehicle-frames found, extra (unmatched) extractions, id switches (a truth vehicle matched to a
different track id than in its previous matched frame, or one track id matched to two truth
vehicles), and, after the project's Savitzky-Golay smoothing of the extracted tracks, the speed
RMSE against the exact speeds.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from ...errors import EvaluationError
from ...geometry import angle_diff, apply_homography
from ..smoothing import smooth_tracks
from ..tracks import load_uav_tracks

__all__ = ["evaluate_extraction", "load_truth_csv", "stabilisation_error_px"]


def load_truth_csv(path: str | Path) -> dict[str, np.ndarray]:
    with Path(path).open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]} if rows else {}


def stabilisation_error_px(video_dir: str | Path, ext_dir: str | Path) -> np.ndarray:
    """Per frame, the RMS over a 12 x 8 grid of frame points of |H_est(p) - H_true(p)| (px):
    the registration written by `uav_extract` against the true hover of `synth.uav_video`."""
    import json

    from . import STAB_COLUMNS
    meta = json.loads((Path(video_dir) / "uav_video.json").read_text(encoding="utf-8"))
    w, h = meta["hover"]["width"], meta["hover"]["height"]
    Ht = np.loadtxt(Path(video_dir) / "hover.csv", delimiter=",", skiprows=1)[:, 2:]
    with (Path(ext_dir) / "stabilisation.csv").open(newline="", encoding="utf-8") as f:
        He = np.array([[float(r[c]) for c in STAB_COLUMNS[7:]] for r in csv.DictReader(f)])
    gx, gy = np.meshgrid(np.linspace(0.05, 0.95, 12) * w, np.linspace(0.05, 0.95, 8) * h)
    grid = np.c_[gx.ravel(), gy.ravel()]
    return np.array([np.sqrt(np.mean(np.sum((apply_homography(a.reshape(3, 3), grid)
                                             - apply_homography(b.reshape(3, 3), grid)) ** 2,
                                            axis=1)))
                     for a, b in zip(He, Ht.reshape(-1, 9), strict=True)])


def _rows_by_time(d: dict[str, np.ndarray]) -> dict[float, list[int]]:
    out: dict[float, list[int]] = {}
    for i, t in enumerate(d["t_s"]):
        out.setdefault(round(float(t), 5), []).append(i)
    return out


def evaluate_extraction(tracks_csv: str | Path, truth_csv: str | Path, gate_m: float = 2.0,
                        unresolved_ids: Iterable[int] = ()) -> dict[str, Any]:
    """Matched (Hungarian within ``gate_m``) per truth frame; ``unresolved_ids``: tracks whose
    heading uav_extract reported as unresolved (``yaw_rms_deg_resolved`` leaves them out)."""
    unresolved = {int(v) for v in unresolved_ids}
    ext = load_truth_csv(tracks_csv)
    tru = load_truth_csv(truth_csv)
    if not tru:
        raise EvaluationError(f"{str(truth_csv)!r}: no truth rows")
    e_by_t = _rows_by_time(ext) if ext else {}
    t_by_t = _rows_by_time(tru)
    pos_err, yaw_err, found, total, extra = [], [], 0, 0, 0
    yaw_res: list[float] = []
    last_id: dict[int, int] = {}
    owner: dict[int, int] = {}
    switches = 0
    size_pairs: dict[int, list[tuple[float, float, float, float]]] = {}
    for t, ti in sorted(t_by_t.items()):
        ti = [i for i in ti if tru["in_frame"][i] > 0]
        ei = e_by_t.get(t, [])
        total += len(ti)
        if not ti or not ei:
            extra += len(ei)
            continue
        txy = np.c_[tru["x_m"][ti], tru["y_m"][ti]]
        exy = np.c_[ext["x_m"][ei], ext["y_m"][ei]]
        d = np.linalg.norm(txy[:, None] - exy[None], axis=2)
        r, c = linear_sum_assignment(np.where(d <= gate_m, d, 1e6))
        ok = d[r, c] <= gate_m
        found += int(ok.sum())
        extra += len(ei) - int(ok.sum())
        for a, b in zip(r[ok], c[ok], strict=True):
            i, j = ti[a], ei[b]
            vid, tid = int(tru["vehicle_id"][i]), int(ext["vehicle_id"][j])
            pos_err.append(d[a, b])
            yaw_err.append(float(angle_diff(ext["yaw_rad"][j], tru["yaw_rad"][i])))
            if tid not in unresolved:
                yaw_res.append(yaw_err[-1])
            if vid in last_id and last_id[vid] != tid:
                switches += 1
            if tid in owner and owner[tid] != vid:
                switches += 1
            last_id[vid], owner[tid] = tid, vid
            size_pairs.setdefault(vid, []).append((ext["width_m"][j], ext["length_m"][j],
                                                   tru["width_m"][i], tru["length_m"][i]))
    pe, ye = np.array(pos_err), np.array(yaw_err)
    size = {vid: {"width_err_m": float(np.median([p[0] - p[2] for p in v])),
                  "length_err_m": float(np.median([p[1] - p[3] for p in v]))}
            for vid, v in sorted(size_pairs.items())}
    out: dict[str, Any] = {
        "truth_vehicle_frames": total, "found": found,
        "found_fraction": found / total if total else float("nan"),
        "extra_detections": extra, "id_switches": switches,
        "centre_rms_m": float(np.sqrt(np.mean(pe ** 2))) if len(pe) else float("nan"),
        "centre_p95_m": float(np.percentile(pe, 95)) if len(pe) else float("nan"),
        "yaw_rms_deg": float(np.degrees(np.sqrt(np.mean(ye ** 2)))) if len(ye) else float("nan"),
        "yaw_rms_deg_resolved": float(np.degrees(np.sqrt(np.mean(np.square(yaw_res)))))
        if yaw_res else float("nan"),
        "size_max_abs_err_m": max((max(abs(s["width_err_m"]), abs(s["length_err_m"]))
                                   for s in size.values()), default=float("nan")),
        "sizes": size}
    out["speed_rmse_mps"] = _speed_rmse(tracks_csv, tru, gate_m) if ext else float("nan")
    return out


def _speed_rmse(tracks_csv: str | Path, tru: dict[str, np.ndarray], gate_m: float) -> float:
    """Speed of the SG-smoothed extracted tracks vs the exact speed, matched per time."""
    sm = smooth_tracks(load_uav_tracks(tracks_csv))
    errs = []
    t_by_t = _rows_by_time(tru)
    for veh in sm[0].values() if isinstance(sm, tuple) else sm.values():
        for seg in veh.segments:
            for k, t in enumerate(seg.t_s):
                ti = t_by_t.get(round(float(t), 5), [])
                if not ti:
                    continue
                d = np.hypot(tru["x_m"][ti] - seg.x_m[k], tru["y_m"][ti] - seg.y_m[k])
                j = int(np.argmin(d))
                if d[j] <= gate_m and tru["in_frame"][ti[j]] > 0:
                    errs.append(float(seg.speed_mps[k]) - float(tru["speed_mps"][ti[j]]))
    return float(np.sqrt(np.mean(np.square(errs)))) if errs else float("nan")
