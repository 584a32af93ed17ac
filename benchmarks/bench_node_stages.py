"""Per-frame cost of each stage of the detector node's path, in wall time and CPU time.

Runs the node's stages one after the other on the JPEG frames of a bag (default
``bags/sample``), paced like a camera (``--sleep-ms`` between frames so that inference pools
idle as they do live), after one warm-up pass: JPEG decode (``compressed_msg_to_bgr``),
colour conversion and letterbox, float conversion, the onnxruntime call, post-processing
(score filter, ground NMS), tracking + message (``Perception.process_detections``), and what only
the node adds: ``PoseArray``, the JSON ``String`` and the ``MarkerArray``. Prints medians of wall
ms, CPU ms of the calling thread and CPU ms of the whole process (the latter includes
onnxruntime's pool threads), and the 1-minute load average: on a shared machine the CPU
columns mean much more than the wall column. Example::

    python benchmarks/bench_node_stages.py --threads 0 1
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from roadside_perception.bag.reader import open_bag  # noqa: E402
from roadside_perception.calibration import load_calibration  # noqa: E402
from roadside_perception.image_decode import compressed_msg_to_bgr  # noqa: E402
from roadside_perception.model.export import INPUT_NAME  # noqa: E402
from roadside_perception.model.preprocess import canvas_to_array, letterbox, to_rgb  # noqa: E402
from roadside_perception.model_paths import resolve_model_path  # noqa: E402
from roadside_perception.pipeline import build_perception  # noqa: E402
from roadside_perception.ros.conversions import states_to_pose_array  # noqa: E402
from roadside_perception.ros.markers import MarkerBuilder, MarkerStyle  # noqa: E402
from std_msgs.msg import String  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def run(run_dir: Path, threads: int, frames: int, sleep_ms: float) -> list[str]:
    reader = open_bag(run_dir / "bag")
    topic = next(t for t, i in reader.topics().items() if i.msgtype.endswith("CompressedImage"))
    msgs = [m for _, m in zip(range(frames), reader.messages([topic]), strict=False)]
    cal = load_calibration(run_dir / "calibration.yaml")
    p = build_perception(resolve_model_path(""), site_id="bench", sensor_id="bench",
                         num_threads=threads or None, calibration=cal)
    det, markers = p.detector, MarkerBuilder(MarkerStyle())
    acc: dict[str, list[tuple[float, float, float]]] = {}

    def timed(name: str, fn, *args):  # type: ignore[no-untyped-def]
        w0, c0, p0 = time.perf_counter(), time.thread_time(), time.process_time()
        out = fn(*args)
        w1, c1, p1 = time.perf_counter(), time.thread_time(), time.process_time()
        acc.setdefault(name, []).append(((w1 - w0) * 1e3, (c1 - c0) * 1e3, (p1 - p0) * 1e3))
        return out

    vehicles = []
    for _ in range(2):  # the first pass warms up (allocations, onnxruntime, tracker births)
        p.reset()
        acc.clear()
        for m in msgs:
            stamp = m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec
            img = timed("decode", compressed_msg_to_bgr, m.msg)
            rgb = timed("to_rgb", to_rgb, img)
            canvas, _ = timed("letterbox", letterbox, rgb, det.imgsz)
            x = timed("to_float", canvas_to_array, [canvas])
            pred = timed("onnxruntime", lambda x=x: np.asarray(
                det._session.run(None, {INPUT_NAME: x})[0]))
            dets = timed("postprocess", det.postprocess, pred)
            states = timed("track+message", p.process_detections, stamp, dets[0])
            timed("PoseArray", states_to_pose_array, states, "intersection", stamp)
            timed("JSON String", lambda s=states: String(data=s.to_json()))
            timed("MarkerArray", markers.build, states, "intersection", stamp)
            vehicles.append(len(states.vehicles))
            time.sleep(sleep_ms * 1e-3)
    lines = [f"## threads {threads or 'default'}: {len(msgs)} frames of {run_dir}, median "
             f"{np.median(vehicles):.0f} published vehicles, load average (1 min) "
             f"{os.getloadavg()[0]:.2f}",
             "| stage | wall ms | thread CPU ms | process CPU ms |", "|---|---|---|---|"]
    total = np.zeros(3)
    for name, rows in acc.items():
        med = np.median(np.asarray(rows), axis=0)
        total += med
        lines.append(f"| {name} | {med[0]:.2f} | {med[1]:.2f} | {med[2]:.2f} |")
    lines.append(f"| sum of medians | {total[0]:.2f} | {total[1]:.2f} | {total[2]:.2f} |")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, default=ROOT / "bags" / "sample",
                    help="run directory with bag/ and calibration.yaml")
    ap.add_argument("--threads", type=int, nargs="+", default=[0],
                    help="onnxruntime intra-op threads (0: the default), interleaved")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--sleep-ms", type=float, default=20.0, help="pause between frames")
    ap.add_argument("--out", type=Path, help="also write the tables here")
    a = ap.parse_args()
    out = [f"# bench_node_stages, load average (1 min) at start {os.getloadavg()[0]:.2f}"]
    for t in a.threads:
        out += run(a.run, t, a.frames, a.sleep_ms) + [""]
    print("\n".join(out))
    if a.out:
        a.out.write_text("\n".join(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
