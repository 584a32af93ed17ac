"""Message builders: rosbags typestore (ROS 2 Jazzy) dataclasses, no rclpy.

Conventions: stamps are integer nanoseconds (``stamp_ns``) and become ``header.stamp`` as
``sec = stamp_ns // 1e9``, ``nanosec = stamp_ns % 1e9``. Ground poses (``pose_array``) are
``(x_m, y_m, yaw_rad)`` in frame F with z = 0 and a yaw-only quaternion.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from functools import lru_cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from ..errors import BagError

COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
STRING = "std_msgs/msg/String"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """The shared ROS 2 Jazzy typestore (built once)."""
    return get_typestore(Stores.ROS2_JAZZY)


def _t(name: str) -> Any:
    return typestore().types[name]


def header(stamp_ns: int, frame_id: str) -> Any:
    """``std_msgs/msg/Header`` for an integer-nanosecond stamp."""
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise BagError(f"header stamp_ns={stamp_ns!r} is negative; expected >= 0")
    time = _t("builtin_interfaces/msg/Time")(sec=stamp_ns // 1_000_000_000,
                                             nanosec=stamp_ns % 1_000_000_000)
    return _t("std_msgs/msg/Header")(stamp=time, frame_id=str(frame_id))


def stamp_to_ns(hdr: Any) -> int:
    """Integer nanoseconds of a message header (``header.stamp``)."""
    return int(hdr.stamp.sec) * 1_000_000_000 + int(hdr.stamp.nanosec)


def compressed_image(stamp_ns: int, frame_id: str, data: bytes, fmt: str = "jpeg") -> Any:
    """``sensor_msgs/msg/CompressedImage`` holding encoded bytes (JPEG/PNG) unchanged."""
    arr = np.frombuffer(bytes(data), dtype=np.uint8)
    return _t(COMPRESSED_IMAGE)(header=header(stamp_ns, frame_id), format=fmt, data=arr)


def image(stamp_ns: int, frame_id: str, array: np.ndarray, encoding: str = "bgr8") -> Any:
    """``sensor_msgs/msg/Image`` from an (H, W, 3) or (H, W) uint8 array."""
    a = np.ascontiguousarray(array)
    if a.dtype != np.uint8 or a.ndim not in (2, 3):
        raise BagError(f"image array dtype/shape {a.dtype!s}/{a.shape!r}; "
                       "expected uint8 (H, W[, C])")
    channels = 1 if a.ndim == 2 else a.shape[2]
    return _t(IMAGE)(header=header(stamp_ns, frame_id), height=a.shape[0], width=a.shape[1],
                     encoding=encoding, is_bigendian=0, step=a.shape[1] * channels,
                     data=a.reshape(-1))


def camera_info(stamp_ns: int, frame_id: str, width: int, height: int,
                K: Sequence[Sequence[float]] | np.ndarray, dist: Sequence[float] | np.ndarray,
                distortion_model: str = "plumb_bob") -> Any:
    """``sensor_msgs/msg/CameraInfo``: K (3, 3), D as given, R = I, P = [K | 0]."""
    k = np.asarray(K, dtype=np.float64)
    if k.shape != (3, 3):
        raise BagError(f"camera_info K shape {k.shape!r}; expected (3, 3)")
    p = np.zeros((3, 4))
    p[:, :3] = k
    roi = _t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0,
                                                 do_rectify=False)
    return _t(CAMERA_INFO)(
        header=header(stamp_ns, frame_id), height=int(height), width=int(width),
        distortion_model=distortion_model, d=np.asarray(dist, dtype=np.float64).reshape(-1),
        k=k.reshape(-1), r=np.eye(3).reshape(-1), p=p.reshape(-1), binning_x=0, binning_y=0,
        roi=roi)


def string(data: str) -> Any:
    """``std_msgs/msg/String`` (no header: the bag record stamp is the time)."""
    return _t(STRING)(data=str(data))


def pose_array(stamp_ns: int, frame_id: str,
               poses_xy_yaw: Iterable[Sequence[float]]) -> Any:
    """``geometry_msgs/msg/PoseArray`` from ``(x_m, y_m, yaw_rad)`` ground poses (z = 0)."""
    point, quat, pose = (_t("geometry_msgs/msg/Point"), _t("geometry_msgs/msg/Quaternion"),
                         _t("geometry_msgs/msg/Pose"))
    poses = []
    for row in poses_xy_yaw:
        x, y, yaw = (float(v) for v in row)
        poses.append(pose(position=point(x=x, y=y, z=0.0),
                          orientation=quat(x=0.0, y=0.0, z=float(np.sin(yaw / 2)),
                                           w=float(np.cos(yaw / 2)))))
    return _t(POSE_ARRAY)(header=header(stamp_ns, frame_id), poses=poses)
