"""Detector recall by distance from the camera and by ground sampling distance (site twin).

Why recall falls at a site: a label 50 m from a 6.5 m pole is a few pixels tall, and one pixel
of the model's input there spans more ground along the viewing ray than the 1 m gate. This
script runs a checkpoint over one split of a dataset, matches detections to vehicle labels
(the same matcher as evaluate_model), and prints recall within 1 m and 2 m per range bin with
the bin's median ground sampling distance along the ray: metres of ground per pixel of the
model's input (imgsz), from the dataset's calibration (a point moved 1 m away from the camera
along the ground, both projected). Usage (repository root, ``source env.sh``):

  python benchmarks/twin/recall_by_range.py --model runs/ho_c2/best.pt --data data/ho_dataset \
      --split test_in --out benchmarks/twin/recall_by_range_heldout_c.md
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from roadside_perception.calibration.site import Calibration
from roadside_perception.detector import GroundPlaneDetector
from roadside_perception.evaluation import detection as D
from roadside_perception.evaluation.matching import match_frame
from roadside_perception.geometry import GridBounds
from roadside_perception.model.data import load_manifest
from roadside_perception.model.weights import load_checkpoint

BINS_M = (0, 15, 25, 35, 45, 60, 200)


def ground_sampling_m(cal: Calibration, xy: np.ndarray, scale: float) -> np.ndarray:
    """Metres of ground per input pixel along the ray from the camera through each point."""
    cam = np.asarray(cal.to_dict()["pose"]["position_m"][:2], dtype=np.float64)
    d = xy - cam
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    a = cal.ground_to_pixel(xy, strict=False)
    b = cal.ground_to_pixel(xy + u, strict=False)
    px = np.linalg.norm(b - a, axis=1) * scale
    return 1.0 / np.maximum(px, 1e-9)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, type=Path)
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--split", default="test_in")
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args()
    det = GroundPlaneDetector(load_checkpoint(args.model), device="cpu", conf_threshold=0.25)
    man = load_manifest(args.data)
    grid = GridBounds(**man.grid)
    cal = Calibration.from_dict(man.calibration, source=str(args.data / "manifest.json"))
    cam = np.asarray(man.calibration["pose"]["position_m"][:2], dtype=np.float64)
    scale = det.imgsz / max(int(man.calibration["camera"]["width"]),
                            int(man.calibration["camera"]["height"]))
    rows = []
    items = man.split([args.split])
    for k in range(0, len(items), 8):
        chunk = items[k:k + 8]
        for it, d in zip(chunk, det.detect([D._load_image(man.root, it) for it in chunk]),
                         strict=True):
            lab, _, cls = D._load_labels(man.root, it, grid, man.size_norm_m)
            veh = np.array([not D._is_vru(c) for c in cls], dtype=bool)
            lab = lab[veh]
            dv = D._det_array([x for x in d if not D._is_vru(getattr(x, "object_class", None))])
            hits = []
            for gate in (1.0, 2.0):
                h = np.zeros(len(lab), dtype=bool)
                for _, j in match_frame(D._objects(dv), D._objects(lab), gate_m=gate).pairs:
                    h[j] = True
                hits.append(h)
            rng = np.hypot(lab[:, 0] - cam[0], lab[:, 1] - cam[1])
            gsd = ground_sampling_m(cal, lab[:, :2], scale) if len(lab) else np.zeros(0)
            rows += list(zip(rng, gsd, hits[0], hits[1], strict=True))
        print(f"\r{min(k + 8, len(items))}/{len(items)} images", end="", file=sys.stderr)
    print(file=sys.stderr)
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    lines = [f"Model `{args.model}`, dataset `{args.data}` split `{args.split}`: {len(a)} vehicle "
             f"labels, recall@1m {a[:, 2].mean():.3f}, @2m {a[:, 3].mean():.3f} (model input "
             f"{det.imgsz} px, camera at {cam.tolist()}, "
             f"{man.calibration['pose']['position_m'][2]} m high).", "",
             "| range from camera m | labels | share | ground per input pixel along the ray "
             "(median) m | recall@1m | recall@2m |", "|---|---|---|---|---|---|"]
    for lo, hi in zip(BINS_M[:-1], BINS_M[1:], strict=True):
        s = (a[:, 0] >= lo) & (a[:, 0] < hi)
        if s.any():
            lines.append(f"| {lo}-{hi} | {int(s.sum())} | {s.mean():.2f} | "
                         f"{np.median(a[s, 1]):.2f} | {a[s, 2].mean():.3f} | "
                         f"{a[s, 3].mean():.3f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
