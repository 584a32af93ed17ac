"""Benchmark: offline evaluation throughput vs. bare model inference on the same machine.

Measures, on the same frames and device:

1. bare inference: ``GroundPlaneDetector.detect`` on pre-decoded BGR frames, in batches
   (preprocess + network + decode + NMS), after two warm-up batches in each of its threads at
   once (as the evaluation warms up: ``rp.pipeline.Perception.warm_up``);
2. offline evaluation: ``rp.evaluation.offline.run_eval`` end to end (bag reading, JPEG
   decoding, detector, tracker via ``rp.pipeline.Perception.process_batch``, ground-truth
   alignment and visibility, matching, metrics, outputs; figures off unless ``--figures``),
   including model loading.

Variants, interleaved in each of ``--repeats`` rounds: bare inference one batch at a time on
a session of the default threads, and as the evaluation's plan runs it
(:func:`rp.evaluation.offline.detect_plan`: on onnxruntime, one batch per CPU at once on
single-threaded sessions), on the frames decoded at full size and (``--no-reduced`` leaves it
out) at the reduced JPEG scale the evaluation decodes them at by default
(:func:`rp.image_decode.jpeg_scale_factor`); the evaluation with its plan, decoding at full
size and at the reduced scale (``--old-pipeline``: also with one detection thread, the
pipeline before issue 13). Prints frames/s of each and their ratio to the *best* bare variant
on full-size frames (the detector given the bag's decoded frames): the model pass of the
evaluation (bag reading, decoding in the bounded prefetch thread, batched detection,
tracking) and the evaluation end to end, with the CPU time of the timed part per frame (all
threads, ``time.process_time``) and the cores it kept busy on average (CPU / wall: below the
CPU count, the stages waited or the box was busy with other work); the load average is
printed. Without ``--run`` a synthetic run directory (calibration, two UAV tracks, a bag of
textured 640x480 JPEG frames) is generated in a temporary directory; without ``--model`` an
*untrained* YOLOv5n ground-plane checkpoint is used (throughput only: its detections are
meaningless).
Run from the repository root after ``source env.sh`` (with the workspace built, or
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
from dataclasses import replace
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
                   threads: int | None, workers: int = 1, reduced: bool = False
                   ) -> tuple[float, float]:
    """(frames/s, CPU core-ms a frame) of GroundPlaneDetector.detect on pre-decoded frames,
    batched, after two warm-up batches in each thread at once; ``workers`` batches at once in
    threads on the one session
    (:func:`rp.evaluation.frames.ordered_map`, as the evaluation runs them); ``reduced``: the
    frames decoded at the detector's reduced JPEG scale (as the evaluation decodes them)."""
    from roadside_perception.detector import GroundPlaneDetector
    from roadside_perception.evaluation.frames import ordered_map

    det = GroundPlaneDetector(model, device=device, backend=backend, num_threads=threads)
    reader = open_bag(bag)
    src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), frames)
    side = det.source_long_side_px if reduced else None
    images = [im for _, ims in src.images(batch, side) for im in ims]
    # warm-up as the eval's (rp.pipeline.Perception.warm_up): two batches in each thread at once
    for _ in ordered_map(det.detect, [images[:batch]] * (2 * workers), workers):
        pass
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t, c = time.perf_counter(), time.process_time()
    for _ in ordered_map(det.detect, (images[i:i + batch] for i in range(0, len(images), batch)),
                         workers):
        pass
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return (len(images) / (time.perf_counter() - t),
            (time.process_time() - c) * 1e3 / len(images))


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
    p.add_argument("--no-reduced", dest="reduced", action="store_false",
                   help="leave out the reduced-scale JPEG decode variants")
    p.add_argument("--old-pipeline", action="store_true",
                   help="also the evaluation with one detection thread (before issue 13)")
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
        from roadside_perception.evaluation.offline import detect_plan

        cfg = EvalConfig(batch_size=a.batch_size, max_frames=a.frames, device=a.device,
                         backend=a.backend, num_threads=threads, figures=a.figures)
        workers, plan_threads = detect_plan(cfg)
        # variants, interleaved per repeat: bare inference with one call at a time on a session
        # of the default threads, and as the evaluation's plan runs it (``workers`` calls at
        # once); the evaluation with one detection thread (before) and with its plan
        bare_cfgs = {"1 call, default threads": (1, threads, False)}
        if (workers, plan_threads) != (1, threads):
            bare_cfgs[f"{workers} calls x {plan_threads} thread(s)"] = (workers, plan_threads,
                                                                        False)
        plan = f"{workers} detection thread(s) x {plan_threads or 'default'} thread(s)"
        eval_cfgs = {f"{plan}, full-size decode": replace(cfg, reduced_decode=False)}
        if a.reduced:
            bare_cfgs[f"{workers} calls x {plan_threads} thread(s), frames decoded at the "
                      "reduced scale"] = (workers, plan_threads, True)
            eval_cfgs[f"{plan}, reduced-scale decode (default)"] = cfg
        if a.old_pipeline:
            eval_cfgs["1 detection thread, default threads, full-size decode"] = replace(
                cfg, detect_workers=1, num_threads=threads, reduced_decode=False)
        bare: dict[str, list[float]] = {k: [] for k in bare_cfgs}
        cpu: dict[str, list[float]] = {}  # CPU core-ms a frame, per table row
        passes: dict[str, list[float]] = {k: [] for k in eval_cfgs}
        totals: dict[str, list[float]] = {k: [] for k in eval_cfgs}
        for k in range(a.repeats):  # interleaved: bare, bare, eval, eval, bare, ...
            for name, (w, t, red) in bare_cfgs.items():
                fps, cms = bare_inference(model, inp.bag, a.frames, a.batch_size, a.device,
                                          a.backend, t, w, red)
                bare[name].append(fps)
                cpu.setdefault(f"bare ({name})", []).append(cms)
                lines.append(f"  repeat {k}: bare ({name}) {bare[name][-1]:.2f} frames/s "
                             f"(load {os.getloadavg()[0]:.2f})")
                print(lines[-1], flush=True)
            for name, c in eval_cfgs.items():
                t0 = time.perf_counter()
                m = run_eval(run, Path(tmp) / f"eval{k}_{len(passes[name])}", model=model,
                             cfg=c, progress=None)
                wall = time.perf_counter() - t0
                passes[name].append(m["timing"]["model_pass_frames_per_s"])
                cpu.setdefault(f"eval model pass, read + decode + detect + track ({name})",
                               []).append(m["timing"]["model_pass_cpu_s"] * 1e3 / m["frames"])
                totals[name].append(m["frames"] / wall)
                lines.append(f"  repeat {k}: eval ({name}) model pass {passes[name][-1]:.2f} "
                             f"frames/s, end to end {totals[name][-1]:.2f} frames/s (wall "
                             f"{wall:.2f} s incl. model load {m['timing']['model_load_s']:.2f} s"
                             f" and outputs; load {os.getloadavg()[0]:.2f})")
                print(lines[-1], flush=True)
    dev = torch.cuda.get_device_name() if a.device.startswith("cuda") else "cpu"
    med = {f"bare ({n})": float(np.median(v)) for n, v in bare.items()}
    full = {n: v for n, v in med.items() if "reduced" not in n}
    best_name = max(full, key=full.__getitem__)  # the detector on the bag's decoded frames
    best = med[best_name]
    model_name = a.model or "untrained yolov5n"
    lines.append(f"device {dev}, backend {a.backend}, threads {a.threads or 'default'}, "
                 f"{m['frames']} frames, batch {a.batch_size}, model {model_name}, figures "
                 f"{'on' if a.figures else 'off'}; medians of {a.repeats} interleaved repeats; "
                 f"ratios against the best bare on full-size frames ({best_name}):")
    red = [v for n, v in med.items() if "reduced" in n]
    ref = {"x best bare": best} | ({"x bare on reduced frames": red[0]} if red else {})
    lines.append("| variant | frames/s | " + " | ".join(ref) + " | CPU core-ms / frame | "
                 "cores busy |")
    lines.append("|---|---|" + "---|" * len(ref) + "---|---|")
    rows = list(med.items())
    for n in eval_cfgs:
        rows.append((f"eval model pass, read + decode + detect + track ({n})",
                     float(np.median(passes[n]))))
        rows.append((f"eval end to end ({n})", float(np.median(totals[n]))))
    for n, v in rows:
        c = float(np.median(cpu[n])) if n in cpu else None
        extra = " - | - |" if c is None else f" {c:.2f} | {c * v / 1e3:.2f} |"
        lines.append(f"| {n} | {v:.2f} | " + " | ".join(f"{v / r:.2f}" for r in ref.values())
                     + " |" + extra)
    lines.append(f"# load average (1 min) after: {os.getloadavg()[0]:.2f}")
    print("\n".join(x for x in lines if not x.startswith("  repeat")))
    if a.out:
        with open(a.out, "a") as f:
            f.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
