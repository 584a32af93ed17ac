"""GPU benchmark (prepared for a machine with a CUDA GPU; never needed by tests or CI).

One script, one run, everything printed and written to ``--out`` (default
``benchmarks/results/bench_gpu.txt``):

1. device check: torch / CUDA / cuDNN versions, GPU name and memory, onnxruntime providers;
2. torch CUDA inference, fp32 vs fp16 (``model.half()``, what ``backend auto`` runs on CUDA):
   median latency at batch 1 and throughput at batches 8 / 32, for yolov5n / yolov5s ground-plane
   models at 320 / 416 / 640 px (random weights: compute-equivalent to trained ones), variants
   interleaved per round;
3. onnxruntime with ``CUDAExecutionProvider`` and ``TensorrtExecutionProvider`` (fp16) when the
   installed onnxruntime has them (the CPU wheel does not: reported as absent, not failed);
4. a short training speed run: forward + ``GroundPlaneLoss`` + backward + SGD step on random
   batches with targets, fp32 vs AMP (bf16/fp16 autocast + GradScaler), iterations/s and
   images/s;
5. the detections of the bundled model on CUDA fp16 vs CPU onnxruntime on ``bags/sample``
   frames (count equal, max |difference|), so a GPU deployment is checked, not assumed.

Exits 0 with a one-line note (and writes nothing) when no CUDA device is visible. Keep it short::

    python benchmarks/bench_gpu.py --seconds 2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


def log(lines: list[str], text: str) -> None:
    print(text, flush=True)
    lines.append(text)


def sync() -> None:
    torch.cuda.synchronize()


def timed(fn: Any, seconds: float, min_iters: int = 5) -> float:
    """Median seconds per call over ~``seconds`` of calls (after 3 warm-up calls)."""
    for _ in range(3):
        fn()
    sync()
    times: list[float] = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end or len(times) < min_iters:
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def device_check(lines: list[str]) -> None:
    import onnxruntime as ort

    p = torch.cuda.get_device_properties(0)
    log(lines, f"# host {platform.node()} {platform.processor() or platform.machine()}, "
               f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
    log(lines, f"# torch {torch.__version__}, CUDA {torch.version.cuda}, cuDNN "
               f"{torch.backends.cudnn.version()}, GPU {p.name}, {p.total_memory / 2**30:.1f} GiB,"
               f" {torch.cuda.device_count()} device(s)")
    log(lines, f"# onnxruntime {ort.__version__}, providers {ort.get_available_providers()}")


def torch_inference(lines: list[str], widths: list[str], sizes: list[int], seconds: float
                    ) -> None:
    from roadside_perception.model.yolo import build_model

    torch.backends.cudnn.benchmark = True
    log(lines, "\n## torch CUDA inference (model + decode), fp32 vs fp16")
    log(lines, "| model | imgsz | batch | fp32 ms | fp16 ms | fp16 images/s | fp16/fp32 |")
    log(lines, "|---|---|---|---|---|---|---|")
    for width in widths:
        base = build_model(width).eval().cuda()
        half = build_model(width).eval().cuda().half()
        half.load_state_dict(base.state_dict())
        half.half()
        for imgsz in sizes:
            for batch in (1, 8, 32):
                x = torch.rand(batch, 3, imgsz, imgsz, device="cuda")
                xh = x.half()
                with torch.inference_mode():
                    t32 = timed(lambda m=base, x=x: m.decode(m(x)), seconds)
                    t16 = timed(lambda m=half, x=xh: m.decode(m(x)), seconds)
                log(lines, f"| yolov5{width} | {imgsz} | {batch} | {t32 * 1e3:.2f} | "
                           f"{t16 * 1e3:.2f} | {batch / t16:.0f} | {t16 / t32:.2f} |")
        torch.cuda.empty_cache()


def ort_inference(lines: list[str], widths: list[str], sizes: list[int], seconds: float) -> None:
    import onnxruntime as ort
    from roadside_perception.model.export import export_onnx
    from roadside_perception.model.yolo import build_model

    have = ort.get_available_providers()
    wanted = [p for p in ("TensorrtExecutionProvider", "CUDAExecutionProvider") if p in have]
    log(lines, "\n## onnxruntime GPU providers")
    if not wanted:
        log(lines, f"not measured: this onnxruntime has no CUDA/TensorRT provider ({have}); "
                   "install onnxruntime-gpu to measure them")
        return
    log(lines, "| provider | model | imgsz | batch | ms | images/s |")
    log(lines, "|---|---|---|---|---|---|")
    for width in widths:
        model = build_model(width).eval()
        for imgsz in sizes:
            data = export_onnx(model, imgsz)
            for prov in wanted:
                opts: list[Any] = [prov]
                if prov == "TensorrtExecutionProvider":
                    opts = [(prov, {"trt_fp16_enable": True}), "CUDAExecutionProvider"]
                try:
                    s = ort.InferenceSession(data, providers=opts)
                except Exception as err:  # noqa: BLE001 - report, go on with the others
                    log(lines, f"| {prov} | yolov5{width} | {imgsz} | - | failed: {err} | - |")
                    continue
                for batch in (1, 8):
                    feed = {"images": np.random.rand(batch, 3, imgsz, imgsz).astype(np.float32)}
                    t = timed(lambda s=s, feed=feed: s.run(None, feed), seconds)
                    log(lines, f"| {prov} | yolov5{width} | {imgsz} | {batch} | {t * 1e3:.2f} |"
                               f" {batch / t:.0f} |")


def training_speed(lines: list[str], widths: list[str], imgsz: int, batch: int,
                   seconds: float) -> None:
    from roadside_perception.model.loss import GroundPlaneLoss
    from roadside_perception.model.yolo import build_model

    log(lines, f"\n## training step (forward + loss + backward + SGD), imgsz {imgsz}, "
               f"batch {batch}")
    log(lines, "| model | precision | s/iter | images/s | peak GiB |")
    log(lines, "|---|---|---|---|---|")
    g = torch.Generator().manual_seed(0)
    n_t = 6 * batch
    targets = torch.cat([torch.randint(0, batch, (n_t, 1), generator=g).float(),
                         torch.arange(n_t).float()[:, None],
                         torch.rand(n_t, 4, generator=g) * torch.tensor([1, 1, 0.2, 0.3]),
                         torch.rand(n_t, 1, generator=g)], 1).cuda()
    x = torch.rand(batch, 3, imgsz, imgsz, device="cuda")
    for width in widths:
        for amp in (False, True):
            model = build_model(width).cuda().train()
            loss_fn = GroundPlaneLoss(model)
            opt = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
            scaler = torch.amp.GradScaler("cuda", enabled=amp)
            torch.cuda.reset_peak_memory_stats()

            def step(model=model, loss_fn=loss_fn, opt=opt, scaler=scaler, amp=amp) -> None:
                opt.zero_grad(set_to_none=True)
                with torch.autocast("cuda", dtype=torch.float16, enabled=amp):
                    loss, _ = loss_fn(model(x), targets)
                scaler.scale(loss).backward()
                scaler.step(opt)
                scaler.update()

            t = timed(step, seconds)
            log(lines, f"| yolov5{width} | {'amp fp16' if amp else 'fp32'} | {t:.4f} | "
                       f"{batch / t:.0f} | {torch.cuda.max_memory_allocated() / 2**30:.2f} |")
            del model, opt
            torch.cuda.empty_cache()


def bundled_model_check(lines: list[str]) -> None:
    import shutil
    import tempfile

    from roadside_perception.bag.reader import open_bag
    from roadside_perception.detector import GroundPlaneDetector
    from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic

    log(lines, "\n## bundled model: CUDA fp16 (backend auto) vs CPU onnxruntime, bags/sample")
    reader = open_bag(ROOT / "bags" / "sample" / "bag")
    src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), 60)
    frames = [im for _, b in src.images(8) for im in b]
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / "default.pt"
        shutil.copyfile(ROOT / "models" / "default.pt", ckpt)
        gpu = GroundPlaneDetector(ckpt, device="cuda").detect(frames)
        cpu = GroundPlaneDetector(ckpt).detect(frames)
    same = sum(len(a) == len(b) for a, b in zip(gpu, cpu, strict=True))
    diffs = [np.abs(np.array(a) - np.array(b)).max() for a, b in zip(gpu, cpu, strict=True)
             if len(a) == len(b) and a]
    log(lines, f"frames with equal detection counts: {same}/{len(frames)}; max |diff| over "
               f"those (m, rad, score): {max(diffs) if diffs else float('nan'):.4f}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=2.0, help="timing per variant")
    p.add_argument("--widths", nargs="+", default=["n", "s"])
    p.add_argument("--sizes", type=int, nargs="+", default=[320, 416, 640])
    p.add_argument("--train-imgsz", type=int, default=640)
    p.add_argument("--train-batch", type=int, default=32)
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "bench_gpu.txt")
    a = p.parse_args(argv)
    if not torch.cuda.is_available():
        print("bench_gpu: no CUDA device visible (torch.cuda.is_available() is False); nothing "
              "measured, nothing written")
        return 0
    lines: list[str] = [f"# bench_gpu.py {json.dumps(vars(a), default=str)}"]
    t0 = time.perf_counter()
    device_check(lines)
    torch_inference(lines, a.widths, a.sizes, a.seconds)
    ort_inference(lines, a.widths, a.sizes, a.seconds)
    training_speed(lines, a.widths, a.train_imgsz, a.train_batch, a.seconds)
    bundled_model_check(lines)
    log(lines, f"\n# total {time.perf_counter() - t0:.0f} s, load average "
               f"{os.getloadavg()[0]:.2f}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
