"""What template matching's view of a frame costs in uav_extract at 1920x1080: the flat-ground
match image (``TemplateTracker.match_image``: vehicle hulls, the background divided out where
the ground or a shadow shows, the hull's edge unmixed) against the one it replaced (the
background's fine structure, its 8 px Gaussian blur subtracted, taken out outside the mask grown
by 2 px), interleaved on the same frames, with the per-frame foreground (``segment``) beside them
for scale. Frames: a rendered 1080p hover video (``bench_uav_extract.py --part hd`` with
``BENCH_UAV_KEEP_VIDEO=1``), its clean plate as background (the hover's few-pixel shift makes
more foreground than a stabilised frame would: an upper bound).

  python benchmarks/bench_uav_match_image.py /tmp/bench_uav/hd_traffic_60s_60hz/video
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import cv2
import numpy as np
from roadside_perception.ground_truth.extraction.vehicles import (
    ExtractConfig,
    TemplateTracker,
    segment,
)


def fine_structure_image(img: np.ndarray, mask: np.ndarray, bg_fine: np.ndarray,
                         grow: np.ndarray) -> np.ndarray:
    """The replaced match image (main before the flat ground), for the comparison."""
    ground = cv2.dilate(mask, grow) == 0
    out = img.astype(np.float32)
    out[ground] -= bg_fine[ground]
    return np.clip(out, 0, 255).astype(np.uint8)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("video_dir", type=Path)
    p.add_argument("--first", type=int, default=600)
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    bg = cv2.imread(str(a.video_dir / "clean_plate.png"))
    cap = cv2.VideoCapture(str(a.video_dir / "video.avi"))
    cap.set(cv2.CAP_PROP_POS_FRAMES, a.first)
    frames = [cap.read()[1] for _ in range(a.frames)]
    cfg = ExtractConfig()
    tk = TemplateTracker(cfg, bg)
    tk.shadow_k = 0.6
    bg_fine = bg.astype(np.float32) - cv2.GaussianBlur(bg, (0, 0), 8.0).astype(np.float32)
    grow = np.ones((5, 5), np.uint8)
    masks = [segment(f, bg, None, cfg, tk.shadow_k)[0] for f in frames]
    t = {"segment": [], "fine-structure (old)": [], "flat ground (new)": []}
    for _ in range(a.repeats):
        for f, m in zip(frames, masks, strict=True):
            t0 = time.perf_counter()
            segment(f, bg, None, cfg, tk.shadow_k)
            t1 = time.perf_counter()
            fine_structure_image(f, m, bg_fine, grow)
            t2 = time.perf_counter()
            tk.match_image(f, m)
            t3 = time.perf_counter()
            t["segment"].append(t1 - t0)
            t["fine-structure (old)"].append(t2 - t1)
            t["flat ground (new)"].append(t3 - t2)
    load = os.getloadavg()
    h, w = bg.shape[:2]
    print(f"# bench_uav_match_image: {w}x{h}, frames {a.first}..{a.first + a.frames - 1} x "
          f"{a.repeats}, interleaved (load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} "
          f"on {os.cpu_count()} cores)")
    print(f"foreground pixels per frame: {np.mean([(m > 0).mean() for m in masks]) * 100:.1f} %")
    for k, v in t.items():
        print(f"{k:<22} median {np.median(v) * 1e3:7.1f} ms/frame  (p90 "
              f"{np.percentile(v, 90) * 1e3:7.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
