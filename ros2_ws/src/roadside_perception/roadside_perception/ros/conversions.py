"""ROS message <-> core value conversion (images, stamps, vehicle states).

Conventions
- Image messages -> (H, W, 3) uint8 BGR through :mod:`rp.image_decode` (re-exported here), the
  one decoder shared with the bag tool; ``bgr_to_image_msg`` is the way back (debug image).
- Stamps are integer nanoseconds (``stamp_ns``); ``builtin_interfaces/Time`` only at the edge.
- Yaw ``yaw_rad`` (frame F, CCW from +x) <-> quaternion about +z.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray, Quaternion
from roadside_msgs_py import is_vehicle
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from .. import geometry
from ..errors import ImageError
from ..image_decode import (  # noqa: F401  (re-exported: the node's decoders live in the core)
    BAD_FRAME_REASONS,
    SUPPORTED_ENCODINGS,
    BadImageMessage,
    compressed_msg_to_bgr,
    image_msg_to_bgr,
)
from ..stamps import split_stamp_ns, stamp_to_ns  # noqa: F401  (stamp_to_ns re-exported)

# --------------------------------------------------------------------------- stamps, yaw

def ns_to_stamp(stamp_ns: int) -> Time:
    """Integer nanoseconds -> ``builtin_interfaces/Time`` (:func:`rp.stamps.split_stamp_ns`)."""
    sec, nanosec = split_stamp_ns(stamp_ns)
    return Time(sec=sec, nanosec=nanosec)


def make_header(stamp_ns: int, frame_id: str) -> Header:
    return Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)


def yaw_to_quaternion(yaw_rad: float) -> Quaternion:
    """Rotation by ``yaw_rad`` about +z as a ``geometry_msgs/Quaternion``
    (:func:`rp.geometry.yaw_to_quaternion`)."""
    x, y, z, w = geometry.yaw_to_quaternion(yaw_rad)
    return Quaternion(x=x, y=y, z=z, w=w)


def quaternion_to_yaw(q: Quaternion) -> float:
    """Yaw about +z of a ``geometry_msgs/Quaternion`` (:func:`rp.geometry.quaternion_to_yaw`)."""
    return geometry.quaternion_to_yaw(q.x, q.y, q.z, q.w)


# --------------------------------------------------------------------------- raw images

def bgr_to_image_msg(image_bgr: np.ndarray, header: Header) -> Image:
    """(H, W, 3) uint8 BGR array -> ``sensor_msgs/Image`` (bgr8, tightly packed; one copy)."""
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or image_bgr.dtype != np.uint8:
        raise ImageError(f"debug image has shape {image_bgr.shape!r} dtype {image_bgr.dtype!s};"
                         " expected (H, W, 3) uint8")
    height, width = image_bgr.shape[:2]
    msg = Image(header=header, height=height, width=width, encoding="bgr8", is_bigendian=0,
                step=width * 3)
    msg.data = np.ascontiguousarray(image_bgr).tobytes()
    return msg


# --------------------------------------------------------------------------- compressed images

# --------------------------------------------------------------------------- vehicle states

def states_to_pose_array(states: object, frame_id: str, stamp_ns: int) -> PoseArray:
    """``VehicleStateArray`` -> ``geometry_msgs/PoseArray``: (x_m, y_m, 0), yaw about +z.

    Vehicles only (``car``, ``truck``, ``bus``, ``motorcycle``): consumers of this topic read
    every pose as a vehicle; pedestrians and cyclists are in ``vehicle_states`` with their
    class."""
    poses = [_pose(v.x_m, v.y_m, 0.0, v.yaw_rad) for v in _vehicles(states)
             if is_vehicle(getattr(v, "object_class", "car"))]
    return PoseArray(header=make_header(stamp_ns, frame_id), poses=poses)


def _pose(x_m: float, y_m: float, z_m: float, yaw_rad: float) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = float(x_m), float(y_m), float(z_m)
    pose.orientation = yaw_to_quaternion(yaw_rad)
    return pose


def _vehicles(states: object) -> Iterable:
    return getattr(states, "vehicles", ())
