"""Benchmark: offline evaluation throughput vs. bare model inference on the same machine.

Measures, on the same frames and device:

1. bare inference: ``GroundPlaneDetector.detect`` on pre-decoded BGR frames, in batches
   (preprocess + network + decode + NMS), after one warm-up batch;
2. offline evaluation: ``rp.evaluation.offline.run_eval`` end to end (bag reading, JPEG
   decoding, detector, tracker via ``rp.pipeline.Perception.process_batch``, ground-truth
   alignment and visibility, matching, metrics, outputs; figures off unless ``--figures``),
   including model loading.

Prints frames/s of both and their ratios (eval / bare): the model pass of the evaluation
(bag reading, decoding in the bounded prefetch thread, batched detection, tracking) and the
evaluation end to end. Bare and eval runs alternate (``--repeats`` pairs); the load average is
printed. Without ``--run`` a synthetic run
directory (calibration, two UAV tracks, a bag of textured 640x480 JPEG frames) is generated in
a temporary directory; without ``--model`` an *untrained* YOLOv5n ground-plane checkpoint is
used (throughput only: its detections are meaningless). Run from the repository root after
``source env.sh`` (with the workspace built, or
``PYTHONPATH=ros2_ws/src/roadside_perception:ros2_ws/src/roadside_msgs_py``)::

    python benchmarks/bench_eval.py --run bags/sample --model models/default.pt --frames 60
    python benchmarks/bench_eval.py --run runs/s1_r5 --model models/best.pt --device cuda
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import yaml
from roadside_perception.bag.reader import open_bag
from roadside_perception.bag.writer import BagWriter, compressed_image
from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic
from roadside_perception.evaluation.offline import EvalConfig, resolve_inputs, run_eval
from roadside_perception.geometry import CameraPose

T0 = 1_700_000_000_000_000_000


def synth_run(d: Path, frames: int, fps: int = 10) -> Path:
    """A self-contained run directory (see the module docstring)."""
    d.mkdir(parents=True, exist_ok=True)
    K = [[400.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]]
    pose = CameraPose.from_look_at([0.0, -30.0, 12.0], [0.0, 5.0, 0.0])
    cal = {"format": "roadside-calibration", "version": 1, "site_id": "bench",
           "camera": {"model": "pinhole", "width": 640, "height": 480, "K": K, "dist": []},
           "pose": {"position_m": pose.position_m.tolist(),
                    "R_world_cam": pose.R_world_cam.tolist()},
           "homography": {"H_ground_to_cam": pose.H_ground_to_cam(np.array(K)).tolist()},
           "grid": {"x_min_m": -32, "x_max_m": 32, "y_min_m": -32, "y_max_m": 32}}
    (d / "calibration.yaml").write_text(yaml.safe_dump(cal))
    dur = frames / fps + 2.0
    rows = ["t_s,vehicle_id,x_m,y_m,yaw_rad,width_m,length_m"]
    for i in range(int(dur * 60)):
        t = i / 60
        rows.append(f"{t:.6f},1,{-20 + 4 * t:.4f},2.0,0.0,1.8,4.5")
        rows.append(f"{t:.6f},2,3.0,{25 - 3 * t:.4f},{-math.pi / 2:.6f},2.0,5.0")
    (d / "uav_tracks.csv").write_text("\n".join(rows) + "\n")
    (d / "run.json").write_text(json.dumps({"uav_t0_stamp_ns": T0 - 1_000_000_000, "fps": fps}))
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8), (0, 0), 3)
    with BagWriter(d / "bag", overwrite=True) as bag:
        for i in range(frames):
            img = np.roll(base, 4 * i, axis=1)
            jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
            s = T0 + i * 1_000_000_000 // fps
            bag.write("/camera/image_raw/compressed", s, compressed_image(s, "roadside_camera",
                                                                          jpg))
    return d


def untrained_checkpoint(path: Path, imgsz: int, grid: dict[str, float]) -> Path:
    from roadside_perception.model.heads import HeadConfig
    from roadside_perception.model.weights import save_checkpoint
    from roadside_perception.model.yolo import build_model

    torch.manual_seed(0)
    return save_checkpoint(path, build_model("n", HeadConfig()), imgsz=imgsz, grid=grid)


def bare_inference(model: Path, bag: Path, frames: int, batch: int, device: str, backend: str,
                   threads: int | None) -> float:
    """frames/s of GroundPlaneDetector.detect on pre-decoded frames, batched, after a warm-up
    batch (same backend and threads as the evaluation)."""
    from roadside_perception.detector import GroundPlaneDetector

    det = GroundPlaneDetector(model, device=device, backend=backend, num_threads=threads)
    reader = open_bag(bag)
    src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), frames)
    images = [im for _, ims in src.images(batch) for im in ims]
    det.detect(images[:batch])  # warm-up
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t = time.perf_counter()
    for i in range(0, len(images), batch):
        det.detect(images[i:i + batch])
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return len(images) / (time.perf_counter() - t)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", type=Path, help="synthetic run directory (default: generate one)")
    p.add_argument("--model", type=Path, help="checkpoint (default: untrained YOLOv5n)")
    p.add_argument("--frames", type=int, default=48)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--imgsz", type=int, default=640, help="for the untrained checkpoint")
    p.add_argument("--device", default="cpu")
    p.add_argument("--backend", default="auto", choices=["auto", "torch", "onnxruntime"])
    p.add_argument("--threads", type=int, default=0, help="inference threads (0: default)")
    p.add_argument("--repeats", type=int, default=2, help="interleaved bare/eval pairs")
    p.add_argument("--figures", action="store_true", help="include figure rendering")
    p.add_argument("--out", type=Path, help="append the result lines to this file")
    a = p.parse_args(argv)
    threads = a.threads or None
    lines = [f"# load average (1 min) before: {os.getloadavg()[0]:.2f}"]
    print(lines[-1], flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        run = a.run or synth_run(Path(tmp) / "run", a.frames)
        inp = resolve_inputs(run, None, None, None)
        grid = yaml.safe_load(inp.calibration.read_text())["grid"]
        if a.model:  # a copy: the ONNX cache of the first start lands in tmp, not beside it
            model = Path(tmp) / a.model.name
            shutil.copyfile(a.model, model)
        else:
            model = untrained_checkpoint(Path(tmp) / "untrained.pt", a.imgsz, grid)
        from roadside_perception.detector import GroundPlaneDetector

        GroundPlaneDetector(model, device=a.device, backend=a.backend)  # fill the ONNX cache
        cfg = EvalConfig(batch_size=a.batch_size, max_frames=a.frames, device=a.device,
                         backend=a.backend, num_threads=threads, figures=a.figures)
        bare, passes, totals = [], [], []
        for k in range(a.repeats):  # interleaved: bare, eval, bare, eval, ...
            bare.append(bare_inference(model, inp.bag, a.frames, a.batch_size, a.device,
                                       a.backend, threads))
            t = time.perf_counter()
            m = run_eval(run, Path(tmp) / f"eval{k}", model=model, cfg=cfg, progress=None)
            wall = time.perf_counter() - t
            passes.append(m["timing"]["model_pass_frames_per_s"])
            totals.append(m["frames"] / wall)
            lines.append(f"  pair {k}: bare {bare[-1]:.2f} frames/s, eval model pass "
                         f"{passes[-1]:.2f} frames/s, eval end to end {totals[-1]:.2f} frames/s "
                         f"(wall {wall:.2f} s incl. model load {m['timing']['model_load_s']:.2f}"
                         f" s and outputs; load {os.getloadavg()[0]:.2f})")
            print(lines[-1], flush=True)
    b, mp, tot = float(np.median(bare)), float(np.median(passes)), float(np.median(totals))
    dev = torch.cuda.get_device_name() if a.device.startswith("cuda") else "cpu"
    lines.append(
        f"device {dev}, backend {a.backend}, threads {a.threads or 'default'}, {m['frames']} "
        f"frames, batch {a.batch_size}, model {a.model or 'untrained yolov5n'}, figures "
        f"{'on' if a.figures else 'off'}: bare batched inference {b:.2f} frames/s, eval model "
        f"pass (read + decode + detect + track) {mp:.2f} frames/s = {mp / b:.2f}x bare, eval "
        f"end to end {tot:.2f} frames/s = {tot / b:.2f}x bare (medians of {a.repeats} "
        f"interleaved pairs)")
    lines.append(f"# load average (1 min) after: {os.getloadavg()[0]:.2f}")
    print("\n".join(lines[-2:]))
    if a.out:
        with open(a.out, "a") as f:
            f.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
