"""Detector node: roadside camera images -> vehicle states on the intersection ground plane.

    ros2 run roadside_perception detector --ros-args \\
        -p model_path:=models/default.pt -p calibration:=models/default.calibration.yaml \\
        -r image_raw:=/camera/image_raw -r image_raw/compressed:=/camera/image_raw/compressed

Topics (relative, remappable; one node per camera, cameras under namespaces):
  in   image_raw             sensor_msgs/Image (bgr8, rgb8, bgra8, rgba8, mono8)
  in   image_raw/compressed  sensor_msgs/CompressedImage (jpeg, png)
  out  vehicles              geometry_msgs/PoseArray          (frame_id param, image stamp)
  out  vehicle_states        std_msgs/String (VehicleStateArray JSON, roadside_msgs_py)
  out  vehicle_states_smoothed  std_msgs/String, the same JSON fixed-lag smoothed, stamped
                             smoothing_lag_s earlier (only with smoothing_lag_s > 0)
  out  vehicle_markers       visualization_msgs/MarkerArray
  out  debug_image           sensor_msgs/Image bgr8 (publish_debug_image:=true)
  out  /diagnostics          diagnostic_msgs/DiagnosticArray (1 Hz)
Parameters: :class:`rp.ros.params.DetectorConfig` (one read-only parameter per field).

Threading: the subscription callbacks only store the newest message in a
:class:`~rp.ros.latest.LatestSlot` (an overwritten, unprocessed frame counts as dropped-stale),
handing it straight to the worker when it is idle; a worker thread converts, runs
``Perception.process(stamp_ns, image_bgr)`` and publishes. Bad frames
(:class:`ImageError`) and other project errors are logged (throttled), counted per reason and
skipped; any other exception while processing a frame is logged with its traceback (throttled),
counted as ``internal_error`` and turns ``/diagnostics`` ERROR, and the worker goes on with the
next frame. Compressed frames are admitted from their header before decoding
(``expected_size``, ``max_image_pixels``; :mod:`rp.image_decode`). Every output carries the
*image's* header stamp.

Time: the node clock honours rclpy's ``use_sim_time`` (``bag_tool play --clock`` publishes
``/clock``); the stamp age in ``/diagnostics`` is node clock − image stamp, and a frame whose age
is beyond ``clock_mismatch_s`` (either sign) is counted as a clock mismatch (logged once) instead
of feeding nonsense into the latency figures. Library warnings (``logging`` under
``roadside_perception``, e.g. the tracker's) reach the user through this node's logger only.
"""

from __future__ import annotations

import gc
import json
import re
import sys
import threading
import time
import traceback
from dataclasses import asdict
from typing import Any, Protocol

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from ..errors import ConfigError, ImageError, RoadsideError
from ..model_paths import resolve_calibration_path, resolve_model_path
from .annotate import annotate
from .conversions import (
    BadImageMessage,
    bgr_to_image_msg,
    compressed_msg_to_bgr,
    image_msg_to_bgr,
    stamp_to_ns,
    states_to_pose_array,
)
from .diagnostics import NodeStats, diagnostic_array, diagnostic_status
from .latest import LatestSlot
from .log_bridge import LogBridge
from .markers import MarkerBuilder, MarkerStyle
from .params import EXECUTORS, DetectorConfig, declare_config

#: longest the executor thread waits for an idle worker to take a frame (rp.ros.latest)
HAND_OFF_S = 0.005


class PerceptionLike(Protocol):
    def process(self, stamp_ns: int, image_bgr: Any) -> Any: ...


def _reason(err: RoadsideError) -> str:
    """snake_case of the error class: TrackingError -> 'tracking_error'."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", type(err).__name__).lower()


def load_perception(cfg: DetectorConfig, sensor_id: str,
                    logger: Any) -> tuple[PerceptionLike, Any, dict[str, str]]:
    """Resolve the model and calibration files named by ``cfg`` (defaults: rp.model_paths), load
    the calibration and hand both to the one assembly, :func:`rp.pipeline.build_perception`."""
    model_path = resolve_model_path(cfg.model_path, mode=cfg.mode)
    calibration_path = resolve_calibration_path(cfg.calibration, model_path)
    # imported here: torch loads only when a model does, and only after the paths checked out
    from ..calibration import load_calibration
    from ..pipeline import build_perception

    calibration = load_calibration(calibration_path)
    perception = build_perception(
        model_path, site_id=cfg.site_id or calibration.site_id, sensor_id=sensor_id,
        frame_id=cfg.frame_id, device=cfg.device, conf_threshold=cfg.conf_threshold,
        backend=cfg.backend, nms_radius_m=cfg.nms_radius_m if cfg.nms_radius_m > 0 else None,
        num_threads=cfg.num_threads if cfg.num_threads > 0 else None, mode=cfg.mode,
        calibration=calibration, ground_method=cfg.ground_method, imgsz=cfg.imgsz or None,
        reduced_decode=cfg.reduced_decode)
    detector = perception.detector
    if cfg.mode == "one_stage" and detector.grid != calibration.grid:
        logger.warning(f"model grid {detector.grid!r} differs from the calibration grid "
                       f"{calibration.grid!r} ({calibration_path}); is this the model's site?")
    if calibration.frame_id != cfg.frame_id:
        logger.warning(f"calibration frame_id {calibration.frame_id!r} != parameter frame_id "
                       f"{cfg.frame_id!r}; outputs use {cfg.frame_id!r}")
    info = {"model_path": str(model_path), "calibration_path": str(calibration_path),
            "model_loaded": "true", "calibration_loaded": "true"}
    return perception, calibration, info


class DetectorNode(Node):
    """See the module docstring. ``perception`` (and ``calibration``) may be injected (tests)."""

    def __init__(self, *, perception: PerceptionLike | None = None,
                 calibration: Any | None = None, node_name: str = "detector",
                 **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        self._log_bridge = LogBridge(self.get_logger())
        try:
            self._setup(perception, calibration)
        except BaseException:
            self._log_bridge.close()
            super().destroy_node()
            raise

    def _setup(self, perception: PerceptionLike | None, calibration: Any | None) -> None:
        self.config = cfg = declare_config(self, DetectorConfig)
        self.sensor_id = cfg.sensor_id or self.get_fully_qualified_name().lstrip("/")
        if perception is None:
            perception, calibration, info = load_perception(cfg, self.sensor_id,
                                                             self.get_logger())
        else:
            info = {"model_path": "<injected>", "calibration_path": "<injected>",
                    "model_loaded": "true", "calibration_loaded": str(calibration is not None)}
        self.perception, self.calibration, self._info = perception, calibration, info
        self.stats = NodeStats(window=cfg.latency_window)
        self._marker_style = MarkerStyle(cfg.marker_style, cfg.vehicle_height_m,
                                         cfg.marker_lifetime_s)
        self._markers = MarkerBuilder(self._marker_style)
        self._slot: LatestSlot[tuple[str, Any]] = LatestSlot()
        self._last_stamp_ns: int | None = None
        self._expected_size = self._admission_size(cfg)
        # JPEG decode scale: the perception's (rp.pipeline.Perception.jpeg_min_long_side_px),
        # full size when the debug image overlays the calibrated camera's pixels
        self._decode_side = (None if cfg.publish_debug_image or not cfg.reduced_decode else
                             getattr(perception, "jpeg_min_long_side_px", None))
        self._flow_file = cfg.flow_prior_file or None
        self._load_flow_prior()
        self._flow_saved_at = time.monotonic()
        self._warm_up()
        self._make_interfaces(cfg)
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._work, name="detector-worker", daemon=True)
        self._worker.start()
        shown = {**asdict(cfg), "sensor_id": self.sensor_id, **info}
        self.get_logger().info(f"configuration: {json.dumps(shown, sort_keys=True)}")

    def _flow(self) -> Any:
        """The tracker's site flow prior (rp.tracking.flow.FlowPrior), or None."""
        return getattr(getattr(self.perception, "tracker", None), "flow", None)

    def _load_flow_prior(self) -> None:
        """``flow_prior_file``: start from the flow a previous run saved. A file that does
        not exist yet: learned from scratch; one that cannot be used: a warning, learned from
        scratch (it is overwritten at shutdown)."""
        if self._flow_file is None:
            return
        flow = self._flow()
        if flow is None:
            self.get_logger().warning(f"flow_prior_file {self._flow_file!r} set but the "
                                      f"tracker has no flow prior (TrackerConfig.flow_prior "
                                      f"off): not used")
            self._flow_file = None
            return
        from pathlib import Path

        from ..tracking.flow import load_flow

        if not Path(self._flow_file).exists():
            self.get_logger().info(f"flow prior {self._flow_file}: no file yet, learning the "
                                   f"site's flow from scratch")
            return
        try:
            load_flow(flow, self._flow_file)
        except ConfigError as err:
            self.get_logger().warning(f"flow prior not loaded, learning from scratch: {err}")
            return
        self.get_logger().info(f"flow prior {self._flow_file}: {len(flow)} vehicles' "
                               f"velocities loaded")

    def _save_flow_if_due(self) -> None:
        """On the processing thread (which owns the tracker), between frames."""
        period = self.config.flow_prior_save_period_s
        if self._flow_file is None or period <= 0 \
                or time.monotonic() - self._flow_saved_at < period:
            return
        self.save_flow_prior()
        self._flow_saved_at = time.monotonic()

    def save_flow_prior(self) -> bool:
        """Write the tracker's flow prior to ``flow_prior_file`` (atomically; done every
        ``flow_prior_save_period_s`` by the processing thread and by :meth:`destroy_node`
        after it stopped: never while a frame updates the tracker). False if there is none
        to write or the write failed (logged)."""
        flow = self._flow() if self._flow_file is not None else None
        if flow is None:
            return False
        from ..tracking.flow import save_flow

        try:
            save_flow(flow, self._flow_file)
        except OSError as err:
            self.get_logger().error(f"flow prior not saved to {self._flow_file}: {err}")
            return False
        self.get_logger().debug(f"flow prior saved to {self._flow_file} ({len(flow)} "
                                f"vehicles' velocities)")
        return True

    def _warm_up(self) -> None:
        """Before subscribing: one throwaway pass through perception
        (:meth:`rp.pipeline.Perception.warm_up`: first inference, first-use imports) and the
        output messages built from it, never published; the first camera frame then costs what
        every frame costs (it took ~100 ms more, and the live node dropped the next frames)."""
        warm_up = getattr(self.perception, "warm_up", None)
        if not callable(warm_up):
            return
        t0 = time.perf_counter()
        camera = getattr(self.calibration, "camera", None)
        shape = (480, 640) if camera is None else (int(camera.height), int(camera.width))
        states = warm_up(shape)
        frame_id, stamp_ns = self.config.frame_id, states.header.stamp_ns
        states_to_pose_array(states, frame_id, stamp_ns)
        String(data=states.to_json())
        MarkerBuilder(self._marker_style).build(states, frame_id, stamp_ns)  # stateful: a spare
        self.get_logger().info(f"warmed up in {(time.perf_counter() - t0) * 1e3:.0f} ms")

    def _admission_size(self, cfg: DetectorConfig) -> tuple[int, int] | None:
        """(width, height) every frame must have, or None (``expected_size: any``)."""
        if cfg.expected_size == "any":
            return None
        camera = getattr(self.calibration, "camera", None)
        if camera is None:
            self.get_logger().warning("expected_size 'calibration' but no calibration loaded;"
                                      " frame sizes are not checked")
            return None
        return int(camera.width), int(camera.height)

    def _make_interfaces(self, cfg: DetectorConfig) -> None:
        qos = cfg.input_qos()
        self.create_subscription(Image, "image_raw", self._on_image, qos)
        self.create_subscription(CompressedImage, "image_raw/compressed", self._on_compressed,
                                 qos)
        self._pose_pub = self.create_publisher(PoseArray, "vehicles", 10)
        self._json_pub = self.create_publisher(String, "vehicle_states", 10)
        self._marker_pub = self.create_publisher(MarkerArray, "vehicle_markers", 10)
        self._debug_pub = (self.create_publisher(Image, "debug_image", 1)
                           if cfg.publish_debug_image else None)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._smoothed_pub = None
        enable = getattr(self.perception, "enable_fixed_lag", None)
        if cfg.smoothing_lag_s > 0 and callable(enable):
            enable(cfg.smoothing_lag_s)
            self._smoothed_pub = self.create_publisher(String, "vehicle_states_smoothed", 10)
        self._diag_timer = self.create_timer(cfg.diagnostics_period_s, self.publish_diagnostics)

    # ------------------------------------------------------------------ callbacks (executor)

    def _on_image(self, msg: Image) -> None:
        self._enqueue("raw", msg)

    def _on_compressed(self, msg: CompressedImage) -> None:
        self._enqueue("compressed", msg)

    def _enqueue(self, kind: str, msg: Any) -> None:
        self.stats.on_received()
        # an idle worker takes the frame before this (executor) thread runs on, so that it
        # starts at once instead of waiting for the executor's Python to release the GIL
        if self._slot.put((kind, msg), hand_off_s=HAND_OFF_S):
            self.stats.on_dropped_stale()

    def publish_diagnostics(self) -> None:
        snapshot = self.stats.snapshot()
        problem = None if self._worker.is_alive() else "processing thread died (see log)"
        status = diagnostic_status(snapshot, f"{self.get_fully_qualified_name()}: detector",
                                   self.sensor_id, problem, self._info)
        self._diag_pub.publish(diagnostic_array([status], self.get_clock().now().nanoseconds))

    # ------------------------------------------------------------------ worker thread

    def _work(self) -> None:
        try:
            while not self._stop.is_set():
                item = self._slot.take(timeout_s=0.1)
                if item is not None:
                    self.process_message(*item)
                    self._save_flow_if_due()
        except BaseException:
            # a bug, not a bad frame: say so loudly; /diagnostics turns ERROR
            self.get_logger().fatal("processing thread died; no more outputs", once=True)
            raise

    def process_message(self, kind: str, msg: Any) -> bool:
        """Convert, run perception, publish. False (counted, logged) when the frame was bad.

        Never raises for one frame: an unexpected exception is an ``internal_error``.
        """
        try:
            return self._process(kind, msg)
        except Exception as err:  # noqa: BLE001 - one frame must never stop the worker
            self.stats.on_bad("internal_error", error=True)
            self.get_logger().error(
                f"internal error on a frame ({type(err).__name__}: {err}); frame dropped, "
                f"processing goes on\n{traceback.format_exc()}",
                throttle_duration_sec=self.config.log_throttle_s)
            return False

    def _process(self, kind: str, msg: Any) -> bool:
        t0 = time.perf_counter_ns()
        try:
            if kind == "raw":
                image = image_msg_to_bgr(msg, expected_size=self._expected_size)
            else:
                image = compressed_msg_to_bgr(msg, expected_size=self._expected_size,
                                              max_pixels=self.config.max_image_pixels,
                                              strict_jpeg=self.config.jpeg_strict,
                                              min_long_side_px=self._decode_side)
        except BadImageMessage as err:
            return self._reject(err.reason, err)
        stamp_ns = stamp_to_ns(msg.header.stamp)
        if stamp_ns == self._last_stamp_ns:
            return self._reject("repeated_stamp", ImageError(
                f"image stamp {stamp_ns!r} ns repeats the previous frame's (same frame on both"
                " image_raw and image_raw/compressed?); expected increasing stamps"))
        self._check_time(stamp_ns)
        try:
            states = self.perception.process(stamp_ns, image)
        except ImageError as err:
            return self._reject("rejected_image", err)
        except RoadsideError as err:
            return self._reject(_reason(err), err)
        self._last_stamp_ns = stamp_ns
        self._publish(states, stamp_ns, image, msg)
        age_ns: int | None = self.get_clock().now().nanoseconds - stamp_ns
        if abs(age_ns) > self.config.clock_mismatch_s * 1e9:
            self.get_logger().warning(
                f"image stamps are {age_ns * 1e-9:.3f} s from the node clock (use_sim_time "
                f"{self.get_parameter('use_sim_time').value}; more than clock_mismatch_s = "
                f"{self.config.clock_mismatch_s} s): stamp age is not meaningful and left out of"
                " /diagnostics. Replaying a bag? Run `bag_tool play --clock` with "
                "`-p use_sim_time:=true`, or play with `--restamp`.", once=True)
            age_ns = None
        self.stats.on_processed(time.perf_counter_ns() - t0, age_ns)
        return True

    def _check_time(self, stamp_ns: int) -> None:
        last = self._last_stamp_ns
        if last is None or stamp_ns >= last:
            return
        dropped = len(getattr(self.perception, "last_tracks", ()))
        reset = getattr(self.perception, "reset", None)
        if callable(reset):                  # else the tracker resets itself (on_time_backwards)
            reset()
        self.get_logger().warning(f"image stamp went back {(last - stamp_ns) * 1e-9:.3f} s "
                                  f"(bag loop?): dropping {dropped} tracks, tracking restarts")

    def _reject(self, reason: str, err: RoadsideError) -> bool:
        self.stats.on_bad(reason)
        self.get_logger().warning(f"dropped frame ({reason}): {err}",
                                  throttle_duration_sec=self.config.log_throttle_s)
        return False

    def _publish(self, states: Any, stamp_ns: int, image: Any, msg: Any) -> None:
        frame_id = self.config.frame_id
        self._pose_pub.publish(states_to_pose_array(states, frame_id, stamp_ns))
        self._json_pub.publish(String(data=states.to_json()))
        smoothed = getattr(self.perception, "last_smoothed", None)
        if self._smoothed_pub is not None and smoothed is not None:
            self._smoothed_pub.publish(String(data=smoothed.to_json()))
        self._marker_pub.publish(self._markers.build(states, frame_id, stamp_ns))
        if self._debug_pub is not None and self._debug_pub.get_subscription_count() > 0:
            overlay = annotate(image, states, self.calibration)
            self._debug_pub.publish(bgr_to_image_msg(overlay, msg.header))

    def destroy_node(self) -> None:
        if hasattr(self, "_stop"):
            self._stop.set()
            self._slot.close()
            self._worker.join(timeout=5.0)
            if not self._worker.is_alive():  # the tracker is no longer being updated
                self.save_flow_prior()
        if hasattr(self, "_log_bridge"):
            self._log_bridge.close()
        super().destroy_node()


def freeze_startup_heap() -> None:
    """Collect, then move every object alive now (modules, model, calibration: ~250k objects
    with torch loaded) to the collector's permanent generation (:func:`gc.freeze`). A full
    collection then scans only what was made after start-up; over it, it stopped the node for
    ~100-175 ms, several frames at 30 Hz (``benchmarks/results/quiet3``). Call it once the nodes
    of the process are built, before spinning."""
    gc.collect()
    gc.freeze()


def make_executor(kind: str) -> Executor:
    """The process's executor (node parameter ``executor``): ``"single_threaded"`` (default,
    rclpy's ``SingleThreadedExecutor``) or ``"events"``, rclpy's experimental ``EventsExecutor``
    (callbacks dispatched from C++). At 30 Hz its thread used 0.5 instead of 1.2-1.3 ms of CPU a
    frame, but neither the process's CPU a frame nor the image -> PoseArray latency was lower
    within the noise, and it dropped one frame stale in five 30 s runs against none
    (``benchmarks/results/quiet5``): opt-in. The detector's callbacks only store the newest
    frame (its worker thread does the rest), which either serves."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    if kind == "single_threaded":
        return SingleThreadedExecutor()
    raise ConfigError(f"parameter 'executor' = {kind!r} is invalid; expected one of "
                      f"{list(EXECUTORS)}")


def spin(executor: Executor, period_s: float = 0.1) -> None:
    """Run ``executor`` until its context shuts down (SIGINT / SIGTERM). rclpy's own executors:
    their ``spin()``; the ``EventsExecutor`` through ``spin_once(period_s)`` in a loop: its
    ``spin()`` in this rclpy neither let the worker thread run nor stopped on SIGTERM (it
    answered one frame), its ``spin_once`` does both.

    A signal shuts the context down asynchronously: when it lands while the executor builds
    its wait set, rclpy raises ``RCLError`` ("the given context is not valid") instead of
    ``ExternalShutdownException``. With the context already shut down that is the requested
    stop, not a failure; any error while the context is still valid is raised."""
    ctx = getattr(executor, "context", None) or rclpy.get_default_context()
    try:
        if isinstance(executor, SingleThreadedExecutor):
            executor.spin()
            return
        while ctx.ok():
            executor.spin_once(timeout_sec=period_s)
    except ExternalShutdownException:
        raise
    except Exception:
        if ctx.ok():
            raise


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run roadside_perception detector``; exit 1 on bad configuration."""
    rclpy.init(args=args)
    node: DetectorNode | None = None
    executor: Executor | None = None
    try:
        node = DetectorNode()
        freeze_startup_heap()
        executor = make_executor(node.config.executor)
        executor.add_node(node)
        spin(executor)
    except RoadsideError as err:
        print(f"detector: {err}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["DetectorConfig", "DetectorNode", "freeze_startup_heap", "load_perception", "main",
           "make_executor", "spin"]
