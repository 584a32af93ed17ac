"""Benchmark the detector node on a live in-process rclpy graph (numbers for the issue note).

Measures, per input rate (default 10 and 30 Hz):
- end-to-end latency: image header stamp (set at publish) -> PoseArray received by a subscriber
  (median, p95), and its ratio to the bare ``Perception.process`` time on the same image;
- throughput: outputs per second, frames dropped as stale by the node (newest-frame policy);
- memory: RSS of this process (node + test publisher/subscriber) sampled every second: start,
  end, max and the slope over the second half of the run (MB/min; a leak shows as a steady
  slope; the first half holds the allocator's warm-up).

The node gets the default model (``models/``) unless ``--model``/``--calibration`` are given;
``--fake-ms N`` replaces the model by a stand-in that sleeps N ms (node overhead only). Input is
a JPEG CompressedImage (the first frame of ``--bag``, or a synthetic 640x480 image). Examples::

    python benchmarks/bench_node.py --fake-ms 20 --duration-s 10
    python benchmarks/bench_node.py --rates 10 30 --duration-s 300 --out out/bench_node.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))

import rclpy  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from roadside_msgs_py import Header, VehicleStateArray  # noqa: E402
from roadside_perception.ros.conversions import (  # noqa: E402
    compressed_msg_to_bgr,
    make_header,
    stamp_to_ns,
)
from roadside_perception.ros.detector_node import DetectorNode  # noqa: E402
from sensor_msgs.msg import CompressedImage  # noqa: E402


class FakePerception:
    """Sleeps ``delay_s`` (releasing the GIL, like torch) and returns no vehicles."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s

    def process(self, stamp_ns: int, image_bgr: np.ndarray) -> VehicleStateArray:
        time.sleep(self.delay_s)
        return VehicleStateArray(Header(stamp_ns, "intersection"), "bench", "bench", ())


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def input_jpeg(bag: Path | None) -> bytes:
    if bag is not None:
        from roadside_perception.bag.reader import open_bag

        reader = open_bag(bag)
        topic = next(t for t, i in reader.topics().items() if i.msgtype.endswith("Compressed"
                                                                                  "Image"))
        return bytes(next(iter(reader.messages([topic]))).msg.data)
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), (9, 9), 3)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


def bare_process_ms(perception: Any, jpeg: bytes, n: int = 30) -> float:
    """Median ms of decode + Perception.process (what the node adds to it is the overhead)."""
    msg = CompressedImage(format="jpeg", data=jpeg)
    times = []
    for i in range(n + 3):
        t0 = time.perf_counter()
        perception.process(10**18 + i * 10**8, compressed_msg_to_bgr(msg))
        if i >= 3:                                  # warm-up
            times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def run_rate(node: DetectorNode, ctx: Context, jpeg: bytes, rate_hz: float,
             duration_s: float) -> dict[str, Any]:
    probe = rclpy.create_node("bench_probe", context=ctx)
    latencies_ms: list[float] = []
    probe.create_subscription(
        PoseArray, "/bench/vehicles",
        lambda m: latencies_ms.append(
            (probe.get_clock().now().nanoseconds - stamp_to_ns(m.header.stamp)) * 1e-6), 100)
    pub = probe.create_publisher(CompressedImage, "/bench/image_raw/compressed",
                                 QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(probe)
    while pub.get_subscription_count() == 0:
        executor.spin_once(timeout_sec=0.05)
    before = node.stats.snapshot()
    rss: list[tuple[float, float]] = []
    t_start = time.monotonic()
    next_pub, next_rss, sent = t_start, t_start, 0
    while (now := time.monotonic()) < t_start + duration_s:
        if now >= next_pub:
            stamp = probe.get_clock().now().nanoseconds
            pub.publish(CompressedImage(header=make_header(stamp, "cam"), format="jpeg",
                                        data=jpeg))
            sent += 1
            next_pub += 1.0 / rate_hz
        if now >= next_rss:
            rss.append((now - t_start, rss_mb()))
            next_rss += 1.0
        executor.spin_once(timeout_sec=max(0.0, min(next_pub, next_rss) - time.monotonic()))
    end = time.monotonic() + 1.0                      # collect the last outputs
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    after = node.stats.snapshot()
    executor.shutdown()
    probe.destroy_node()
    return summarise(rate_hz, duration_s, sent, latencies_ms, before, after, rss)


def summarise(rate_hz: float, duration_s: float, sent: int, lat: list[float], before: Any,
              after: Any, rss: list[tuple[float, float]]) -> dict[str, Any]:
    arr = np.asarray(lat) if lat else np.asarray([np.nan])
    t, mb = np.asarray(rss).T if rss else (np.zeros(1), np.full(1, np.nan))
    late = t >= 0.5 * duration_s                      # second half: after allocator warm-up
    slope = (float(np.polyfit(t[late], mb[late], 1)[0] * 60.0) if late.sum() >= 3
             else float("nan"))
    return {
        "input_rate_hz": rate_hz, "duration_s": duration_s, "sent": sent,
        "received_by_node": after.frames_received - before.frames_received,
        "outputs": len(lat), "output_rate_hz": len(lat) / duration_s,
        "dropped_stale": after.frames_dropped_stale - before.frames_dropped_stale,
        "bad_frames": after.bad_frames_total - before.bad_frames_total,
        "latency_ms_median": float(np.median(arr)),
        "latency_ms_p95": float(np.percentile(arr, 95)),
        "node_processing_ms_median": after.processing_ms_median,
        "rss_mb_start": float(mb[0]), "rss_mb_end": float(mb[-1]), "rss_mb_max": float(mb.max()),
        "rss_slope_mb_per_min": slope,
    }


def run(model: Path | None, calibration: Path | None, fake_ms: float | None, rates: list[float],
        duration_s: float, bag: Path | None, device: str, num_threads: int,
        out: Path | None) -> int:
    ctx = Context()
    ctx.init()
    params = [Parameter("device", value=device), Parameter("num_threads", value=num_threads)]
    if model is not None:
        params.append(Parameter("model_path", value=str(model)))
    if calibration is not None:
        params.append(Parameter("calibration", value=str(calibration)))
    perception = FakePerception(fake_ms / 1e3) if fake_ms is not None else None
    t0 = time.perf_counter()
    node = DetectorNode(perception=perception, context=ctx, namespace="bench",
                        parameter_overrides=params)
    load_s = time.perf_counter() - t0
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    jpeg = input_jpeg(bag)
    bare_ms = bare_process_ms(node.perception, jpeg)
    results = {"model": node._info.get("model_path"), "fake_ms": fake_ms, "device": device,
               "load_s": load_s, "bare_process_ms_median": bare_ms, "jpeg_bytes": len(jpeg),
               "runs": []}
    try:
        for rate in rates:
            r = run_rate(node, ctx, jpeg, rate, duration_s)
            r["latency_over_bare"] = r["latency_ms_median"] / bare_ms
            results["runs"].append(r)
            print(json.dumps(r), file=sys.stderr)
    finally:
        executor.shutdown()
        node.destroy_node()
        ctx.try_shutdown()
        spinner.join(timeout=2.0)
    text = json.dumps(results, indent=2)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    print(text)
    return 0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, help="checkpoint (default: models/)")
    p.add_argument("--calibration", type=Path, help="calibration (default: beside the model)")
    p.add_argument("--fake-ms", type=float, help="no model: a stand-in sleeping N ms")
    p.add_argument("--rates", type=float, nargs="+", default=[10.0, 30.0], help="input Hz")
    p.add_argument("--duration-s", type=float, default=10.0, help="seconds per rate (300: 5 min)")
    p.add_argument("--bag", type=Path, help="take the input JPEG from this bag")
    p.add_argument("--device", default="cpu")
    p.add_argument("--num-threads", type=int, default=0, help="torch CPU threads (0: default)")
    p.add_argument("--out", type=Path, help="write the JSON results here")
    sys.exit(run(**vars(p.parse_args())))


if __name__ == "__main__":
    main()
