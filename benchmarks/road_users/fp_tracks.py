"""Where a run's false-positive vehicle tracks come from (issue 17): their life, frame by frame.

RUN is evaluated by :func:`rp.evaluation.offline.run_eval` (the code of ``bag_tool eval``, default
``EvalConfig``, no figures) with the perception of ``bag_tool eval`` (VRU detections down to
``VRU_CONTINUE_SCORE``); the perception also records every frame's detections and tracks. For
each vehicle track with at least ``--min-fp`` false-positive frames in ``OUT/matches.csv`` it
prints, per frame of its life: the track's status, hits, time since its last detection and
speed, and its evaluation verdict (tp / fp / -), the nearest vehicle-category detection (distance,
score, class, length) and the nearest truth vehicle (distance, id). Then a summary: how many of
the false-positive track-frames are coasting (no detection that frame), how many are the first
``n_confirm`` frames, how many have a truth vehicle within 3 m; and over every vehicle track of
the run, the true- and false-positive track-frames that are coasting (what a rule that did not
publish coasting tracks would give up and remove).

    python benchmarks/road_users/fp_tracks.py RUN --model best.pt --out DIR [--min-fp 5]
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

from roadside_perception.calibration import load_calibration
from roadside_perception.detector import GroundPlaneDetector
from roadside_perception.evaluation.offline import EvalConfig, run_eval
from roadside_perception.model.weights import load_checkpoint
from roadside_perception.pipeline import VRU_CONTINUE_SCORE, Perception
from roadside_perception.road_users import category
from roadside_perception.tracking import TrackerConfig, build_tracker


class RecordingPerception(Perception):
    """:class:`Perception` that keeps each frame's detections and tracks (by stamp)."""

    def __init__(self, *a: Any, **kw: Any) -> None:
        super().__init__(*a, **kw)
        self.log: dict[int, tuple[list[Any], list[Any]]] = {}

    def process_detections(self, stamp_ns: int, detections: Any) -> Any:
        out = super().process_detections(stamp_ns, detections)
        self.log[int(stamp_ns)] = (list(self.last_detections), list(self.last_tracks))
        return out


def _vehicle(obj: Any) -> bool:
    return category(getattr(obj, "object_class", None) or "car") == "vehicle"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--min-fp", type=int, default=5, help="false-positive frames of a track")
    a = ap.parse_args(argv)
    cal = load_calibration(a.run / "calibration.yaml")
    det = GroundPlaneDetector(load_checkpoint(a.model), vru_conf_threshold=VRU_CONTINUE_SCORE)
    cfg = TrackerConfig(on_time_backwards="reset")
    perc = RecordingPerception(det, build_tracker(cfg, cal, grid=det.grid),
                               site_id=cal.site_id, sensor_id="fp_tracks",
                               frame_id=cal.frame_id)
    m = run_eval(a.run, a.out, model=a.model, perception=perc, cfg=EvalConfig(figures=False))
    rows = list(csv.DictReader((a.out / "matches.csv").open()))
    verdict = {(int(r["stamp_ns"]), int(r["track_id"])): r["kind"] for r in rows
               if r["track_id"] not in ("", "-1")}
    truth: dict[int, list[tuple[int, float, float]]] = defaultdict(list)
    for r in rows:
        if r["kind"] in ("tp", "fn"):
            truth[int(r["stamp_ns"])].append((int(r["vehicle_id"]), float(r["gt_x_m"]),
                                              float(r["gt_y_m"])))
    fp_frames: dict[int, int] = defaultdict(int)
    for (_, tid), kind in verdict.items():
        fp_frames[tid] += kind == "fp"
    print(f"{a.run.name}: vehicle precision {m['precision']:.3f} recall {m['recall']:.3f}; "
          f"fp track-frames {sum(fp_frames.values())} in {sum(v > 0 for v in fp_frames.values())}"
          f" tracks")
    stamps = sorted(perc.log)
    tot = {"fp": 0, "coasting": 0, "young": 0, "truth3m": 0}
    for tid in sorted(t for t, n in fp_frames.items() if n >= a.min_fp):
        print(f"\ntrack {tid}: {fp_frames[tid]} fp frames")
        for k, s in enumerate(stamps):
            dets, tracks = perc.log[s]
            t = next((t for t in tracks if t.track_id == tid), None)
            if t is None:
                continue
            vd = [d for d in dets if _vehicle(d)]
            near = min(vd, key=lambda d: math.hypot(d.x_m - t.x_m, d.y_m - t.y_m), default=None)
            dd = math.hypot(near.x_m - t.x_m, near.y_m - t.y_m) if near else math.inf
            tv = min(truth.get(s, []), key=lambda v: math.hypot(v[1] - t.x_m, v[2] - t.y_m),
                     default=None)
            dt = math.hypot(tv[1] - t.x_m, tv[2] - t.y_m) if tv else math.inf
            kind = verdict.get((s, tid), "-")
            print(f"  frame {k:4d} {kind:2s} {t.status.value:10s} hits {t.hits:3d} tsu "
                  f"{t.time_since_update_s:4.1f} s v {t.speed_mps:5.1f} m/s at ({t.x_m:6.1f}, "
                  f"{t.y_m:6.1f}) | det {dd:5.1f} m"
                  + (f" s {near.score:.2f} {near.object_class} L {near.length_m:.1f}" if near
                     else "") + f" | truth {dt:5.1f} m" + (f" v{tv[0]}" if tv else ""))
            if kind == "fp":
                tot["fp"] += 1
                tot["coasting"] += t.time_since_update_s > 0
                tot["young"] += t.age <= cfg.n_confirm
                tot["truth3m"] += dt < 3.0
    coast = {"tp": 0, "fp": 0}
    edges = (5, 10, 20, 40)  # the coasting frames by the track's hits so far
    by_hits = {k: [0] * (len(edges) + 1) for k in coast}
    for s in stamps:
        for t in perc.log[s][1]:
            kind = verdict.get((s, t.track_id))
            if kind in coast and t.time_since_update_s > 0:
                coast[kind] += 1
                by_hits[kind][sum(t.hits >= e for e in edges)] += 1
    n_tp = sum(k == "tp" for k in verdict.values())
    print(f"\nall vehicle tracks: {n_tp} tp / {sum(fp_frames.values())} fp track-frames, of "
          f"them coasting {coast['tp']} tp / {coast['fp']} fp")
    names = [f"< {edges[0]}"] + [f"{a}-{b - 1}" for a, b in
                                 zip(edges[:-1], edges[1:], strict=True)] + [f">= {edges[-1]}"]
    print("coasting track-frames by the track's hits: " + ", ".join(
        f"{n}: {by_hits['tp'][i]} tp / {by_hits['fp'][i]} fp" for i, n in enumerate(names)))
    print(f"summary (tracks with >= {a.min_fp} fp frames): {tot['fp']} fp track-frames, "
          f"{tot['coasting']} coasting, {tot['young']} within the first {cfg.n_confirm} frames,"
          f" {tot['truth3m']} with a truth vehicle within 3 m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
