"""Helpers for the rclpy tests: a per-test graph harness, a fake Perception, message makers.

:class:`RosHarness` owns a Context (never the global one), an executor and a probe node for test
publishers and subscribers; ``spin_until(pred)`` spins the executor until ``pred()`` or a timeout.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from roadside_msgs_py import Header, TrackStatus, VehicleState, VehicleStateArray

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class RosHarness:
    def __init__(self, ctx: Context) -> None:
        self.ctx = ctx
        self.executor = SingleThreadedExecutor(context=ctx)
        self.probe = Node("probe", context=ctx)
        self.executor.add_node(self.probe)
        self._nodes: list[Node] = [self.probe]

    def add_node(self, node: Node) -> Node:
        self.executor.add_node(node)
        self._nodes.append(node)
        return node

    def collect(self, msg_type: Any, topic: str, qos: QoSProfile = RELIABLE) -> list[Any]:
        """Subscribe the probe to ``topic``; received messages are appended to the list."""
        got: list[Any] = []
        self.probe.create_subscription(msg_type, topic, got.append, qos)
        return got

    def publisher(self, msg_type: Any, topic: str, qos: QoSProfile = RELIABLE) -> Any:
        return self.probe.create_publisher(msg_type, topic, qos)

    def spin_until(self, pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return pred()

    def wait_matched(self, pub: Any, timeout_s: float = 5.0) -> None:
        assert self.spin_until(lambda: pub.get_subscription_count() > 0, timeout_s), (
            f"no subscriber matched {pub.topic_name} within {timeout_s} s")

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        for node in reversed(self._nodes):
            node.destroy_node()
        self.ctx.try_shutdown()


class FakePerception:
    """Stands in for rp.pipeline.Perception; states are a function of pixel (0, 0).

    Vehicles: ``n = round(green / 64) % 4`` of them (robust to JPEG), track ids 1..n, vehicle k
    at x = blue + k, y = red, yaw 0.5 rad, moving at (1, 0) m/s. ``delay_s``: a slow model.
    """

    def __init__(self, delay_s: float = 0.0, site_id: str = "test-site",
                 sensor_id: str = "cam0") -> None:
        self.delay_s = delay_s
        self.site_id, self.sensor_id = site_id, sensor_id
        self.calls: list[tuple[int, tuple[int, ...]]] = []
        self.resets = 0

    def process(self, stamp_ns: int, image_bgr: np.ndarray) -> VehicleStateArray:
        self.calls.append((stamp_ns, tuple(image_bgr.shape)))
        if self.delay_s:
            time.sleep(self.delay_s)
        b, g, r = (int(c) for c in image_bgr[0, 0])
        vehicles = tuple(
            VehicleState(track_id=k, x_m=float(b + k), y_m=float(r), yaw_rad=0.5, width_m=1.8,
                         length_m=4.5, speed_mps=1.0, vx_mps=1.0, vy_mps=0.0, yaw_rate_rps=0.0,
                         score=0.9, pos_std_m=0.3, vel_std_mps=0.2, age=1,
                         status=TrackStatus.CONFIRMED)
            for k in range(1, round(g / 64) % 4 + 1))
        return VehicleStateArray(header=Header(stamp_ns=stamp_ns, frame_id="intersection"),
                                 site_id=self.site_id, sensor_id=self.sensor_id,
                                 vehicles=vehicles)

    def reset(self) -> None:
        self.resets += 1


def bgr_frame(b: int, n: int, r: int, height: int = 24, width: int = 32) -> np.ndarray:
    """A (H, W, 3) uint8 BGR frame whose pixel (0, 0) is (b, 64 n, r), noise elsewhere.

    FakePerception turns it into ``n`` vehicles at x = b + k, y = r.
    """
    assert 0 <= n <= 3, n
    g = 64 * n
    rng = np.random.default_rng(b * 65536 + g * 256 + r)
    image = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    image[0, 0] = (b, g, r)
    return image


def image_msg(image_bgr: np.ndarray, stamp_ns: int, encoding: str = "bgr8", pad: int = 0,
              frame_id: str = "roadside_camera") -> Any:
    """sensor_msgs/Image of a BGR array in ``encoding`` with ``pad`` bytes of row padding."""
    import cv2
    from roadside_perception.ros.conversions import make_header
    from sensor_msgs.msg import Image

    convert = {"bgr8": None, "rgb8": cv2.COLOR_BGR2RGB, "bgra8": cv2.COLOR_BGR2BGRA,
               "rgba8": cv2.COLOR_BGR2RGBA, "mono8": cv2.COLOR_BGR2GRAY}[encoding]
    pixels = image_bgr if convert is None else cv2.cvtColor(image_bgr, convert)
    height, width = pixels.shape[:2]
    rows = pixels.reshape(height, -1)
    step = rows.shape[1] + pad
    padded = np.zeros((height, step), np.uint8)
    padded[:, :rows.shape[1]] = rows
    msg = Image(header=make_header(stamp_ns, frame_id), height=height, width=width,
                encoding=encoding, is_bigendian=0, step=step)
    msg.data = padded.tobytes()
    return msg


def compressed_msg(image_bgr: np.ndarray, stamp_ns: int, fmt: str = "jpeg",
                   frame_id: str = "roadside_camera") -> Any:
    import cv2
    from roadside_perception.ros.conversions import make_header
    from sensor_msgs.msg import CompressedImage

    ok, buf = cv2.imencode(".png" if "png" in fmt else ".jpg", image_bgr)
    assert ok
    return CompressedImage(header=make_header(stamp_ns, frame_id), format=fmt,
                           data=buf.tobytes())


def calibration_doc(site_id: str = "test-site") -> dict:
    """A site calibration (YAML dict): 640x480 pinhole 30 m south of F's origin, 12 m up."""
    from roadside_perception.geometry import CameraPose

    k = [[400.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]]
    pose = CameraPose.from_look_at([0.0, -30.0, 12.0], [0.0, 5.0, 0.0])
    return {"format": "roadside-calibration", "version": 1, "site_id": site_id,
            "frame_id": "intersection",
            "camera": {"model": "pinhole", "width": 640, "height": 480, "K": k, "dist": []},
            "pose": {"position_m": pose.position_m.tolist(),
                     "R_world_cam": pose.R_world_cam.tolist()},
            "homography": {"H_ground_to_cam": pose.H_ground_to_cam(np.array(k)).tolist()},
            "fov": {"max_range_m": 80.0},
            "grid": {"x_min_m": -32, "x_max_m": 32, "y_min_m": -32, "y_max_m": 32}}


class BackgroundRun:
    """``fn(*args, context=<own Context>, **kwargs)`` in a daemon thread (a player, a recorder).

    ``stop()`` shuts the Context down (the run ends as on Ctrl-C) and joins the thread, so a
    failing test never leaves a thread inside rclpy at interpreter exit.
    """

    def __init__(self, fn: Callable[..., int], *args: Any, **kwargs: Any) -> None:
        import threading

        self.ctx = Context()
        self.ctx.init()
        self.result: list[int] = []
        self.thread = threading.Thread(
            target=lambda: self.result.append(fn(*args, context=self.ctx, **kwargs)),
            daemon=True)
        self.thread.start()

    def done(self) -> bool:
        return not self.thread.is_alive()

    def stop(self, timeout_s: float = 10.0) -> None:
        self.ctx.try_shutdown()
        self.thread.join(timeout_s)
