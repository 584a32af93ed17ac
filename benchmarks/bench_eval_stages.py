"""Benchmark: CPU cost per frame of each stage of ``bag_tool eval``'s model pass, one at a time.

The budget behind ``bench_eval.py``'s ratio: on a CPU-bound box the evaluation's frames/s is
the cores divided by the CPU time a frame costs in *all* its stages, so every core-ms spent
outside the model counts against "as fast as the model". Each stage runs alone on the same
frames (``time.process_time``: CPU of every thread of the process, so OpenCV's and
onnxruntime's pools are in; a single-threaded session, as the evaluation's plan runs it),
interleaved over ``--repeats`` rounds; medians in core-ms per frame:

- read: the bag's messages (mcap, deserialised);
- decode: JPEG -> BGR at full size and at the reduced DCT scale the evaluation uses
  (:func:`rp.image_decode.jpeg_scale_factor`);
- preprocess: letterbox + float NCHW of the full-size and of the reduced frames (the bare
  detector's own first step);
- inference (onnxruntime, batch ``--batch-size``) and postprocess (decode, NMS);
- tracking + message: :meth:`rp.pipeline.Perception.process_detections` on the detections.

Run from the repository root after ``source env.sh``::

    python benchmarks/bench_eval_stages.py --run /tmp/w13/s1_r5 --model models/default.pt
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from roadside_perception.bag.reader import open_bag
from roadside_perception.calibration import load_calibration
from roadside_perception.evaluation.frames import IMAGE_TYPES, decode_image, find_topic
from roadside_perception.evaluation.offline import resolve_inputs
from roadside_perception.model.preprocess import preprocess_array
from roadside_perception.pipeline import build_perception


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", type=Path, required=True, help="synthetic run directory")
    p.add_argument("--model", type=Path, default=Path("models/default.pt"))
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    print(f"# load average (1 min) before: {os.getloadavg()[0]:.2f}", flush=True)
    inp = resolve_inputs(a.run, None, None, None)
    cal = load_calibration(inp.calibration)
    perc = build_perception(a.model, site_id=cal.site_id, sensor_id="bench",
                            frame_id=cal.frame_id, calibration=cal, num_threads=1)
    det, side = perc.detector, perc.jpeg_min_long_side_px
    reader = open_bag(inp.bag)
    topic = find_topic(reader, None, IMAGE_TYPES, "image").topic

    def read() -> list:
        return [m for _, m in zip(range(a.frames), reader.messages([topic]), strict=False)]

    msgs = read()
    n, b = len(msgs), a.batch_size
    full = [decode_image(m.msg, m.msgtype) for m in msgs]
    reduced = [decode_image(m.msg, m.msgtype, side) for m in msgs]
    xs = [preprocess_array(full[i:i + b], det.imgsz)[0] for i in range(0, n, b)]
    preds = [det.predict(x) for x in xs]
    dets = [d for pr in preds for d in det.postprocess(pr)]
    stamps = [m.msg.header.stamp.sec * 1_000_000_000 + m.msg.header.stamp.nanosec for m in msgs]

    def track() -> None:
        perc.tracker.reset()
        for s, d in zip(stamps, dets, strict=True):
            perc.process_detections(s, d)

    stages: dict[str, Callable[[], object]] = {
        "read (bag messages)": read,
        "decode, full size": lambda: [decode_image(m.msg, m.msgtype) for m in msgs],
        f"decode, reduced (longer side >= {side})":
            lambda: [decode_image(m.msg, m.msgtype, side) for m in msgs],
        "preprocess, full-size frames": lambda: [preprocess_array(full[i:i + b], det.imgsz)
                                                 for i in range(0, n, b)],
        "preprocess, reduced frames": lambda: [preprocess_array(reduced[i:i + b], det.imgsz)
                                               for i in range(0, n, b)],
        "inference (onnxruntime, 1 thread)": lambda: [det.predict(x) for x in xs],
        "postprocess (decode + NMS)": lambda: [det.postprocess(pr) for pr in preds],
        "tracking + message": track,
    }
    cost: dict[str, list[float]] = {k: [] for k in stages}
    for _ in range(a.repeats):
        for name, fn in stages.items():
            t0 = time.process_time()
            fn()
            cost[name].append((time.process_time() - t0) * 1e3 / n)
    print(f"{n} frames of {a.run} ({full[0].shape[1]}x{full[0].shape[0]}; reduced "
          f"{reduced[0].shape[1]}x{reduced[0].shape[0]}), model {a.model} imgsz {det.imgsz}, "
          f"batch {b}; median of {a.repeats} interleaved rounds")
    print("| stage | core-ms / frame | rounds |")
    print("|---|---|---|")
    for name, v in cost.items():
        print(f"| {name} | {np.median(v):.3f} | {' '.join(f'{x:.3f}' for x in v)} |")
    print(f"# load average (1 min) after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
