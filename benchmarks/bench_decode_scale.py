"""Benchmark (accuracy): JPEG frames decoded at the reduced DCT scale vs at full size.

``rp.image_decode.jpeg_scale_factor`` lets the node and ``bag_tool eval`` decode a 640x480
JPEG straight at 320x240 for the 320 model (libjpeg-turbo's scaled inverse DCT) instead of
decoding it whole and shrinking it in the letterbox (``cv2.INTER_AREA``). That changes pixels,
so per run directory this prints:

1. the canvases' pixel difference (the letterboxed network input, both ways);
2. the detector alone on both (conf 0.05): detections per score threshold, and for each
   detection >= 0.25 its nearest counterpart within 1 m: score and position differences;
3. ``run_eval`` (detector + tracker + matching, exactly ``bag_tool eval``) with the full and
   the reduced decode and, as controls, with two other full-size decoder settings of the same
   libjpeg-turbo (``fastdct``: the fast integer IDCT; ``fastupsample``: no fancy chroma
   upsampling), which perturb the pixels about as much: how far the *tracked* figures move
   for any change of a gray level or so.

Run from the repository root after ``source env.sh`` (held-out runs from ``synth``)::

    python benchmarks/bench_decode_scale.py bags/sample bags/turns data/runs/s1_r5 ...
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import roadside_perception.image_decode as image_decode
from roadside_perception.bag.reader import open_bag
from roadside_perception.detector import GroundPlaneDetector
from roadside_perception.evaluation.frames import IMAGE_TYPES, decode_image, find_topic
from roadside_perception.evaluation.offline import EvalConfig, run_eval
from roadside_perception.model.preprocess import letterbox, to_rgb

FIGURES = ("precision", "recall", "position_error_m.median", "position_error_m.p95",
           "speed_error_mps.median", "id_switches", "detector.precision", "detector.recall",
           "detector.position_error_m.median", "detector.yaw_error_deg.median")


@contextlib.contextmanager
def decoder_option(**kw: Any) -> Iterator[None]:
    """simplejpeg.decode_jpeg with extra keyword options, inside rp.image_decode."""
    orig = image_decode.simplejpeg.decode_jpeg
    image_decode.simplejpeg.decode_jpeg = lambda *a, **k: orig(*a, **kw, **k)
    try:
        yield
    finally:
        image_decode.simplejpeg.decode_jpeg = orig


def get(m: dict[str, Any], path: str) -> float:
    for p in path.split("."):
        m = m[p]
    return float(m)  # type: ignore[arg-type]


def detector_part(run: Path, model: Path) -> None:
    det = GroundPlaneDetector(model, num_threads=1, conf_threshold=0.05)
    reader = open_bag(run / "bag")
    topic = find_topic(reader, None, IMAGE_TYPES, "image").topic
    msgs = list(reader.messages([topic]))
    full = [decode_image(m.msg, m.msgtype) for m in msgs]
    red = [decode_image(m.msg, m.msgtype, det.source_long_side_px) for m in msgs]
    a = np.stack([letterbox(to_rgb(i), det.imgsz)[0] for i in full]).astype(int)
    b = np.stack([letterbox(to_rgb(i), det.imgsz)[0] for i in red]).astype(int)
    d = np.abs(a - b)
    print(f"  frames {full[0].shape[1]}x{full[0].shape[0]} -> {red[0].shape[1]}x"
          f"{red[0].shape[0]}; canvas |diff| mean {d.mean():.2f}, p99 "
          f"{np.percentile(d, 99):.0f}, max {d.max()} gray levels")
    da = [x for i in range(0, len(full), 8) for x in det.detect(full[i:i + 8])]
    db = [x for i in range(0, len(red), 8) for x in det.detect(red[i:i + 8])]
    sa = np.array([x.score for f in da for x in f])
    sb = np.array([x.score for f in db for x in f])
    print("  detections >= 0.10 / 0.25 / 0.40: full " + " / ".join(
        str(int(np.sum(sa >= t))) for t in (0.1, 0.25, 0.4)) + ", reduced " + " / ".join(
        str(int(np.sum(sb >= t))) for t in (0.1, 0.25, 0.4)))
    ds, dp = [], []
    for fa, fb in zip(da, db, strict=True):
        for x in fa:
            if x.score < 0.25 or not fb:
                continue
            y = min(fb, key=lambda y, x=x: (y.x_m - x.x_m) ** 2 + (y.y_m - x.y_m) ** 2)
            dist = float(np.hypot(y.x_m - x.x_m, y.y_m - x.y_m))
            if dist < 1.0:
                ds.append(y.score - x.score)
                dp.append(dist)
    print(f"  matched detections: score difference mean {np.mean(ds):+.4f} sd "
          f"{np.std(ds):.4f}; position difference median {np.median(dp):.3f} m, p95 "
          f"{np.percentile(dp, 95):.3f} m")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", type=Path, nargs="+", help="run directories")
    p.add_argument("--model", type=Path, default=Path("models/default.pt"))
    a = p.parse_args(argv)
    print(f"# load average (1 min) before: {os.getloadavg()[0]:.2f}")
    variants: dict[str, tuple[bool, dict[str, Any]]] = {
        "full": (False, {}), "reduced (default)": (True, {}),
        "full, fastdct (control)": (False, {"fastdct": True}),
        "full, fastupsample (control)": (False, {"fastupsample": True})}
    for run in a.runs:
        print(f"{run}:", flush=True)
        detector_part(run, a.model)
        print("  | decode | " + " | ".join(FIGURES) + " |")
        print("  |---|" + "---|" * len(FIGURES))
        for name, (reduced, kw) in variants.items():
            with decoder_option(**kw), tempfile.TemporaryDirectory() as d:
                m = run_eval(run, Path(d), model=a.model,
                             cfg=EvalConfig(figures=False, reduced_decode=reduced))
            print(f"  | {name} | " + " | ".join(f"{get(m, f):.4f}" for f in FIGURES) + " |",
                  flush=True)
    print(f"# load average (1 min) after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
