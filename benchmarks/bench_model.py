"""Model benchmark: parameters, FLOPs and per-frame CPU latency (torch vs onnxruntime).

For the ground-plane YOLOv5 at the yolov5n and yolov5s widths: parameter count, forward FLOPs
(``torch.utils.flop_counter.FlopCounterMode``, 1 FLOP = one multiply or add, so 2 x MACs) at each
input size, and the median per-frame latency of batch-1 inference (model + decode; no
preprocessing/NMS) with torch (float32, ``inference_mode``) and onnxruntime (CPU EP), both limited
to ``--threads`` intra-op threads, runs of the two interleaved. The 1-minute load average
before and after is printed: latency on a shared machine is only comparable under similar load.

Example::

    python benchmarks/bench_model.py --threads 2 --sizes 320 640 --widths n s
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np
import onnxruntime
import torch
from roadside_perception.model.export import export_onnx, ort_session
from roadside_perception.model.yolo import YoloModel, build_model
from torch.utils.flop_counter import FlopCounterMode


def paired_median_ms(fns: Sequence[Callable[[], object]], repeats: int,
                     warmup: int = 3) -> list[float]:
    """Median wall time (ms) of each function; runs are interleaved so that load changes on a
    shared machine hit all of them alike."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, ts in zip(fns, times, strict=True):
            t0 = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t0) * 1e3)
    return [statistics.median(ts) for ts in times]


def flops(model: YoloModel, imgsz: int) -> int:
    counter = FlopCounterMode(display=False)
    with counter, torch.inference_mode():
        model.decode(model(torch.zeros(1, 3, imgsz, imgsz)))
    return int(counter.get_total_flops())


def bench_one(width: str, imgsz: int, threads: int, repeats: int) -> dict[str, float]:
    torch.manual_seed(0)
    model = build_model(width).eval()
    x = torch.rand(1, 3, imgsz, imgsz)

    def run_torch() -> None:
        with torch.inference_mode():
            model.decode(model(x))

    session = ort_session(export_onnx(model, imgsz), num_threads=threads)
    feed = {"images": x.numpy()}
    torch_ms, ort_ms = paired_median_ms([run_torch, lambda: session.run(None, feed)], repeats)
    return {"params": float(sum(p.numel() for p in model.parameters())),
            "gflops": flops(model, imgsz) / 1e9, "torch_ms": torch_ms, "ort_ms": ort_ms}


def run(threads: int = 2, sizes: Sequence[int] = (320, 640), widths: Sequence[str] = ("n", "s"),
        repeats: int = 20) -> int:
    torch.set_num_threads(threads)
    load0 = os.getloadavg()[0]
    cpu = platform.processor() or platform.machine()
    print(f"# bench_model: torch {torch.__version__}, onnxruntime {onnxruntime.__version__}, "
          f"{cpu}, {os.cpu_count()} CPUs, threads={threads}, batch 1, median of {repeats}")
    print(f"# load average (1 min) before: {load0:.2f}")
    print(f"{'model':<10}{'imgsz':>6}{'params':>12}{'GFLOPs':>9}{'torch ms':>10}{'ORT ms':>9}"
          f"{'ORT/torch':>10}")
    for width in widths:
        for imgsz in sizes:
            r = bench_one(width, imgsz, threads, repeats)
            print(f"{'yolov5' + width + '-gp':<10}{imgsz:>6}{int(r['params']):>12,}"
                  f"{r['gflops']:>9.2f}{r['torch_ms']:>10.1f}{r['ort_ms']:>9.1f}"
                  f"{r['ort_ms'] / r['torch_ms']:>10.2f}", flush=True)
    print(f"# load average (1 min) after: {os.getloadavg()[0]:.2f}")
    return 0


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--sizes", type=int, nargs="+", default=[320, 640])
    parser.add_argument("--widths", nargs="+", default=["n", "s"],
                        choices=["n", "s", "m", "l", "x"])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args(argv)
    np.random.seed(0)
    sys.exit(run(**vars(args)))


if __name__ == "__main__":
    main()
