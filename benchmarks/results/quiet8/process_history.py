"""Issue 13, quiet8: does a process's history make bare batched detection (or the eval) cheaper?

One interpreter runs the passes named by SEQ in order, each over s1_r5's 200 frames, printing
frames/s, CPU core-ms a frame (all threads) and minor page faults a frame of the timed part:

  b  bare: a new GroundPlaneDetector (1 thread) + 2 batches of 8 at once (the eval's plan),
     frames decoded beforehand at full size, warmed up as the eval is (two batches in each of
     its threads at once: rp.pipeline.Perception.warm_up; bench_eval.py's best bare)
  o  b with one warm-up batch (bench_eval.py's bare of quiet7)
  B  bare as bench_eval.py runs first: one batch at a time on a session of the default threads
  d  bare on the detector of the previous b (no new session)
  e  run_eval's model pass (default config, figures off; bench_eval.py's default eval row)

Run from the repository root after ``source env.sh``:
    python benchmarks/results/quiet8/process_history.py bbb
"""

import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

from roadside_perception.bag.reader import open_bag
from roadside_perception.detector import GroundPlaneDetector
from roadside_perception.evaluation import offline
from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic, ordered_map

RUN, FRAMES, BATCH = Path(os.environ.get("RUN", "/tmp/w13/s1_r5")), 200, 8


def minflt() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def bare(model: Path, workers: int, threads: int | None, det=None, warm: int | None = None):
    det = det or GroundPlaneDetector(model, num_threads=threads)
    reader = open_bag(RUN / "bag")
    src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), FRAMES)
    images = [im for _, ims in src.images(BATCH) for im in ims]
    warm = workers if warm is None else warm
    for _ in ordered_map(det.detect, [images[:BATCH]] * (2 * warm if warm > 1 else 1), warm):
        pass
    f0, t0, c0 = minflt(), time.perf_counter(), time.process_time()
    for _ in ordered_map(det.detect, (images[i:i + BATCH] for i in range(0, len(images), BATCH)),
                         workers):
        pass
    w, c, n = time.perf_counter() - t0, time.process_time() - c0, len(images)
    return det, (n / w, c * 1e3 / n, (minflt() - f0) / n)


def main(seq: str) -> None:
    tmp = Path(tempfile.mkdtemp(dir=Path(__file__).resolve().parents[2]))
    try:
        model = tmp / "default.pt"
        shutil.copyfile("models/default.pt", model)
        GroundPlaneDetector(model)  # ONNX cache
        cfg = offline.EvalConfig(batch_size=BATCH, max_frames=FRAMES, figures=False)
        workers, threads = offline.detect_plan(cfg)
        predict, faults = offline._predict, {}

        def timed(*a, **k):
            f0 = minflt()
            try:
                return predict(*a, **k)
            finally:
                faults["n"] = minflt() - f0

        offline._predict = timed
        det = None
        for k, v in enumerate(seq):
            if v == "e":
                m = offline.run_eval(RUN, tmp / f"e{k}", model=model, cfg=cfg, progress=None)
                t = m["timing"]
                r = (t["model_pass_frames_per_s"], t["model_pass_cpu_s"] * 1e3 / m["frames"],
                     faults["n"] / m["frames"])
            elif v == "B":
                _, r = bare(model, 1, None)
            else:
                det, r = bare(model, workers, threads, det if v == "d" else None,
                              1 if v == "o" else None)
            print(f"{seq} pass {k} {v}: {r[0]:.1f} frames/s, {r[1]:.2f} core-ms/frame, "
                  f"{r[2]:.0f} minflt/frame, load {os.getloadavg()[0]:.2f}", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main(sys.argv[1])
