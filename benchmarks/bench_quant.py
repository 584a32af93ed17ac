"""onnxruntime quantisation of the bundled model: latency and accuracy, measured side by side.

Variants of the same ONNX graph (model + decode, exported from ``--model``):

- ``fp32``: the default (what ``backend auto`` runs on CPU);
- ``int8-dynamic``: ``quantize_dynamic`` (int8 weights, activations quantised per run);
- ``int8-static``: ``quantize_static`` QDQ, per-channel int8 weights, activations calibrated on
  ``--calib-run`` frames (a *different* run from the evaluated ones);
- ``fp16``: ``onnxruntime.transformers.float16`` with float32 inputs/outputs kept.

Per variant: median batch-1 latency of the session (interleaved rounds, same threads), and
``bag_tool eval`` accuracy on each ``--eval-runs`` directory (recall / precision within the 2 m
gate, median position error), via the same ``run_eval`` with the variant's session in the
detector. The verdict per variant: recall within 0.01 of fp32 on every run. The 1-minute load
average is printed before and after.

    python benchmarks/bench_quant.py --eval-runs bags/sample /tmp/s1_r5 --calib-run /tmp/s2_r1
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnx
import onnxruntime
from roadside_perception.bag.reader import open_bag
from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic
from roadside_perception.evaluation.offline import EvalConfig, resolve_inputs, run_eval
from roadside_perception.model.export import INPUT_NAME, ort_session
from roadside_perception.model.preprocess import preprocess_array
from roadside_perception.pipeline import build_perception

ROOT = Path(__file__).resolve().parents[1]


def frames(run: Path, n: int) -> list[np.ndarray]:
    bag = resolve_inputs(run, None, None, None).bag
    reader = open_bag(bag)
    src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), n)
    return [im for _, ims in src.images(8) for im in ims]


class Calibration:
    """onnxruntime CalibrationDataReader over preprocessed frames."""

    def __init__(self, images: list[np.ndarray], imgsz: int) -> None:
        self.items = iter([{INPUT_NAME: preprocess_array([im], imgsz)[0]} for im in images])

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self.items, None)


def make_variants(fp32: Path, out: Path, calib: list[np.ndarray], imgsz: int) -> dict[str, Path]:
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_dynamic,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process
    from onnxruntime.transformers import float16

    variants = {"fp32": fp32}
    pre = out / "pre.onnx"
    quant_pre_process(str(fp32), str(pre), skip_symbolic_shape=True)
    quantize_dynamic(str(pre), str(out / "int8_dynamic.onnx"), weight_type=QuantType.QInt8)
    variants["int8-dynamic"] = out / "int8_dynamic.onnx"
    reader = Calibration(calib, imgsz)
    CalibrationDataReader.register(Calibration)
    quantize_static(str(pre), str(out / "int8_static.onnx"), reader,
                    quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QInt8, weight_type=QuantType.QInt8)
    variants["int8-static"] = out / "int8_static.onnx"
    half = float16.convert_float_to_float16(onnx.load(str(fp32)), keep_io_types=True)
    onnx.save(half, str(out / "fp16.onnx"))
    variants["fp16"] = out / "fp16.onnx"
    return variants


def latency_ms(sessions: dict[str, object], x: np.ndarray, repeats: int) -> dict[str, float]:
    feed = {INPUT_NAME: x}
    times: dict[str, list[float]] = {k: [] for k in sessions}
    for r in range(repeats + 3):
        for name, s in sessions.items():
            t0 = time.perf_counter()
            s.run(None, feed)  # type: ignore[attr-defined]
            if r >= 3:
                times[name].append((time.perf_counter() - t0) * 1e3)
    return {k: statistics.median(v) for k, v in times.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, default=ROOT / "models" / "default.pt")
    p.add_argument("--eval-runs", type=Path, nargs="+", default=[ROOT / "bags" / "sample"])
    p.add_argument("--calib-run", type=Path, required=True,
                   help="run directory for static calibration (not one of --eval-runs)")
    p.add_argument("--calib-frames", type=int, default=32)
    p.add_argument("--threads", type=int, default=0, help="intra-op threads (0: default)")
    p.add_argument("--repeats", type=int, default=20)
    a = p.parse_args(argv)
    threads = a.threads or None
    print(f"# bench_quant: onnxruntime {onnxruntime.__version__}, {os.cpu_count()} CPUs, "
          f"threads {a.threads or 'default'}, model {a.model}")
    print(f"# load average (1 min) before: {os.getloadavg()[0]:.2f}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / a.model.name
        shutil.copyfile(a.model, ckpt)
        base = build_perception(ckpt, site_id="bench", sensor_id="quant", num_threads=threads)
        det = base.detector
        fp32 = Path(det.onnx_source.split(":", 1)[1])
        variants = make_variants(fp32, Path(tmp), frames(a.calib_run, a.calib_frames), det.imgsz)
        sessions = {k: ort_session(v, threads) for k, v in variants.items()}
        x = preprocess_array(frames(a.eval_runs[0], 1), det.imgsz)[0]
        lat = latency_ms(sessions, x, a.repeats)
        ref = sessions["fp32"].run(None, {INPUT_NAME: x})[0]
        acc: dict[str, list[dict[str, float]]] = {k: [] for k in sessions}
        for run in a.eval_runs:
            for name, session in sessions.items():
                perception = build_perception(ckpt, site_id="bench", sensor_id=name,
                                              num_threads=threads)
                perception.detector._session = session  # the variant's graph, same pipeline
                m = run_eval(run, Path(tmp) / f"eval_{name}", perception=perception,
                             cfg=EvalConfig(figures=False))
                acc[name].append({"recall": m["recall"], "precision": m["precision"],
                                  "pos_median_m": m["position_error_m"]["median"]})
        print("\n| variant | size MB | latency ms (b=1) | vs fp32 | max abs score diff | "
              + " | ".join(f"recall / precision / pos med m: {r.name}" for r in a.eval_runs)
              + " | recall within 0.01 of fp32 |")
        print("|---|---|---|---|---|" + "---|" * len(a.eval_runs) + "---|")
        for name, path in variants.items():
            out = sessions[name].run(None, {INPUT_NAME: x})[0]
            ok = all(abs(r["recall"] - f["recall"]) <= 0.01
                     for r, f in zip(acc[name], acc["fp32"], strict=True))
            cells = " | ".join(f"{r['recall']:.3f} / {r['precision']:.3f} / "
                               f"{r['pos_median_m']:.3f}" for r in acc[name])
            print(f"| {name} | {path.stat().st_size / 1e6:.1f} | {lat[name]:.1f} | "
                  f"{lat[name] / lat['fp32']:.2f} | {np.abs(out[..., 0] - ref[..., 0]).max():.3f}"
                  f" | {cells} | {'yes' if ok else 'NO'} |")
    print(f"\n# load average (1 min) after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
