"""Benchmark detector nodes on a live rclpy graph: one or several cameras, one process or many.

Per backend, camera count and input rate (``--backends``, ``--cameras``, ``--rates``), a probe
publishes the same JPEG ``CompressedImage`` to every camera at the rate (phases staggered,
header stamp = publish time) and measures per camera:

- end-to-end latency: image header stamp -> ``PoseArray`` received by the probe (median, p95),
  and its ratio to the bare ``decode + Perception.process`` time on the same JPEG (**decode is
  included on both sides**; the bare time is measured in this process, with the same backend and
  threads, paced at the input rate, 90 frames before *and* 90 after each run and, since quiet8,
  ``--segment-frames`` (30) *during* it: the input pauses after every ``--bare-every-s`` (10) s
  of it while a bare segment runs, the nodes idle; the median of all pooled samples is used.
  The host's speed drifts by up to ~10 % within a minute (``bare_ms_before_after`` of quiet4-8),
  so bare before and after alone moved the ratio by up to 0.2 between runs of one window;
  ``latency_over_bare_before_after`` keeps that older figure, ``blocks`` the ratio per block
  of input between two segments); the node's own processing time (decode -> published) and
  stamp age at publish (image stamp -> PoseArray published) split the latency into inbound
  transport + wait for the worker, processing, and the return transport;
- where the latency goes, per PoseArray from rmw's message info (one host clock): image stamp
  -> written by the node (its source timestamp), -> received by the probe's middleware, -> the
  probe's callback (its own executor's dispatch), medians; and the probe's own ``publish()``
  call per image (the camera driver's cost, inside the latency: the stamp is set before it);
- throughput: outputs/s, frames dropped as stale by the node (newest-frame policy), bad frames;
- CPU: CPU ms per frame processed (all CPU time, the dropped frames' receive cost included;
  this process in ``inprocess`` mode, the probe included, so conservative; the node processes in
  ``processes`` mode) and from it the number of 10 / 30 Hz cameras whose frames fit in 80 % of
  the machine's CPU time: on a shared machine this estimate
  does not depend on what else runs (the wall-clock figures do);
- memory: RSS sampled every second (this process in ``inprocess`` mode, the sum of the node
  processes in ``processes`` mode): start, end, max, slope over the second half (MB/min).

Modes (``--mode``): ``inprocess`` = N ``DetectorNode`` s in this process on one executor (what
``ros2 run roadside_perception detectors --namespaces ...`` does: composition), the probe in the
same process; ``processes`` = N ``detector`` processes (``python -m ...ros.detector_node``, what
``multi_camera.launch.py`` starts), the probe here, the node counters read from ``/diagnostics``.

The 1-minute load average is printed with every run: on a shared machine absolute times only
mean something side by side, so compared variants run interleaved (backends alternate per
rate; ``--executors``: the node parameter ``executor``, interleaved). ``--fake-ms N`` replaces
the model by a stand-in that sleeps N ms (node overhead only).
Examples::

    python benchmarks/bench_node.py --bag bags/sample/bag --rates 30 --duration-s 60
    python benchmarks/bench_node.py --backends torch onnxruntime --rates 30 --duration-s 20
    python benchmarks/bench_node.py --cameras 3 --rates 10 --mode processes --num-threads 1
"""

from __future__ import annotations

import argparse
import array
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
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
from roadside_perception.ros.diagnostics import values_of  # noqa: E402
from sensor_msgs.msg import CompressedImage  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HEADROOM = 0.8  # capacity estimate: use at most 80 % of the machine's CPU time


class FakePerception:
    """Sleeps ``delay_s`` (releasing the GIL, like the inference backends) and returns no
    vehicles."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s

    def process(self, stamp_ns: int, image_bgr: np.ndarray) -> VehicleStateArray:
        time.sleep(self.delay_s)
        return VehicleStateArray(Header(stamp_ns, "intersection"), "bench", "bench", ())


def rss_mb(pid: int | str = "self") -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def proc_cpu_s(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def thread_cpu_s(pids: list[int]) -> dict[str, float]:
    """CPU seconds per thread of ``pids``, keyed ``"<pid>/<tid> <name>"`` (the main thread's tid
    is the pid: the rclpy executor in a ``detector`` process)."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for pid in pids:
        for task in Path(f"/proc/{pid}/task").glob("*"):
            try:
                name = (task / "comm").read_text().strip()
                fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            out[f"{pid}/{task.name} {name}"] = (int(fields[11]) + int(fields[12])) / tick
    return out


def thread_cpu_ms_per_frame(before: dict[str, float], after: dict[str, float],
                            frames: int) -> dict[str, float]:
    """CPU ms per processed frame of each thread that used any, busiest first."""
    per = {k: (after[k] - before.get(k, 0.0)) * 1e3 / max(frames, 1) for k in after}
    return {k: round(v, 2) for k, v in sorted(per.items(), key=lambda kv: -kv[1]) if v > 0}


def load1() -> float:
    return os.getloadavg()[0]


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


def bare_process_ms(perception: Any, jpeg: bytes, rate_hz: float, n: int = 90,
                    warmup: int = 10) -> list[float]:
    """ms of decode + Perception.process on ``jpeg`` per frame, paced at ``rate_hz`` like the
    camera (inference pools idle between frames as they do live); the node's overhead is what
    its latency adds to this. The JPEG is decoded as the node decodes it (at the perception's
    ``jpeg_min_long_side_px``: reduced scale for a one_stage model, rp.image_decode)."""
    msg = CompressedImage(format="jpeg", data=array.array("B", jpeg))
    side = getattr(perception, "jpeg_min_long_side_px", None)
    times = []
    base = time.time_ns()
    tick = time.perf_counter()
    for i in range(n + warmup):
        t0 = time.perf_counter()
        perception.process(base + i * 10**8, compressed_msg_to_bgr(msg, min_long_side_px=side))
        if i >= warmup:
            times.append((time.perf_counter() - t0) * 1e3)
        tick += 1.0 / rate_hz
        time.sleep(max(0.0, tick - time.perf_counter()))
    return times


class Probe:
    """The camera drivers and the consumer: publishes to every camera, collects PoseArrays and
    the nodes' /diagnostics."""

    def __init__(self, ctx: Context, namespaces: list[str]) -> None:
        self.node = rclpy.create_node("bench_probe", context=ctx)
        self.lat: dict[str, list[float]] = {ns: [] for ns in namespaces}
        # per PoseArray (rmw message info, same host clock): image stamp -> written by the node
        # (source timestamp), written -> in this process's middleware (received timestamp),
        # received -> this probe's callback (its executor's dispatch)
        self.split: dict[str, list[tuple[float, float, float]]] = {ns: [] for ns in namespaces}
        self.publish_ms: list[float] = []  # the probe's own publish() call per image
        self.diag: dict[str, dict[str, str]] = {}
        self.pubs = {}
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        for ns in namespaces:
            self.node.create_subscription(PoseArray, f"{ns}/vehicles",
                                          lambda m, info, ns=ns: self._on_pose(ns, m, info),
                                          100)
            self.pubs[ns] = self.node.create_publisher(CompressedImage,
                                                       f"{ns}/image_raw/compressed", qos)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.recording = False

    def _on_pose(self, ns: str, m: PoseArray, info: Any) -> None:
        if self.recording:
            now = self.node.get_clock().now().nanoseconds
            stamp = stamp_to_ns(m.header.stamp)
            self.lat[ns].append((now - stamp) * 1e-6)
            src, rcv = (info or {}).get("source_timestamp"), (info or {}).get(
                "received_timestamp")
            if src and rcv:
                self.split[ns].append(((src - stamp) * 1e-6, (rcv - src) * 1e-6,
                                       (now - rcv) * 1e-6))

    def _on_diag(self, m: DiagnosticArray) -> None:
        for st in m.status:
            ns = "/" + st.name.split(":")[0].strip("/").rsplit("/", 1)[0]
            self.diag[ns] = values_of(st)

    def wait_ready(self, timeout_s: float = 180.0) -> None:
        end = time.monotonic() + timeout_s
        while any(p.get_subscription_count() == 0 for p in self.pubs.values()) or \
                any(ns not in self.diag for ns in self.pubs):
            if time.monotonic() > end:
                raise RuntimeError("detector nodes did not come up (subscribers/diagnostics)")
            self.executor.spin_once(timeout_sec=0.05)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def counters(stats: dict[str, Any]) -> dict[str, int]:
    return {"received": int(stats["frames_received"]),
            "dropped_stale": int(stats["frames_dropped_stale"]),
            "bad": int(stats["bad_frames"]),
            "processing_ms": float(stats["processing_latency_ms_median"]),
            "stamp_age_ms": float(stats["stamp_age_ms_median"])}


def run_rate(probe: Probe, jpeg: bytes, rate_hz: float, duration_s: float, read_counters: Any,
             read_rss: Any, bare_segment: Any = None,
             bare_every_s: float = 0.0
             ) -> tuple[list[dict[str, Any]], list[tuple[list[float], dict[str, int]]]]:
    """Publish for ``duration_s`` seconds of input; with ``bare_segment`` (a callable returning
    bare times in ms) and ``bare_every_s`` > 0, the input pauses after every ``bare_every_s``
    seconds of it, the last outputs are collected, and ``bare_segment()`` runs (the nodes idle),
    so that the bare time is sampled *through* the run as well as before and after it: the
    host's speed drifts by up to ~10 % within a minute (quiet4-8 ``bare_ms_before_after``) and
    the ratio should compare the two sides under the same drift. Returns the per-camera
    results and the segments: (bare ms samples, each camera's count of outputs before it)."""
    for lat in probe.lat.values():
        lat.clear()
    for split in probe.split.values():
        split.clear()
    probe.publish_ms.clear()
    before = read_counters()
    rss: list[tuple[float, float]] = []
    names = list(probe.pubs)
    period = 1.0 / rate_hz
    t_start = time.monotonic()
    next_pub = [t_start + k * period / len(names) for k in range(len(names))]  # staggered
    # the camera driver's message, built once: constructing it from ``bytes`` costs rclpy a
    # per-byte range check (~1.5 ms for 62 kB on a quiet core), which is the probe's work, not
    # the node's, so the stamp is set just before publish, after the payload is in place
    msgs = {ns: CompressedImage(format="jpeg", data=array.array("B", jpeg)) for ns in names}
    next_rss, sent = t_start, dict.fromkeys(names, 0)
    drops: list[tuple[float, dict[str, int]]] = []
    segments: list[tuple[list[float], dict[str, int]]] = []  # bare ms, outputs before it
    paused_s = 0.0  # time spent in bare segments (not input)
    next_bare = t_start + bare_every_s if bare_segment is not None and bare_every_s > 0 \
        else float("inf")
    probe.recording = True
    while (now := time.monotonic()) < t_start + duration_s + paused_s:
        if now >= next_bare and now < t_start + duration_s + paused_s - 0.5 * bare_every_s:
            t_pause = now
            probe.spin_for(0.25)                       # the outputs of the last frames
            segments.append((bare_segment(), {ns: len(probe.lat[ns]) for ns in names}))
            resumed = time.monotonic()
            paused_s += resumed - t_pause
            next_pub = [resumed + k * period / len(names) for k in range(len(names))]
            next_bare = resumed + bare_every_s
            next_rss = max(next_rss, resumed)
            continue
        for k, ns in enumerate(names):
            if now >= next_pub[k]:
                msg = msgs[ns]
                msg.header = make_header(probe.node.get_clock().now().nanoseconds, "cam")
                t_pub = time.perf_counter()
                probe.pubs[ns].publish(msg)
                probe.publish_ms.append((time.perf_counter() - t_pub) * 1e3)
                sent[ns] += 1
                next_pub[k] += period
        if now >= next_rss:
            rss.append((now - t_start, read_rss()))
            drops.append((now - t_start, {ns: c["dropped_stale"]
                                          for ns, c in read_counters().items()}))
            next_rss += 1.0
        wake = min(min(next_pub), next_rss, next_bare) - time.monotonic()
        probe.executor.spin_once(timeout_sec=max(0.0, wake))
    probe.spin_for(1.0)                                # collect the last outputs
    probe.recording = False
    probe.spin_for(1.5)                                # one more /diagnostics period
    after = read_counters()
    drops.append((time.monotonic() - t_start,
                  {ns: c["dropped_stale"] for ns, c in after.items()}))
    out = [summarise(ns, rate_hz, duration_s, sent[ns], probe.lat[ns], before[ns], after[ns],
                     rss, drop_timeline(ns, drops, before[ns]["dropped_stale"]))
           for ns in names]
    for r in out:
        split = np.asarray(probe.split[r["camera"]]).reshape(-1, 3)
        r["latency_split_ms_median"] = (
            {k: float(np.median(split[:, i])) for i, k in enumerate(
                ("stamp_to_node_write", "node_write_to_probe_middleware",
                 "probe_middleware_to_callback"))} if len(split) else None)
        r["probe_publish_ms_median"] = float(np.median(probe.publish_ms)) \
            if probe.publish_ms else None
    return out, segments


def input_blocks(lat: list[float], before: list[float],
                 segments: list[tuple[list[float], dict[str, int]]], after: list[float],
                 ns: str) -> list[dict[str, float]]:
    """Per block of input between two bare segments: the node's latency median, the bare
    median of the segments before and after it, and the latency over their pooled median (how
    far the ratio drifts within one run)."""
    bares = [before] + [seg for seg, _ in segments] + [after]
    cuts = [0] + [marks[ns] for _, marks in segments] + [len(lat)]
    out = []
    for k in range(len(cuts) - 1):
        block = lat[cuts[k]:cuts[k + 1]]
        if not block:
            continue
        b = float(np.median(bares[k] + bares[k + 1]))
        out.append({"outputs": len(block), "latency_ms_median": float(np.median(block)),
                    "bare_ms": b, "ratio": float(np.median(block)) / b})
    return out


def drop_timeline(ns: str, samples: list[tuple[float, dict[str, int]]],
                  start: int) -> list[list[float]]:
    """[[seconds into the run, new stale drops], ...] from the 1 s samples of the counters (in
    ``processes`` mode they come with the nodes' 1 Hz /diagnostics, so up to ~1 s late)."""
    out, last = [], start
    for t, counts in samples:
        if ns in counts and counts[ns] > last:
            out.append([round(t, 1), counts[ns] - last])
            last = counts[ns]
    return out


def summarise(ns: str, rate_hz: float, duration_s: float, sent: int, lat: list[float],
              before: dict[str, int], after: dict[str, int],
              rss: list[tuple[float, float]], drops: list[list[float]]) -> dict[str, Any]:
    arr = np.asarray(lat) if lat else np.asarray([np.nan])
    t, mb = np.asarray(rss).T if rss else (np.zeros(1), np.full(1, np.nan))
    late = t >= 0.5 * duration_s                      # second half: after allocator warm-up
    slope = (float(np.polyfit(t[late], mb[late], 1)[0] * 60.0) if late.sum() >= 3
             else float("nan"))
    return {
        "camera": ns, "input_rate_hz": rate_hz, "duration_s": duration_s, "sent": sent,
        "received_by_node": after["received"] - before["received"],
        "outputs": len(lat), "output_rate_hz": len(lat) / duration_s,
        "dropped_stale": after["dropped_stale"] - before["dropped_stale"],
        "dropped_stale_at_s": drops,
        "bad_frames": after["bad"] - before["bad"],
        "node_processing_ms_median": after["processing_ms"],  # decode -> published, in the node
        "node_stamp_age_ms_median": after["stamp_age_ms"],  # image stamp -> published
        "latency_ms_median": float(np.median(arr)),
        "latency_ms_p95": float(np.percentile(arr, 95)),
        "latency_ms_first": [round(x, 1) for x in lat[:8]],
        "latency_ms_max": float(arr.max()),
        "rss_mb_start": float(mb[0]), "rss_mb_end": float(mb[-1]), "rss_mb_max": float(mb.max()),
        "rss_slope_mb_per_min": slope,
        "rss_mb_per_s": [round(float(m), 2) for m in mb],
    }


def node_params(backend: str, num_threads: int, model: Path | None,
                calibration: Path | None) -> dict[str, Any]:
    p: dict[str, Any] = {"backend": backend, "num_threads": num_threads,
                         "diagnostics_period_s": 1.0}
    if model is not None:
        p["model_path"] = str(model)
    if calibration is not None:
        p["calibration"] = str(calibration)
    return p


class InProcess:
    """N DetectorNodes in this process, spun by one executor thread (composition)."""

    def __init__(self, ctx: Context, namespaces: list[str], params: dict[str, Any],
                 fake_ms: float | None) -> None:
        self.nodes = []
        for ns in namespaces:
            perception = FakePerception(fake_ms / 1e3) if fake_ms is not None else None
            self.nodes.append(DetectorNode(
                perception=perception, context=ctx, namespace=ns,
                parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]))
        self.executor = SingleThreadedExecutor(context=ctx)
        for n in self.nodes:
            self.executor.add_node(n)
        self.spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self.spinner.start()
        self.perception = self.nodes[0].perception

    def counters(self) -> dict[str, dict[str, int]]:
        out = {}
        for n in self.nodes:
            s = n.stats.snapshot()
            out[n.get_namespace()] = {"received": s.frames_received,
                                      "dropped_stale": s.frames_dropped_stale,
                                      "bad": s.bad_frames_total,
                                      "processing_ms": s.processing_ms_median,
                                      "stamp_age_ms": s.stamp_age_ms_median}
        return out

    def rss(self) -> float:
        return rss_mb()

    def pids(self) -> list[int]:
        return [os.getpid()]

    def cpu_s(self) -> float:
        """CPU seconds of this process (nodes + the probe: a conservative per-frame cost)."""
        return time.process_time()

    def close(self) -> None:
        self.executor.shutdown()
        for n in self.nodes:
            n.destroy_node()
        self.spinner.join(timeout=2.0)


class Processes:
    """N ``detector`` node processes (as multi_camera.launch.py starts them)."""

    def __init__(self, probe: Probe, namespaces: list[str], params: dict[str, Any],
                 log_dir: Path, source: Path | None = None) -> None:
        self.probe = probe
        self.procs = []
        env = dict(os.environ)
        if source is not None:  # another version of the code: its packages first on the path
            env["PYTHONPATH"] = os.pathsep.join(
                [str(source / "roadside_perception"), str(source / "roadside_msgs_py"),
                 env.get("PYTHONPATH", "")])
        for ns in namespaces:
            cmd = [sys.executable, "-m", "roadside_perception.ros.detector_node", "--ros-args",
                   "-r", f"__ns:={ns}"]
            for k, v in params.items():
                cmd += ["-p", f"{k}:={v}"]
            log = open(log_dir / f"{ns.strip('/').replace('/', '_')}.log", "w")  # noqa: SIM115
            self.procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                               env=env))

    def counters(self) -> dict[str, dict[str, int]]:
        return {ns: counters(d) for ns, d in self.probe.diag.items() if ns in self.probe.pubs}

    def rss(self) -> float:
        return float(sum(rss_mb(p.pid) for p in self.procs))

    def pids(self) -> list[int]:
        return [p.pid for p in self.procs]

    def cpu_s(self) -> float:
        """CPU seconds (user + system) of the node processes."""
        return float(sum(proc_cpu_s(p.pid) for p in self.procs))

    def close(self) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def bare_perception(backend: str, num_threads: int, model: Path | None,
                    fake_ms: float | None) -> Any:
    if fake_ms is not None:
        return FakePerception(fake_ms / 1e3)
    from roadside_perception.model_paths import resolve_model_path
    from roadside_perception.pipeline import build_perception

    return build_perception(resolve_model_path(str(model) if model else ""), site_id="bench",
                            sensor_id="bare", backend=backend,
                            num_threads=num_threads if num_threads > 0 else None)


def code_sources(refs: list[str], tmp: Path) -> dict[str, Path | None]:
    """``worktree`` -> None (this checkout, as built); any other git ref -> its
    ``ros2_ws/src`` extracted under ``tmp`` (``git archive``), for the node processes."""
    out: dict[str, Path | None] = {}
    for ref in refs:
        if ref == "worktree":
            out[ref] = None
            continue
        dest = tmp / "code" / ref.replace("/", "_")
        dest.mkdir(parents=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref, "ros2_ws/src"],
                                 check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
        out[ref] = dest / "ros2_ws" / "src"
    return out


def run(model: Path | None, calibration: Path | None, fake_ms: float | None, rates: list[float],
        duration_s: float, bag: Path | None, backends: list[str], num_threads: int,
        cameras: int, mode: str, out: Path | None, code: list[str],
        executors: list[str], bare_every_s: float = 10.0, segment_frames: int = 30) -> int:
    jpeg = input_jpeg(bag)
    ctx = Context()
    ctx.init()
    probe: Probe | None = None
    results: dict[str, Any] = {"mode": mode, "cameras": cameras, "fake_ms": fake_ms,
                               "num_threads": num_threads, "jpeg_bytes": len(jpeg),
                               "cpus": os.cpu_count(), "runs": []}
    print(f"# bench_node: mode {mode}, {cameras} camera(s), backends {backends}, rates {rates} "
          f"Hz, {duration_s:g} s each, num_threads {num_threads}; load average (1 min) "
          f"{load1():.2f}", file=sys.stderr, flush=True)
    log_dir = Path(tempfile.mkdtemp(prefix="bench_node_"))
    sources = code_sources(code, log_dir)
    try:
        for j, (rate, backend, ref, ex) in enumerate((r, b, c, e) for r in rates
                                                     for b in backends for c in code
                                                     for e in executors):  # alternate
            # fresh names per run: late /diagnostics of a previous run's process never count
            namespaces = [f"/bench/run{j}/cam{k}" for k in range(cameras)]
            if probe is not None:
                probe.close()
            probe = Probe(ctx, namespaces)
            params = node_params(backend, num_threads, model, calibration)
            if ex != "default":
                params["executor"] = ex
            bare = bare_perception(backend, num_threads, model, fake_ms)
            t0 = time.perf_counter()
            group = (InProcess(ctx, namespaces, params, fake_ms) if mode == "inprocess"
                     else Processes(probe, namespaces, params, log_dir, sources[ref]))
            try:
                probe.diag.clear()
                probe.wait_ready()
                load_s = time.perf_counter() - t0
                bare_before = bare_process_ms(bare, jpeg, rate)
                seg_cpu = [0.0]  # this process's CPU in the bare segments (inprocess mode)

                def segment(bare: Any = bare, rate: float = rate,
                            seg_cpu: list[float] = seg_cpu) -> list[float]:
                    c = time.process_time()
                    try:
                        return bare_process_ms(bare, jpeg, rate, n=segment_frames, warmup=5)
                    finally:
                        seg_cpu[0] += time.process_time() - c

                load_before, cpu0 = load1(), group.cpu_s()
                threads0 = thread_cpu_s(group.pids())
                runs, segments = run_rate(probe, jpeg, rate, duration_s, group.counters,
                                          group.rss, segment, bare_every_s)
                load_after, cpu1 = load1(), group.cpu_s()
                threads1 = thread_cpu_s(group.pids())
                bare_after = bare_process_ms(bare, jpeg, rate)
            finally:
                group.close()
            inner = [x for seg, _ in segments for x in seg]
            bare_ms = float(np.median(bare_before + inner + bare_after))  # pooled samples
            # all CPU (dropped frames' receive cost too) over the frames processed
            handled = sum(r["received_by_node"] - r["dropped_stale"] - r["bad_frames"]
                          for r in runs)
            if mode == "inprocess":  # the bare segments ran in this process too
                cpu1 -= seg_cpu[0]
            cpu_ms = (cpu1 - cpu0) * 1e3 / max(handled, 1)
            per_thread = thread_cpu_ms_per_frame(threads0, threads1, handled)
            budget = (os.cpu_count() or 1) * 1000.0 * HEADROOM
            probe_lat = {ns: list(v) for ns, v in probe.lat.items()}
            for r in runs:
                r.update(backend=backend, code=ref if ex == "default" else f"{ref}, {ex}",
                         executor=ex, bare_process_ms=bare_ms,
                         bare_ms_before_after=[float(np.median(bare_before)),
                                               float(np.median(bare_after))],
                         latency_over_bare=r["latency_ms_median"] / bare_ms,
                         # the instrument before quiet8: bare only before and after the run
                         latency_over_bare_before_after=r["latency_ms_median"] / float(
                             np.median(bare_before + bare_after)),
                         blocks=input_blocks(probe_lat[r["camera"]], bare_before, segments,
                                             bare_after, r["camera"]),
                         load1_before_after=[load_before, load_after], start_s=load_s,
                         cpu_ms_per_frame=cpu_ms,
                         thread_cpu_ms_per_frame=dict(list(per_thread.items())[:16]),
                         cameras_by_cpu_budget={f"{hz:g} Hz": int(budget // (cpu_ms * hz))
                                                for hz in (10.0, 30.0)})
                results["runs"].append(r)
                print(json.dumps(r), file=sys.stderr, flush=True)
    finally:
        if probe is not None:
            probe.close()
        ctx.try_shutdown()
        shutil.rmtree(log_dir, ignore_errors=True)
    print_table(results)
    text = json.dumps(results, indent=2)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    return 0


def print_table(results: dict[str, Any]) -> None:
    print("\n| backend | code | mode | cameras | rate Hz | out Hz (min cam) | "
          "dropped stale (sum) | latency median ms (max cam) | node processing ms | bare ms | "
          "ratio (max cam) | ratio, bare before/after only | "
          "RSS slope MB/min | CPU ms/frame | cameras by CPU budget (10/30 Hz) | load 1 min | "
          "split ms: stamp -> node write / -> probe middleware / -> probe callback | "
          "probe publish ms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    keys = sorted({(r["backend"], r["input_rate_hz"], r["code"]) for r in results["runs"]},
                  key=lambda k: (k[1], k[0], k[2]))
    for backend, rate, ref in keys:
        rs = [r for r in results["runs"] if (r["backend"], r["input_rate_hz"], r["code"])
              == (backend, rate, ref)]
        worst = max(rs, key=lambda r: r["latency_over_bare"])
        print(f"| {backend} | {ref} | {results['mode']} | {results['cameras']} | {rate:g} | "
              f"{min(r['output_rate_hz'] for r in rs):.1f} | "
              f"{sum(r['dropped_stale'] for r in rs)} / {sum(r['sent'] for r in rs)} | "
              f"{worst['latency_ms_median']:.1f} | {worst['node_processing_ms_median']:.1f} | "
              f"{worst['bare_process_ms']:.1f} | "
              f"{worst['latency_over_bare']:.2f} | "
              f"{worst.get('latency_over_bare_before_after', float('nan')):.2f} | "
              f"{rs[0]['rss_slope_mb_per_min']:+.2f} | "
              f"{rs[0]['cpu_ms_per_frame']:.1f} | {rs[0]['cameras_by_cpu_budget']['10 Hz']} / "
              f"{rs[0]['cameras_by_cpu_budget']['30 Hz']} | "
              f"{rs[0]['load1_before_after'][0]:.2f}-{rs[0]['load1_before_after'][1]:.2f} | "
              + (" / ".join(f"{v:.2f}" for v in worst["latency_split_ms_median"].values())
                 if worst.get("latency_split_ms_median") else "-")
              + f" | {worst.get('probe_publish_ms_median') or float('nan'):.2f} |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, help="checkpoint (default: models/)")
    p.add_argument("--calibration", type=Path, help="calibration (default: beside the model)")
    p.add_argument("--fake-ms", type=float, help="no model: a stand-in sleeping N ms")
    p.add_argument("--rates", type=float, nargs="+", default=[30.0], help="input Hz")
    p.add_argument("--duration-s", type=float, default=20.0, help="seconds per run")
    p.add_argument("--bag", type=Path, default=ROOT / "bags" / "sample" / "bag",
                   help="take the input JPEG from this bag (bags/sample)")
    p.add_argument("--backend", "--backends", dest="backends", nargs="+", default=["auto"],
                   choices=["auto", "torch", "onnxruntime"], help="node backend(s), interleaved")
    p.add_argument("--num-threads", type=int, default=0,
                   help="node num_threads parameter (0: library default)")
    p.add_argument("--cameras", type=int, default=1, help="detector nodes, one per camera")
    p.add_argument("--mode", choices=["inprocess", "processes"], default="inprocess")
    p.add_argument("--out", type=Path, help="write the JSON results here")
    p.add_argument("--code", nargs="+", default=["worktree"],
                   help="node code versions, interleaved (processes mode): 'worktree' (this "
                        "checkout) and/or git refs, e.g. --code main worktree")
    p.add_argument("--executors", nargs="+", default=["default"],
                   choices=["default", "events", "single_threaded"],
                   help="node parameter executor, interleaved (processes mode; default: the "
                        "node's own default)")
    p.add_argument("--bare-every-s", type=float, default=10.0,
                   help="pause the input after every N s of it for a bare segment (0: bare "
                        "only before and after the run, the instrument before quiet8)")
    p.add_argument("--segment-frames", type=int, default=30,
                   help="bare frames per segment (paced at the rate, after 5 discarded)")
    a = p.parse_args()
    if a.executors != ["default"] and a.mode != "processes":
        p.error("--executors needs --mode processes")
    if a.code != ["worktree"] and a.mode != "processes":
        p.error("--code needs --mode processes")
    if a.fake_ms is not None and a.mode == "processes":
        p.error("--fake-ms needs --mode inprocess")
    sys.exit(run(**vars(a)))


if __name__ == "__main__":
    main()
