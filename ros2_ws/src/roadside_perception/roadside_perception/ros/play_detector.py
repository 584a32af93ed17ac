"""``bag_tool play --mode``: a recorded bag played into a detector node in the chosen mode.

    bag_tool play bags/sample/bag --mode two_stage --clock
    bag_tool play site.mcap --mode one_stage --model models/site.pt --calibration site.yaml

The player (:mod:`rp.ros.bag_play`, unchanged) and one ``detector`` node share the process and
its executor, as the ``detectors`` composition does. The detector is exactly the node that
``ros2 run roadside_perception detector`` starts (:class:`~rp.ros.detector_node.DetectorNode`,
parameters :class:`~rp.ros.params.DetectorConfig`) with ``mode`` set, so what it publishes is what
the live node publishes on that camera: ``vehicles``, ``vehicle_states``, ``vehicle_markers``,
``/diagnostics``.

Placement: the node subscribes to one played image topic (``image_topic``, or the only image
topic of the bag), in that topic's namespace: ``/camera/image_raw/compressed`` gives the node
``/camera/detector`` with outputs ``/camera/vehicle_states`` ...; a topic with another name is
remapped onto the node's input, and the node's other image input is remapped away so a bag with
both raw and compressed images never feeds it the same frame twice.

Calibration: ``calibration``, else the ``calibration.yaml`` beside the bag directory (the layout
of ``bags/sample`` and of synthetic runs), else the node's own default (the one beside the
model). With ``clock_hz`` (``--clock``) the node runs on ``use_sim_time``, so its stamp ages in
``/diagnostics`` are measured against bag time. When the bag has been played the player waits
for the node to finish the frames it has received (bounded), then prints one summary line.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from ..errors import ConfigError

COMPRESSED = "sensor_msgs/msg/CompressedImage"
RAW = "sensor_msgs/msg/Image"
_INPUTS = {COMPRESSED: "image_raw/compressed", RAW: "image_raw"}
SETTLE_S = 0.5  # finish(): no new frame for this long = the last frames have arrived


def pick_image_topic(played: Mapping[str, tuple[str, str]],
                     image_topic: str | None = None) -> tuple[str, str]:
    """(resolved topic, message type) the detector reads, among ``played``.

    ``played``: bag topic -> (name it is published under, message type). ``image_topic`` may
    name either the bag's topic or the published (remapped) name.
    """
    images = {t: v for t, v in played.items() if v[1] in _INPUTS}
    if image_topic is not None:
        for topic, (name, msgtype) in played.items():
            if image_topic in (topic, name):
                if msgtype not in _INPUTS:
                    raise ConfigError(f"play --image-topic {image_topic!r} is a {msgtype}; "
                                      "expected sensor_msgs/msg/Image or CompressedImage")
                return name, msgtype
        raise ConfigError(f"play --image-topic {image_topic!r} is not among the played topics "
                          f"{sorted(played)}")
    if not images:
        raise ConfigError("play --mode needs an image topic (sensor_msgs/msg/Image or "
                          f"CompressedImage) among the played topics; got {sorted(played)}")
    if len(images) > 1:
        raise ConfigError(f"play --mode: the bag has {len(images)} image topics "
                          f"{sorted(images)}; choose the detector's with --image-topic")
    return next(iter(images.values()))


def detector_placement(topic: str, msgtype: str) -> tuple[str, list[str]]:
    """(namespace, rcl remap arguments) that make a detector node read ``topic``."""
    own = _INPUTS[msgtype]
    suffix = "/" + own
    if topic.endswith(suffix):
        namespace = topic[:-len(suffix)] or "/"
    else:
        namespace = topic.rsplit("/", 1)[0] or "/"
    remaps = ["-r", f"{own}:={topic}"]
    for other in _INPUTS.values():
        if other != own:   # the other input listens on a private name nothing publishes
            remaps += ["-r", f"{other}:=~/unused/{other}"]
    return namespace, remaps


class PlayDetector:
    """The companion of a :func:`~rp.ros.bag_play.run_play`: start() makes the detector node
    once the player's publishers exist, finish() waits for it and prints the summary."""

    def __init__(self, mode: str, *, bag: Path | str, model: Path | str | None = None,
                 calibration: Path | str | None = None, ground_method: str | None = None,
                 image_topic: str | None = None, params_file: Path | str | None = None,
                 use_sim_time: bool = False, drain_timeout_s: float = 30.0,
                 out: IO[str] | None = None) -> None:
        if mode not in ("one_stage", "two_stage"):
            raise ConfigError(f"play --mode {mode!r}: expected one_stage or two_stage")
        self.mode, self.model, self.ground_method = mode, model, ground_method
        self.calibration = calibration if calibration is not None else _beside(Path(bag))
        self.image_topic, self.params_file = image_topic, params_file
        self.use_sim_time, self.drain_timeout_s = use_sim_time, drain_timeout_s
        self.out = out or sys.stderr
        self.node: Any = None
        self.report: dict[str, Any] = {}   # what ran and its final counters (after finish)

    def start(self, context: Any, played: Mapping[str, tuple[str, str]]) -> Sequence[Any]:
        from rclpy.parameter import Parameter

        from .detector_node import DetectorNode

        topic, msgtype = pick_image_topic(played, self.image_topic)
        namespace, remaps = detector_placement(topic, msgtype)
        cli = ["--ros-args", *remaps]
        if self.params_file is not None:
            if not Path(self.params_file).is_file():
                raise ConfigError(f"play --params-file {str(self.params_file)!r}: no such file")
            cli += ["--params-file", str(self.params_file)]
        overrides = [Parameter("mode", value=self.mode),
                     Parameter("use_sim_time", value=self.use_sim_time)]
        for name, value in (("model_path", self.model), ("calibration", self.calibration),
                            ("ground_method", self.ground_method)):
            if value is not None:
                overrides.append(Parameter(name, value=str(value)))
        self.node = DetectorNode(context=context, namespace=namespace, cli_args=cli,
                                 parameter_overrides=overrides)
        info = self.node._info
        self.report = {"node": self.node.get_fully_qualified_name(), "mode": self.mode,
                       "input": topic, "outputs": self.node.resolve_topic_name("vehicle_states"),
                       "model_path": info["model_path"],
                       "calibration_path": info["calibration_path"],
                       "use_sim_time": self.node.get_parameter("use_sim_time").value}
        r = self.report
        print(f"play: detector {r['node']} (mode {self.mode}, model {r['model_path']}, "
              f"calibration {r['calibration_path']}) reads {topic}, publishes {r['outputs']}",
              file=self.out)
        return [self.node]

    def finish(self) -> None:
        """Wait (bounded) until every received frame is processed, dropped or rejected."""
        if self.node is None:
            return
        # the player has handed every frame to DDS, but the last ones may still be on their way
        # to the node: done only once nothing is pending AND no frame arrived for SETTLE_S
        now = time.monotonic()
        deadline, last_change, last_received = now + self.drain_timeout_s, now, -1
        while True:
            s = self.node.stats.snapshot()
            now = time.monotonic()
            if s.frames_received != last_received:
                last_received, last_change = s.frames_received, now
            pending = (s.frames_received - s.frames_processed - s.frames_dropped_stale
                       - s.bad_frames_total)
            settled = pending <= 0 and now - last_change >= SETTLE_S
            if settled or now > deadline or not self.node._worker.is_alive():
                break
            time.sleep(0.05)
        self.report["stats"] = s
        bad = f", bad {dict(s.bad_frames)}" if s.bad_frames else ""
        late = f", {pending} still in processing" if pending > 0 else ""
        print(f"play: detector received {s.frames_received} frames, processed "
              f"{s.frames_processed}, dropped {s.frames_dropped_stale} stale (newest frame "
              f"wins){bad}{late}", file=self.out)


def _beside(bag: Path) -> Path | None:
    """``calibration.yaml`` beside a bag directory / .mcap (bags/sample, synthetic runs)."""
    for d in (bag.parent, bag) if bag.is_dir() else (bag.parent,):
        if (d / "calibration.yaml").is_file():
            return d / "calibration.yaml"
    return None


__all__ = ["PlayDetector", "detector_placement", "pick_image_topic"]
