"""Node configuration: one frozen dataclass per node, one ROS parameter per field.

Each field carries ``metadata={"description": ...}``; :func:`declare_config` declares a read-only
ROS parameter per field (default = the field default, ``ParameterDescriptor(description=...)``),
reads the values once and builds the dataclass, whose ``__post_init__`` validates. Wrong types
(e.g. a string for a double) and invalid values become :class:`ConfigError` naming the parameter.
Empty strings mean "default" where a path or id is resolved at start-up (ROS parameters cannot be
None).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from ..errors import ConfigError
from .markers import MARKER_STYLES

RELIABILITIES = ("best_effort", "reliable")
EXPECTED_SIZES = ("calibration", "any")
DEFAULT_MAX_IMAGE_PIXELS = 1 << 24  # as rp.image_decode.DEFAULT_MAX_PIXELS
# as rp.detector.BACKENDS (not imported: it pulls torch)
BACKENDS = ("auto", "torch", "onnxruntime")
MODES = ("one_stage", "two_stage")  # as rp.pipeline.MODES (not imported: keep params light)
GROUND_METHODS = ("ray_corrected", "bottom_center")  # as rp.ground_lift.GROUND_METHODS
EXECUTORS = ("events", "single_threaded")  # rp.ros.detector_node.make_executor
T = TypeVar("T")


def _f(default: Any, description: str) -> Any:
    return field(default=default, metadata={"description": description})


@dataclass(frozen=True)
class DetectorConfig:
    """Detector node parameters (see README "Topics and parameters")."""

    mode: str = _f("one_stage", "one_stage: ground-plane model (the paper's method) | "
                                "two_stage: 2-D boxes + site homography (day one at a new site)")
    model_path: str = _f("", "detector checkpoint (.pt); empty: the default model in models/"
                             " (two_stage: models/coco_yolov5n.pt)")
    calibration: str = _f("", "site calibration YAML; empty: the calibration beside the model"
                              " (<model>.calibration.yaml or calibration.yaml)")
    ground_method: str = _f("ray_corrected", "two_stage: box -> ground position: ray_corrected"
                                             " (bottom edge moved to the centre) | bottom_center")
    imgsz: int = _f(0, "two_stage: 2-D detector input size; 0: the checkpoint's (640)")
    device: str = _f("cpu", "torch device for inference, e.g. 'cpu' or 'cuda:0'")
    backend: str = _f("auto", "inference backend: auto (onnxruntime on CPU, torch on CUDA) | "
                              "torch | onnxruntime (CPU only)")
    num_threads: int = _f(0, "CPU inference threads; 0: default (onnxruntime: the CPUs "
                             "available, at most 4; torch: its own)")
    conf_threshold: float = _f(0.25, "detection score threshold in [0, 1]")
    nms_radius_m: float = _f(0.0, "centre-distance NMS radius in metres; 0: detector default")
    frame_id: str = _f("intersection", "frame_id of every output (ground frame F)")
    site_id: str = _f("", "site id in vehicle_states; empty: the calibration's site_id")
    sensor_id: str = _f("", "sensor id in vehicle_states; empty: the node's namespace + name")
    qos_reliability: str = _f("best_effort", "input QoS reliability: best_effort | reliable")
    qos_depth: int = _f(1, "input QoS history depth (keep last N), >= 1")
    publish_debug_image: bool = _f(False, "publish the annotated input on debug_image")
    marker_style: str = _f("line_strip", "vehicle markers: line_strip (footprint) | cube")
    marker_lifetime_s: float = _f(1.0, "marker lifetime in seconds; 0: until deleted")
    vehicle_height_m: float = _f(1.5, "box height of cube markers in metres")
    diagnostics_period_s: float = _f(1.0, "period of /diagnostics in seconds")
    expected_size: str = _f("calibration", "frame size admission: calibration (a frame must have"
                                           " the calibrated camera's width x height, checked"
                                           " in the JPEG/PNG header before decoding) | any")
    max_image_pixels: int = _f(DEFAULT_MAX_IMAGE_PIXELS, "refuse frames whose header declares"
                                                         " more pixels (decompression bombs)")
    jpeg_strict: bool = _f(True, "refuse JPEG frames that libjpeg warns about (damaged data);"
                                 " false: process them as decoded (for cameras whose JPEGs"
                                 " always carry a benign warning)")
    reduced_decode: bool = _f(True, "one_stage: decode a JPEG frame at least twice the model's "
                                    "input size at 1/2, 1/4 or 1/8 scale (libjpeg's reduced "
                                    "DCT; not with publish_debug_image); false: full size")
    executor: str = _f("single_threaded", "the process's rclpy executor: single_threaded "
                                          "(rclpy's) | events (rclpy.experimental."
                                          "EventsExecutor, experimental: no gain measured)")
    log_throttle_s: float = _f(5.0, "minimum seconds between repeated bad-frame warnings")
    latency_window: int = _f(300, "frames in the latency percentile window")
    smoothing_lag_s: float = _f(0.0, "> 0: also publish fixed-lag (RTS) smoothed states, this "
                                "many seconds late, on vehicle_states_smoothed; 0: off")
    flow_prior_file: str = _f("", "JSON file of the tracker's site flow prior "
                                  "(rp.tracking.flow): loaded at start if it exists, written "
                                  "at shutdown; empty: learned anew at every start")
    flow_prior_save_period_s: float = _f(300.0, "with flow_prior_file: also written every "
                                         "this many seconds by the processing thread (a "
                                         "killed node keeps most of its learning); 0: at "
                                         "shutdown only")
    clock_mismatch_s: float = _f(10.0, "a |node clock - image stamp| beyond this many seconds "
                                       "marks the stamp age not meaningful (replayed bag without"
                                       " --clock/use_sim_time)")

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            _bad("mode", self.mode, f"one of {list(MODES)}")
        if self.ground_method not in GROUND_METHODS:
            _bad("ground_method", self.ground_method, f"one of {list(GROUND_METHODS)}")
        if self.imgsz < 0 or self.imgsz % 32:
            _bad("imgsz", self.imgsz, "0 or a positive multiple of 32")
        if self.qos_reliability not in RELIABILITIES:
            _bad("qos_reliability", self.qos_reliability, f"one of {list(RELIABILITIES)}")
        if self.backend not in BACKENDS:
            _bad("backend", self.backend, f"one of {list(BACKENDS)}")
        if self.executor not in EXECUTORS:
            _bad("executor", self.executor, f"one of {list(EXECUTORS)}")
        if self.expected_size not in EXPECTED_SIZES:
            _bad("expected_size", self.expected_size, f"one of {list(EXPECTED_SIZES)}")
        if self.max_image_pixels < 1:
            _bad("max_image_pixels", self.max_image_pixels, "an integer >= 1")
        if self.num_threads < 0:
            _bad("num_threads", self.num_threads, "an integer >= 0 (0: library default)")
        if self.qos_depth < 1:
            _bad("qos_depth", self.qos_depth, "an integer >= 1")
        if not 0.0 <= self.conf_threshold <= 1.0:
            _bad("conf_threshold", self.conf_threshold, "a number in [0, 1]")
        if not (math.isfinite(self.nms_radius_m) and self.nms_radius_m >= 0.0):
            _bad("nms_radius_m", self.nms_radius_m, "a finite number >= 0 (0: detector default)")
        if self.marker_style not in MARKER_STYLES:
            _bad("marker_style", self.marker_style, f"one of {list(MARKER_STYLES)}")
        if not (math.isfinite(self.flow_prior_save_period_s)
                and self.flow_prior_save_period_s >= 0.0):
            _bad("flow_prior_save_period_s", self.flow_prior_save_period_s,
                 "a finite number of seconds >= 0 (0: at shutdown only)")
        if not (math.isfinite(self.smoothing_lag_s) and 0.0 <= self.smoothing_lag_s <= 10.0):
            _bad("smoothing_lag_s", self.smoothing_lag_s, "seconds in [0, 10] (0: off)")
        for name in ("marker_lifetime_s", "log_throttle_s"):
            if not getattr(self, name) >= 0.0:
                _bad(name, getattr(self, name), "a number >= 0")
        for name in ("vehicle_height_m", "diagnostics_period_s", "clock_mismatch_s"):
            if not getattr(self, name) > 0.0:
                _bad(name, getattr(self, name), "a number > 0")
        if self.latency_window < 1:
            _bad("latency_window", self.latency_window, "an integer >= 1")
        if not self.frame_id:
            _bad("frame_id", self.frame_id, "a non-empty frame name")

    def input_qos(self) -> QoSProfile:
        """qos_profile_sensor_data with this config's reliability and depth."""
        qos = QoSProfile(depth=self.qos_depth, history=qos_profile_sensor_data.history,
                         durability=qos_profile_sensor_data.durability,
                         reliability=(ReliabilityPolicy.BEST_EFFORT
                                      if self.qos_reliability == "best_effort"
                                      else ReliabilityPolicy.RELIABLE))
        return qos


def _bad(name: str, value: object, expected: str) -> None:
    raise ConfigError(f"parameter {name!r} = {value!r} is invalid; expected {expected}")


def declare_config(node: Node, cls: type[T]) -> T:
    """Declare one read-only parameter per field of ``cls`` on ``node`` and build ``cls``.

    Parameters are declared with dynamic typing and checked here, so an integer given for a
    float field (``-p conf_threshold:=1``) is accepted; other type mismatches are ConfigError.
    """
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        descriptor = ParameterDescriptor(description=f.metadata.get("description", ""),
                                         read_only=True, dynamic_typing=True)
        try:
            param = node.declare_parameter(f.name, f.default, descriptor)
        except (InvalidParameterTypeException, InvalidParameterValueException) as err:
            raise ConfigError(f"parameter {f.name!r}: {err}") from err
        values[f.name] = _coerce(f.name, param.value, type(f.default))
    return cls(**values)


def _coerce(name: str, value: object, expected: type) -> object:
    if expected is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, expected) and not (expected is int and isinstance(value, bool)):
        return value
    raise ConfigError(f"parameter {name!r} = {value!r} has type {type(value).__name__};"
                      f" expected {expected.__name__}")


def describe(cls: type) -> list[tuple[str, str, object, str]]:
    """(name, type, default, description) per field: the README parameter table."""
    return [(f.name, type(f.default).__name__, f.default, f.metadata.get("description", ""))
            for f in dataclasses.fields(cls)]
