"""Model benchmark: parameters, FLOPs and per-frame CPU latency (torch vs onnxruntime).

For the ground-plane YOLOv5 at the yolov5n and yolov5s widths: parameter count, forward FLOPs
(``torch.utils.flop_counter.FlopCounterMode``, 1 FLOP = one multiply or add, so 2 x MACs) at each
input size, and the median per-frame latency of batch-1 inference (model + decode; no
preprocessing/NMS) with torch (float32, ``inference_mode``) and onnxruntime (CPU EP), both limited
to ``--threads`` intra-op threads, runs of the two interleaved. The 1-minute load average
before and after is printed: latency on a shared machine is only comparable under similar load.
Also the median process CPU ms per frame (all threads): on a loaded machine with ``--threads 1``
it estimates the idle-machine latency (the wall time minus the waits for a core); "ORT 30 Hz"
says whether onnxruntime's CPU time per frame, spread over the threads, fits 33.3 ms.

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
                     warmup: int = 3) -> tuple[list[float], list[float]]:
    """Median wall time and median process CPU time (ms) of each function; runs are
    interleaved so that load changes on a shared machine hit all of them alike. With one
    thread the CPU time is what the wall time would be on an idle machine (it excludes time
    the process waited for a core), so on a loaded machine it is the better estimate."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    times: list[list[float]] = [[] for _ in fns]
    cpu: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, ts, cs in zip(fns, times, cpu, strict=True):
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t0) * 1e3)
            cs.append((time.process_time() - c0) * 1e3)
    return [statistics.median(ts) for ts in times], [statistics.median(cs) for cs in cpu]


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
    (torch_ms, ort_ms), (torch_cpu, ort_cpu) = paired_median_ms(
        [run_torch, lambda: session.run(None, feed)], repeats)
    return {"params": float(sum(p.numel() for p in model.parameters())),
            "gflops": flops(model, imgsz) / 1e9, "torch_ms": torch_ms, "ort_ms": ort_ms,
            "torch_cpu_ms": torch_cpu, "ort_cpu_ms": ort_cpu}


def run(threads: int = 2, sizes: Sequence[int] = (320, 640), widths: Sequence[str] = ("n", "s"),
        repeats: int = 20) -> int:
    torch.set_num_threads(threads)
    load0 = os.getloadavg()[0]
    cpu = platform.processor() or platform.machine()
    print(f"# bench_model: torch {torch.__version__}, onnxruntime {onnxruntime.__version__}, "
          f"{cpu}, {os.cpu_count()} CPUs, threads={threads}, batch 1, median of {repeats}")
    print(f"# load average (1 min) before: {load0:.2f}")
    print(f"{'model':<10}{'imgsz':>6}{'params':>12}{'GFLOPs':>9}{'torch ms':>10}{'ORT ms':>9}"
          f"{'ORT/torch':>10}{'torch CPU ms':>13}{'ORT CPU ms':>11}{'ORT 30 Hz':>10}")
    for width in widths:
        for imgsz in sizes:
            r = bench_one(width, imgsz, threads, repeats)
            # 30 Hz verdict from CPU time: < 33.3 ms of CPU per frame on `threads` threads
            fits = r["ort_cpu_ms"] / max(threads, 1) < 1000.0 / 30.0
            print(f"{'yolov5' + width + '-gp':<10}{imgsz:>6}{int(r['params']):>12,}"
                  f"{r['gflops']:>9.2f}{r['torch_ms']:>10.1f}{r['ort_ms']:>9.1f}"
                  f"{r['ort_ms'] / r['torch_ms']:>10.2f}{r['torch_cpu_ms']:>13.1f}"
                  f"{r['ort_cpu_ms']:>11.1f}{'yes' if fits else 'no':>10}", flush=True)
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
