"""Message builders: rosbags typestore (ROS 2 Jazzy) dataclasses, no rclpy.

Conventions: stamps are integer nanoseconds (``stamp_ns``) and become ``header.stamp`` through
:func:`rp.stamps.split_stamp_ns` (read back with :func:`rp.stamps.stamp_to_ns`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from ..errors import BagError
from ..stamps import split_stamp_ns

COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
STRING = "std_msgs/msg/String"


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
    sec, nanosec = split_stamp_ns(stamp_ns)
    time = _t("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)
    return _t("std_msgs/msg/Header")(stamp=time, frame_id=str(frame_id))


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
