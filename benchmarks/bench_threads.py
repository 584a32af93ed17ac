"""Thread settings of the CPU inference path: onnxruntime intra-op threads x pool spinning, and
OpenCV's thread pool, on the bundled model (or ``--model``) and a real frame of ``bags/sample``.

Per variant: median wall ms of ``GroundPlaneDetector.detect`` on one frame (preprocess + network +
decode + NMS) and the median *CPU* ms the process spent per frame (``time.process_time``: what a
frame costs the machine, i.e. what other cameras/nodes cannot use). A spinning pool shows as CPU
well above wall x busy threads. Variants run interleaved, round-robin, so that load changes on a
shared machine hit them alike; the 1-minute load average is printed before and after. Also
measures a 'busy neighbour' case: the same with a second Python thread doing numpy work (the
node's executor/publisher stand-in), where oversubscription shows as a slower detect.

    python benchmarks/bench_threads.py --repeats 40
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import onnxruntime
from roadside_perception.bag.reader import open_bag
from roadside_perception.detector import GroundPlaneDetector
from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic

ROOT = Path(__file__).resolve().parents[1]


def frame(bag: Path) -> np.ndarray:
    reader = open_bag(bag)
    src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), 1)
    return next(iter(src.images(1)))[1][0]


def neighbour(stop: threading.Event) -> None:
    """A 50 % duty-cycle Python/numpy load (~ an executor thread building messages)."""
    a = np.random.default_rng(0).random((200, 200))
    while not stop.is_set():
        t = time.perf_counter()
        while time.perf_counter() - t < 0.005:
            a = np.sin(a)
        time.sleep(0.005)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, default=ROOT / "models" / "default.pt")
    p.add_argument("--bag", type=Path, default=ROOT / "bags" / "sample" / "bag")
    p.add_argument("--repeats", type=int, default=40)
    p.add_argument("--threads", type=int, nargs="+", default=[0, 1, 2],
                   help="intra-op threads; 0 = onnxruntime's own default")
    p.add_argument("--cv2-threads", type=int, nargs="+", default=[os.cpu_count() or 1],
                   help="OpenCV pool sizes to compare (e.g. 1 2)")
    a = p.parse_args(argv)
    img = frame(a.bag)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / a.model.name
        shutil.copyfile(a.model, ckpt)
        variants: list[tuple[str, GroundPlaneDetector, int]] = []
        for n in a.threads:
            for spin in (True, False):
                det = GroundPlaneDetector(ckpt, backend="onnxruntime", num_threads=n)
                if spin:  # rebuild the session with spinning on (the onnxruntime default)
                    from roadside_perception.model.export import ort_session

                    path = det.onnx_source.split(":", 1)[1]
                    det._session = ort_session(path, n, spinning=True)
                elif n == 0:  # onnxruntime's own default (the project default is explicit)
                    from roadside_perception.model.export import ort_session

                    det._session = ort_session(det.onnx_source.split(":", 1)[1], 0)
                for cvn in a.cv2_threads:
                    label = "ort-default" if n == 0 else str(n)
                    variants.append((f"ort threads={label} spin={'on ' if spin else 'off'} "
                                     f"cv2={cvn}", det, cvn))
        print(f"# bench_threads: onnxruntime {onnxruntime.__version__}, opencv {cv2.__version__}"
              f", {os.cpu_count()} CPUs, model {a.model.name}, frame {img.shape[1]}x"
              f"{img.shape[0]}, median of {a.repeats} interleaved rounds")
        print(f"# load average (1 min) before: {os.getloadavg()[0]:.2f}")
        for label_n, busy in (("alone", False), ("busy neighbour thread", True)):
            stop = threading.Event()
            th = threading.Thread(target=neighbour, args=(stop,), daemon=True)
            if busy:
                th.start()
            wall: list[list[float]] = [[] for _ in variants]
            cpu: list[list[float]] = [[] for _ in variants]
            for r in range(a.repeats + 2):
                for i, (_, det, cvn) in enumerate(variants):
                    cv2.setNumThreads(cvn)
                    det.detect([img])  # warm this variant's pool
                    c0, t0 = time.process_time(), time.perf_counter()
                    det.detect([img])
                    t1 = time.perf_counter()
                    time.sleep(0.02)  # idle gap as between camera frames: spinning burns it
                    c1 = time.process_time()
                    if r >= 2:
                        wall[i].append((t1 - t0) * 1e3)
                        cpu[i].append((c1 - c0) * 1e3)
            stop.set()
            if busy:
                th.join()
            print(f"\n## {label_n}")
            print(f"{'variant':<40}{'wall ms':>9}{'CPU ms/frame':>14}")
            for (label, _, _), w, c in zip(variants, wall, cpu, strict=True):
                print(f"{label:<40}{statistics.median(w):>9.1f}{statistics.median(c):>14.1f}")
        print(f"\n# load average (1 min) after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
