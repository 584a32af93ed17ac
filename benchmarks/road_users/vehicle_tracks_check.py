"""Do a run's pedestrian / cyclist detections change its vehicle tracks? (issue 17)

One pass of the model over RUN's bag; every frame's kept detections go to two trackers of the
same config: one gets all of them, the other the vehicle-category detections only. The vehicle
tracks both publish (position, class, status; track ids differ, the id counter is shared) must
be equal frame by frame: categories never associate and each has its own online R scale. Prints
the first differing frames and exits 1 if any.

    python benchmarks/road_users/vehicle_tracks_check.py RUN --model best.pt [--max-frames N]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from roadside_perception.bag.reader import open_bag
from roadside_perception.calibration import load_calibration
from roadside_perception.detector import GroundPlaneDetector
from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic
from roadside_perception.model.preprocess import preprocess_array
from roadside_perception.model.weights import load_checkpoint
from roadside_perception.pipeline import Perception
from roadside_perception.road_users import category
from roadside_perception.tracking import TrackerConfig, build_tracker


def _vehicles(states: Any) -> list[tuple[Any, ...]]:
    return sorted((round(float(s.x_m), 6), round(float(s.y_m), 6), s.object_class, s.status)
                  for s in states if category(s.object_class or "car") == "vehicle")


def check(run: Path, model: Path, max_frames: int | None) -> tuple[int, int, int, list[str]]:
    """(frames, frames with VRU detections, frames whose vehicle tracks differ, first diffs)."""
    cal = load_calibration(run / "calibration.yaml")
    det = GroundPlaneDetector(load_checkpoint(model))
    percs = [Perception(det, build_tracker(TrackerConfig(on_time_backwards="reset"), cal,
                                           grid=det.grid),
                        site_id=cal.site_id, sensor_id="check", reduced_decode=True)
             for _ in range(2)]
    reader = open_bag(run / "bag")
    src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), max_frames)
    n = with_vru = differ = 0
    diffs: list[str] = []
    for stamps, images in src.images(8, percs[0].jpeg_min_long_side_px):
        x, _ = preprocess_array(images, det.imgsz)
        for s, kept in zip(stamps, det.postprocess(det.predict(x)), strict=True):
            veh = [d for d in kept if category(d.object_class or "car") == "vehicle"]
            with_vru += len(veh) < len(kept)
            a = _vehicles(percs[0].process_detections(s, kept).vehicles)
            b = _vehicles(percs[1].process_detections(s, veh).vehicles)
            if a != b:
                differ += 1
                if len(diffs) < 5:
                    diffs.append(f"frame {n}: with VRUs {a} / vehicles only {b}")
            n += 1
    return n, with_vru, differ, diffs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--max-frames", type=int, default=None)
    args = ap.parse_args(argv)
    bad = 0
    for run in args.runs:
        n, with_vru, differ, diffs = check(run, args.model, args.max_frames)
        print(f"{run.name}: {n} frames, {with_vru} with VRU detections, {differ} with different "
              "vehicle tracks")
        for d in diffs:
            print("  " + d)
        bad += differ > 0
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
