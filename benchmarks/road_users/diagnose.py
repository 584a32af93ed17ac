"""Where a ground-plane class head loses its pedestrians (issue 17): one run, one model.

For every pedestrian of the run's exact ``truth.csv`` that counts as visible (the evaluation's
rule, :func:`rp.evaluation.truth.truth_visible`: in the FoV, >= 50 % visible, centre in the
grid) and every frame, the model's raw decoded output is examined stage by stage and the
pedestrian is put in the first bucket that applies:

- ``found``: a kept pedestrian detection within ``--gate-m`` (1 m, the issue's figure);
- ``suppressed``: a pedestrian candidate with score >= conf within the gate, removed by the NMS
  (``by_vru_nms``: by another VRU's radius / footprint; ``by_vehicle``: inside a kept vehicle's
  footprint);
- ``wrong_class``: a kept detection within the gate, but of another class (vehicle / bicycle);
- ``mislocated``: a kept pedestrian detection within 1-3 gates (found, but put too far off);
- ``low_score``: the best pedestrian-class candidate within the gate scores below conf
  (``best_score`` histogram: how far below);
- ``unseen``: no pedestrian candidate within the gate scoring >= 0.02.

Then, with the tracker of ``bag_tool eval`` fed the same detections, ``tracked`` says whether a
published (confirmed / coasting) pedestrian track lies within the gate (exact truth, so the
UAV-truth smoothing is out of the picture; ``--uav`` adds the eval's truth distance).

Duplicates and phantoms: every VRU track's birth is put in an *origin* bucket (:data:`ORIGINS`,
:func:`_birth_origin`): ``beside_held_matched`` (within 1.5 m of a held - confirmed / coasting -
VRU track that got a detection in the same frame: a second detection of one road user that the
NMS kept), ``beside_held_missed`` (beside a held VRU track that got none: the track's gate missed
its road user's detection), ``twin_birth`` (another VRU track is born within 1.5 m in the same
frame), ``beside_tentative`` (beside a tentative VRU track, which suppresses no birth) or
``alone``. A *lone* pedestrian (no other VRU within 1.5 m) with two or more published pedestrian
tracks within 1.5 m has duplicates: the extra tracks (all but the nearest) are counted by their
birth origin, and so are the published pedestrian tracks with no pedestrian within 5 m
(phantoms, with whether they ever moved). Pedestrians with another VRU within 1.5 m (groups,
crossers passing) are reported apart: a fix of the duplicates must not lose them.

The buckets are broken down by range from the camera, by the pedestrian's height in the image
(px, at the source resolution and at the model input), by the feet's distance to the image
border (px, source resolution: left, right or bottom), by visible fraction and by crowding
(distance to the nearest other VRU, and to the nearest vehicle). Writes ``diagnosis.json`` and
prints the tables. CPU: one model pass over the run (~1-3 min for a 200-frame run).

    python benchmarks/road_users/diagnose.py RUN_DIR --model best.pt --out DIR [--full-decode]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from roadside_perception.bag.reader import open_bag
from roadside_perception.calibration import load_calibration
from roadside_perception.detector import GroundPlaneDetector, _inside_footprint, to_ground
from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic
from roadside_perception.evaluation.matching import Objects, match_frame
from roadside_perception.evaluation.truth import read_truth_csv, truth_visible
from roadside_perception.model.preprocess import preprocess_array
from roadside_perception.model.weights import load_checkpoint
from roadside_perception.pipeline import VRU_CONTINUE_SCORE, Perception
from roadside_perception.road_users import HEAD_CLASSES, category
from roadside_perception.tracking import TrackerConfig, TrackStatus, build_tracker

BUCKETS = ("found", "suppressed", "wrong_class", "mislocated", "low_score", "unseen")
ORIGINS = ("beside_held_matched", "beside_held_missed", "twin_birth", "beside_tentative", "alone")
NEAR_M = 1.5  # duplicates / group / birth-neighbour radius
PED = [i for i, c in enumerate(HEAD_CLASSES) if c.value == "pedestrian"][0]


def _bins(values: list[float], edges: list[float], fmt: str) -> list[str]:
    labels = [f"<{fmt.format(edges[0])}"] + [f"{fmt.format(a)}-{fmt.format(b)}"
                                            for a, b in zip(edges, edges[1:], strict=False)]
    labels.append(f">={fmt.format(edges[-1])}")
    return [labels[int(np.searchsorted(edges, v, side="right"))] for v in values]


def diagnose(run: Path, model: Path, gate_m: float, conf: float, reduced_decode: bool,
             max_frames: int | None, detector_kw: dict[str, Any] | None = None,
             tracker_kw: dict[str, Any] | None = None) -> dict[str, Any]:
    cal = load_calibration(run / "calibration.yaml")
    ckpt = load_checkpoint(model)
    # as build_perception (bag_tool eval, the node): VRUs down to VRU_CONTINUE_SCORE
    det = GroundPlaneDetector(ckpt, conf_threshold=conf, **{
        "vru_conf_threshold": min(conf, VRU_CONTINUE_SCORE), **(detector_kw or {})})
    tracker = build_tracker(TrackerConfig(on_time_backwards="reset", **(tracker_kw or {})),
                            cal, grid=det.grid)
    false_pos: Counter[str] = Counter()  # pedestrian detections / tracks with none near
    phantom_cells: Counter[tuple[int, int]] = Counter()
    perception = Perception(det, tracker, site_id=cal.site_id, sensor_id="diag",
                            reduced_decode=reduced_decode)
    reader = open_bag(run / "bag")
    src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), max_frames)
    truth = read_truth_csv(run / "truth.csv")
    cam = np.asarray(cal.camera_pose.position_m, float)
    records: list[dict[str, Any]] = []
    origin: dict[int, str] = {}  # VRU track id -> birth origin (ORIGINS)
    ever_moved: set[int] = set()  # VRU track ids published as moving at least once
    phantom_tracks: Counter[str] = Counter()  # published ped tracks, no pedestrian in 5 m
    for stamps, images in src.images(8, perception.jpeg_min_long_side_px):
        x, _ = preprocess_array(images, det.imgsz)
        raw = det.predict(x)
        kept_lists = det.postprocess(raw)
        for s, pred, kept in zip(stamps, raw, kept_lists, strict=True):
            before = list(perception.last_tracks)
            tracks = perception.process_detections(s, kept).vehicles
            origin.update(_birth_origins(before, perception.last_tracks, origin))
            ever_moved.update(t.track_id for t in tracks
                              if t.object_class == "pedestrian" and t.moving)
            kept = [d for d in kept if d.score >= conf]  # the detector buckets: at conf
            rows = truth.get(int(s), [])
            vis = truth_visible(rows, cal.grid)
            cls = [r.get("class") or "car" for r in rows]
            xy_all = np.array([[float(r["x_m"]), float(r["y_m"])] for r in rows]).reshape(-1, 2)
            cand = to_ground(pred, det.grid, det.size_norm_m, 0.02)
            ped_c = cand[cand[:, 6] == PED]
            k_xy = np.array([[d.x_m, d.y_m] for d in kept]).reshape(-1, 2)
            k_cls = [d.object_class for d in kept]
            tr = [t for t in tracks if t.object_class == "pedestrian"]
            t_xy = np.array([[t.x_m, t.y_m] for t in tr]).reshape(-1, 2)
            veh_kept = [d for d in kept if category(d.object_class) == "vehicle"]
            ped_xy = xy_all[[c == "pedestrian" for c in cls]]
            one = _one_to_one(t_xy, xy_all, cls, vis, cal, gate_m)
            false_pos["tracks_1to1_tp"] += len(one)
            false_pos["tracks_1to1_fp"] += int(np.sum(cal.in_fov(t_xy) & cal.grid.contains(t_xy))
                                               ) - len(one) if len(t_xy) else 0
            for name, pts in (("detections", k_xy[[c == "pedestrian" for c in k_cls]]),
                              ("tracks", t_xy)):
                if len(pts):
                    pts = pts[cal.in_fov(pts) & cal.grid.contains(pts)]
                    d = np.hypot(pts[:, None, 0] - ped_xy[None, :, 0],
                                 pts[:, None, 1] - ped_xy[None, :, 1]) if len(ped_xy) else None
                    false_pos[name] += len(pts) if d is None else int(np.sum(d.min(1) > gate_m))
                    near = np.full(len(pts), np.inf) if d is None else d.min(1)
                    if name == "detections":  # where the phantoms (no pedestrian in 5 m) sit
                        for q in pts[near > 5.0]:
                            phantom_cells[(2 * round(q[0] / 2), 2 * round(q[1] / 2))] += 1
                    else:  # the phantom tracks by birth origin (and whether they ever moved)
                        ok = cal.in_fov(t_xy) & cal.grid.contains(t_xy) if len(t_xy) \
                            else np.zeros(0, bool)
                        for t, far in zip([t for t, o in zip(tr, ok, strict=True) if o],
                                          near > 5.0, strict=True):
                            if far:
                                moved = "moved" if t.track_id in ever_moved else "never_moved"
                                phantom_tracks[f"{origin.get(t.track_id, 'alone')}:{moved}"] += 1
                    for lo, hi in ((gate_m, 2.0), (2.0, 5.0), (5.0, np.inf)):
                        false_pos[f"{name}_{lo:g}-{hi:g}m"] += int(np.sum((near > lo)
                                                                         & (near <= hi)))
                    false_pos[name + "_all"] += len(pts)
            for i, r in enumerate(rows):
                if cls[i] != "pedestrian" or not vis[i]:
                    continue
                p = xy_all[i]
                rec = _classify(p, ped_c, k_xy, k_cls, veh_kept, kept, conf, gate_m)
                others = [j for j in range(len(rows)) if j != i]
                d_vru = [np.hypot(*(xy_all[j] - p)) for j in others
                         if category(cls[j]) == "vru"]
                d_veh = [np.hypot(*(xy_all[j] - p)) for j in others
                         if category(cls[j]) == "vehicle"]
                feet = cal.project_points([[p[0], p[1], 0.0]])[0]
                head = cal.project_points([[p[0], p[1], float(r.get("height_m") or 1.75)]])[0]
                rec.update(
                    stamp_ns=int(s), vid=int(r["vehicle_id"]),
                    range_m=float(np.hypot(*(p - cam[:2]))),
                    height_px=float(np.hypot(*(head - feet))),
                    edge_px=float(min(feet[0], cal.camera.width - feet[0], cal.camera.height
                                      - feet[1])),
                    visible=float(r["visible_fraction"]),
                    nearest_vru_m=min(d_vru) if d_vru else np.inf,
                    nearest_vehicle_m=min(d_veh) if d_veh else np.inf,
                    nearest_ped_det_m=_nearest(k_xy[[c == "pedestrian" for c in k_cls]], p),
                    truth_speed_mps=float(r["speed_mps"]), x_m=float(p[0]), y_m=float(p[1]),
                    vx_mps=float(r["vx_mps"]), vy_mps=float(r["vy_mps"]))
                kp = k_xy[[c == "pedestrian" for c in k_cls]]
                rec["dets_within_1p5_m"] = int(np.sum(np.hypot(*(kp - p).T) <= 1.5)) \
                    if len(kp) else 0
                rec["tracks_within_1p5_m"] = int(np.sum(np.hypot(*(t_xy - p).T) <= 1.5)) \
                    if len(t_xy) else 0
                near = kp[np.hypot(*(kp - p).T) <= 1.5] if len(kp) else kp
                rec["duplicate_gaps_m"] = [float(np.hypot(*(a - b))) for i, a in enumerate(near)
                                           for b in near[i + 1:]]
                if len(kp):
                    rec["det_xy_m"] = [float(v) for v in kp[np.argmin(np.hypot(*(kp - p).T))]]
                dt = np.hypot(*(t_xy - p).T) if len(t_xy) else np.zeros(0)
                rec["tracked"] = bool(len(dt)) and float(dt.min()) <= gate_m
                rec["tracked_1to1"] = i in one
                # all but the nearest track within NEAR_M: their birth origins (duplicates
                # when the pedestrian is alone, i.e. rec["nearest_vru_m"] > NEAR_M)
                extra = [tr[j] for j in np.argsort(dt)[1:] if dt[j] <= NEAR_M]
                rec["extra_track_origins"] = [origin.get(t.track_id, "alone") for t in extra]
                rec["extra_track_status"] = [getattr(t.status, "value", str(t.status))
                                             for t in extra]
                if rec["tracked"]:
                    t = tr[int(np.argmin(dt))]
                    rec["track_speed_mps"] = float(t.speed_mps)
                    rec["track_moving"] = bool(t.moving)
                    rec["track_age"] = int(t.age)
                    rec["track_id"] = int(t.track_id)
                    rec["track_v_mps"] = [float(t.vx_mps), float(t.vy_mps)]
                    rec["speed_error_mps"] = abs(float(t.speed_mps) - rec["truth_speed_mps"])
                records.append(rec)
    scale = det.imgsz / float(max(cal.camera.width, cal.camera.height))
    for rec in records:
        rec["height_px_input"] = rec["height_px"] * scale
    return {"run": str(run), "model": str(model), "gate_m": gate_m, "conf": conf,
            "reduced_decode": reduced_decode, "imgsz": det.imgsz, "detector_kw": detector_kw,
            "tracker_kw": tracker_kw, "false_positives": dict(false_pos),
            "phantom_cells": [[list(k), v] for k, v in phantom_cells.most_common(8)],
            "phantom_tracks": dict(phantom_tracks),
            "births": dict(Counter(origin.values())),
            "records": records}


def _is_vru(track: Any) -> bool:
    return category(getattr(track.object_class, "value", track.object_class)) == "vru"


def _birth_origin(xy: np.ndarray, held_matched: np.ndarray, held_missed: np.ndarray,
                  born: np.ndarray, tentative: np.ndarray) -> str:
    """Origin bucket of one VRU birth at ``xy`` (module docstring) from the (n, 2) positions
    of the other VRU tracks after the frame's update: held ones matched / missed in the frame,
    the frame's other births, and older tentative ones."""
    def near(pts: np.ndarray) -> bool:
        return bool(len(pts)) and bool(np.any(np.hypot(*(pts - xy).T) <= NEAR_M))
    if near(held_matched):
        return "beside_held_matched"
    if near(held_missed):
        return "beside_held_missed"
    if near(born):
        return "twin_birth"
    if near(tentative):
        return "beside_tentative"
    return "alone"


def _birth_origins(before: list[Any], after: list[Any], known: dict[int, str]
                   ) -> dict[int, str]:
    """Birth origin of each VRU track of ``after`` (the tracker's tracks after a frame) that is
    new: not in ``known`` nor in ``before`` (the tracks before the frame)."""
    old = {t.track_id for t in before} | set(known)
    vru = [t for t in after if _is_vru(t)]
    new = [t for t in vru if t.track_id not in old]
    if not new:
        return {}

    def xy(ts: list[Any]) -> np.ndarray:
        return np.array([[t.x_m, t.y_m] for t in ts]).reshape(-1, 2)
    held = [t for t in vru if t.track_id in old and t.status != TrackStatus.TENTATIVE]
    matched = xy([t for t in held if t.time_since_update_s == 0.0])
    missed = xy([t for t in held if t.time_since_update_s > 0.0])
    tentative = xy([t for t in vru if t.track_id in old and t.status == TrackStatus.TENTATIVE])
    out = {}
    for t in new:
        others = xy([o for o in new if o is not t])
        out[t.track_id] = _birth_origin(np.array([t.x_m, t.y_m]), matched, missed, others,
                                        tentative)
    return out


def _one_to_one(t_xy: np.ndarray, xy_all: np.ndarray, cls: list[str], vis: np.ndarray,
                cal: Any, gate_m: float) -> set[int]:
    """Truth row indices of the visible pedestrians matched one-to-one (Hungarian, ``gate_m``,
    :func:`rp.evaluation.matching.match_frame`) by a pedestrian track; the tracks matched to
    a pedestrian that is not visible are neither right nor wrong (don't care)."""
    rows = [i for i, c in enumerate(cls) if c == "pedestrian"]
    if not len(t_xy) or not rows:
        return set()
    n = len(t_xy)
    tracks = Objects.build(range(n), t_xy, np.zeros(n), np.ones(n), np.ones(n),
                           evaluated=cal.in_fov(t_xy) & cal.grid.contains(t_xy))
    gt = Objects.build(rows, xy_all[rows], np.zeros(len(rows)), np.ones(len(rows)),
                       np.ones(len(rows)), evaluated=vis[rows])
    return {rows[g] for p, g in match_frame(tracks, gt, gate_m).pairs if tracks.evaluated[p]}


def _nearest(xy: np.ndarray, p: np.ndarray) -> float:
    return float(np.min(np.hypot(*(xy - p).T))) if len(xy) else float("inf")


def _classify(p: np.ndarray, ped_c: np.ndarray, k_xy: np.ndarray, k_cls: list[str],
              veh_kept: list[Any], kept: list[Any], conf: float, gate: float) -> dict[str, Any]:
    dk = np.hypot(*(k_xy - p).T) if len(k_xy) else np.zeros(0)
    ped_k = np.array([c == "pedestrian" for c in k_cls], dtype=bool)
    dc = np.hypot(*(ped_c[:, :2] - p).T) if len(ped_c) else np.zeros(0)
    best = float(ped_c[dc <= gate, 5].max()) if np.any(dc <= gate) else 0.0
    out: dict[str, Any] = {"best_score": best, "why": ""}
    if np.any(ped_k & (dk <= gate)):
        out["bucket"] = "found"
    elif np.any((dc <= gate) & (ped_c[:, 5] >= conf)):
        out["bucket"] = "suppressed"
        j = int(np.flatnonzero((dc <= gate) & (ped_c[:, 5] >= conf))[0])
        inside = False
        if veh_kept:
            boxes = np.array([[d.x_m, d.y_m, d.width_m, d.length_m, d.yaw_rad, d.score]
                              for d in veh_kept] + [list(ped_c[j, :6])])
            inside = bool(_inside_footprint(boxes, 1.0)[:-1, -1].any())
        out["why"] = "by_vehicle" if inside else "by_vru_nms"
    elif np.any(~ped_k & (dk <= gate)):
        out["bucket"] = "wrong_class"
        out["why"] = k_cls[int(np.flatnonzero(~ped_k & (dk <= gate))[0])]
    elif np.any(ped_k & (dk <= 3 * gate)):
        out["bucket"] = "mislocated"
    elif best > 0:
        out["bucket"] = "low_score"
    else:
        out["bucket"] = "unseen"
    return out


def tables(result: dict[str, Any]) -> str:
    recs = result["records"]
    lines = [f"# {result['run']}  model {result['model']}  conf {result['conf']}  gate "
             f"{result['gate_m']} m  reduced_decode {result['reduced_decode']}  imgsz "
             f"{result['imgsz']}", f"visible pedestrian-frames: {len(recs)}"]
    if not recs:
        return "\n".join(lines)
    fp = result.get("false_positives", {})
    lines.append(f"settings: detector {result.get('detector_kw')}, tracker "
                 f"{result.get('tracker_kw')}")
    if fp.get("tracks_1to1_tp") is not None:
        tp, fpn = fp["tracks_1to1_tp"], fp.get("tracks_1to1_fp", 0)
        lines.append(f"pedestrian tracks matched one-to-one (1 m, exact truth): recall "
                     f"{np.mean([r['tracked_1to1'] for r in recs]):.3f}, precision "
                     f"{tp / max(tp + fpn, 1):.3f} ({tp} TP, {fpn} FP)")
    for name in ("detections", "tracks"):
        if fp.get(name + "_all"):
            lines.append(f"pedestrian {name} in the FoV: {fp[name + '_all']}, of them "
                         f"{fp[name]} with no pedestrian within the gate (precision ~"
                         f"{1 - fp[name] / fp[name + '_all']:.3f}); nearest pedestrian "
                         + ", ".join(f"{k.split('_')[1]}: {v}" for k, v in fp.items()
                                     if k.startswith(name + "_") and k[-1] == "m"))
    if result.get("phantom_cells"):
        lines.append("pedestrian detections with no pedestrian within 5 m, most frequent 2 m "
                     "cells (x, y: frames): " + ", ".join(f"({k[0]}, {k[1]}): {v}"
                                                       for k, v in result["phantom_cells"]))
    tot = Counter(r["bucket"] for r in recs)
    lines.append("overall: " + ", ".join(f"{b} {tot[b]} ({tot[b] / len(recs):.2f})"
                                          for b in BUCKETS)
                 + f"; tracked {np.mean([r['tracked'] for r in recs]):.3f}")
    why = Counter(f"{r['bucket']}:{r['why']}" for r in recs if r["why"])
    if why:
        lines.append("detail: " + ", ".join(f"{k} {v}" for k, v in why.most_common()))
    splits = {
        "range_m": _bins([r["range_m"] for r in recs], [15, 25, 35, 45], "{:g}"),
        "height_px_input": _bins([r["height_px_input"] for r in recs], [8, 12, 16, 24],
                                 "{:g}"),
        "edge_px": _bins([r["edge_px"] for r in recs], [20, 60, 120], "{:g}"),
        "visible": _bins([r["visible"] for r in recs], [0.75, 0.95], "{:g}"),
        "nearest_vru_m": _bins([r["nearest_vru_m"] for r in recs], [1, 2, 4], "{:g}"),
        "nearest_vehicle_m": _bins([r["nearest_vehicle_m"] for r in recs], [2, 4, 8], "{:g}"),
        "pedestrian": [str(r["vid"]) for r in recs],
    }
    for name, labels in splits.items():
        lines.append(f"\n| {name} | n | " + " | ".join(BUCKETS) + " | recall | tracked |")
        lines.append("|---" * (len(BUCKETS) + 4) + "|")
        groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
        for lab, r in zip(labels, recs, strict=True):
            groups[lab].append(r)
        for lab in sorted(groups, key=lambda s: (len(s), s)):
            g = groups[lab]
            c = Counter(r["bucket"] for r in g)
            lines.append(f"| {lab} | {len(g)} | " + " | ".join(str(c[b]) for b in BUCKETS)
                         + f" | {c['found'] / len(g):.2f} | "
                         f"{np.mean([r['tracked'] for r in g]):.2f} |")
    med = {b: np.median([r["nearest_ped_det_m"] for r in recs if r["bucket"] == b])
           for b in BUCKETS if any(r["bucket"] == b for r in recs)}
    lines.append("\nmedian distance to the nearest kept pedestrian detection per bucket (m): "
                 + ", ".join(f"{b} {v:.2f}" for b, v in med.items()))
    for key in ("dets_within_1p5_m", "tracks_within_1p5_m"):
        c = Counter(min(r[key], 3) for r in recs)
        lines.append(f"{key} (duplicates): " + ", ".join(
            f"{k if k < 3 else '3+'}: {c[k]}" for k in sorted(c)))
    lone = [r for r in recs if r["nearest_vru_m"] > NEAR_M]
    dup = [r for r in lone if r["extra_track_origins"]]
    if lone:
        org = Counter(o for r in dup for o in r["extra_track_origins"])
        lines.append(f"lone pedestrian-frames (no other VRU within {NEAR_M:g} m) with 2+ "
                     f"pedestrian tracks within {NEAR_M:g} m: {len(dup)} of {len(lone)} "
                     f"({len(dup) / len(lone):.3f}); their extra tracks by birth origin: "
                     + ", ".join(f"{o} {org[o]}" for o in ORIGINS if org[o])
                     + "; by status: " + ", ".join(f"{k} {v}" for k, v in Counter(
                         st for r in dup for st in r.get("extra_track_status", [])).items()))
    grp = [r for r in recs if r["nearest_vru_m"] <= NEAR_M]
    if grp:
        c = Counter(r["bucket"] for r in grp)
        lines.append(f"pedestrian-frames with another VRU within {NEAR_M:g} m (groups, "
                     f"passing): {len(grp)}, found {c['found'] / len(grp):.3f}, tracked "
                     f"{np.mean([r['tracked'] for r in grp]):.3f}, one-to-one "
                     f"{np.mean([r['tracked_1to1'] for r in grp]):.3f}")
    if result.get("births"):
        lines.append("VRU track births by origin: " + ", ".join(
            f"{o} {result['births'].get(o, 0)}" for o in ORIGINS))
    if result.get("phantom_tracks"):
        lines.append("published pedestrian track-frames with no pedestrian within 5 m, by "
                     "birth origin: " + ", ".join(f"{k} {v}" for k, v in sorted(
                         result["phantom_tracks"].items(), key=lambda kv: -kv[1])))
    gaps = [g for r in recs for g in r["duplicate_gaps_m"]]
    if gaps:
        q = np.percentile(gaps, [10, 25, 50, 75, 90])
        lines.append("gaps between kept pedestrian detections within 1.5 m of one pedestrian "
                     "(m), p10/25/50/75/90: " + " / ".join(f"{v:.2f}" for v in q)
                     + f" (n {len(gaps)})")
    sp = [r for r in recs if r["tracked"]]
    if sp:
        def med(v: Any) -> float:
            return float(np.median(v)) if len(v) else float("nan")

        err = np.array([r["speed_error_mps"] for r in sp])
        walking = np.array([r["truth_speed_mps"] > 0.3 for r in sp])
        stopped = np.array([not r["track_moving"] for r in sp])
        track_v = np.array([r["track_speed_mps"] for r in sp])
        truth_v = np.array([r["truth_speed_mps"] for r in sp])
        lines.append(f"tracked speed error median {med(err):.3f} m/s (walking truth "
                     f"{med(err[walking]):.3f}, standing {med(err[~walking]):.3f}); track "
                     f"reported stopped while walking: {int((stopped & walking).sum())} of "
                     f"{int(walking.sum())}; median track speed while walking "
                     f"{med(track_v[walking]):.2f} vs truth {med(truth_v[walking]):.2f}")
    low = [r["best_score"] for r in recs if r["bucket"] == "low_score"]
    if low:
        q = np.percentile(low, [25, 50, 75])
        lines.append(f"\nlow_score best candidate score quartiles: "
                     f"{q[0]:.3f} / {q[1]:.3f} / {q[2]:.3f}")
    return "\n".join(lines)


def _overrides(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        k, _, v = item.partition("=")
        if v.isdigit():
            out[k] = int(v)
        elif v in ("True", "False"):
            out[k] = v == "True"
        else:
            try:
                out[k] = float(v)
            except ValueError:
                out[k] = v  # a word, e.g. cross_category=score
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--gate-m", type=float, default=1.0)
    ap.add_argument("--conf", type=float, default=0.25)
    ap.add_argument("--full-decode", action="store_true",
                    help="decode JPEG frames at full size (default: as bag_tool eval does)")
    ap.add_argument("--max-frames", type=int)
    ap.add_argument("--detector", nargs="*", default=[], metavar="ARG=VALUE",
                    help="GroundPlaneDetector arguments, e.g. vru_nms_radius_m=0.5")
    ap.add_argument("--tracker", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="TrackerConfig overrides, e.g. vru_birth_gate_chi2=9.21")
    ap.add_argument("--tag", default="", help="suffix of the output file names")
    a = ap.parse_args(argv)
    det_kw, trk_kw = _overrides(a.detector), _overrides(a.tracker)
    a.out.mkdir(parents=True, exist_ok=True)
    for run in a.runs:
        res = diagnose(run, a.model, a.gate_m, a.conf, not a.full_decode, a.max_frames,
                       det_kw, trk_kw)
        text = tables(res)
        print(text, flush=True)
        tag = run.name + ("_full" if a.full_decode else "") + a.tag
        (a.out / f"{tag}.json").write_text(json.dumps(res, default=float))
        (a.out / f"{tag}.md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
