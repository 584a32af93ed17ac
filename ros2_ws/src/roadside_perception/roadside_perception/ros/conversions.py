"""ROS message <-> core value conversion (images, stamps, vehicle states).

Conventions
- Images leave this module as ``np.ndarray`` of shape (H, W, 3), dtype uint8, **BGR** channel
  order (what :meth:`rp.pipeline.Perception.process` takes). Raw ``sensor_msgs/Image`` frames
  become *views* of the message buffer wherever the encoding allows (no copy): the row padding
  (``step``) is sliced away, RGB is reversed with a negative stride, the alpha channel of
  rgba8/bgra8 is sliced off, mono8 is broadcast to three channels (read-only view). Callers must
  not write into the result.
- ``is_bigendian`` is ignored: every supported encoding is 8-bit.
- ``sensor_msgs/CompressedImage`` (JPEG, PNG; ``format`` as written by image_transport, e.g.
  ``"jpeg"`` or ``"bgr8; jpeg compressed bgr8"``) is decoded with ``cv2.imdecode`` (a copy).
- A frame that cannot be used raises :class:`BadImageMessage` (an :class:`ImageError`) whose
  ``reason`` is one of :data:`BAD_FRAME_REASONS`; the node counts frames per reason.
- Stamps are integer nanoseconds (``stamp_ns``); ``builtin_interfaces/Time`` only at the edge.
- Yaw ``yaw_rad`` (frame F, CCW from +x) <-> quaternion about +z.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray, Quaternion
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Header

from ..errors import ImageError

#: channels and the BGR view recipe per supported raw encoding
_ENCODINGS: dict[str, int] = {
    "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono8": 1, "8UC3": 3, "8UC1": 1,
}
SUPPORTED_ENCODINGS: tuple[str, ...] = tuple(_ENCODINGS)

BAD_FRAME_REASONS: tuple[str, ...] = (
    "zero_size", "bad_step", "data_length", "unknown_encoding", "unknown_format",
    "corrupt_compressed",
)

_JPEG_SOI = b"\xff\xd8\xff"
_JPEG_EOI = b"\xff\xd9"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: bytes after the JPEG end-of-image marker that some encoders append (padding)
_JPEG_TRAILER_MAX = 64


class BadImageMessage(ImageError):
    """An image message the node drops; ``reason`` is one of :data:`BAD_FRAME_REASONS`."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


# --------------------------------------------------------------------------- stamps, yaw

def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(stamp_ns: int) -> Time:
    """Integer nanoseconds -> ``builtin_interfaces/Time`` (nanosec in [0, 1e9))."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def make_header(stamp_ns: int, frame_id: str) -> Header:
    return Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)


def yaw_to_quaternion(yaw_rad: float) -> Quaternion:
    """Rotation by ``yaw_rad`` about +z as a unit quaternion (x, y, z, w)."""
    half = 0.5 * float(yaw_rad)
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def quaternion_to_yaw(q: Quaternion) -> float:
    """Yaw about +z of a quaternion (the z-rotation part; exact for pure yaw)."""
    siny = 2.0 * (q.w * q.z + q.x * q.y)
    cosy = 1.0 - 2.0 * (q.y * q.y + q.z * q.z)
    return math.atan2(siny, cosy)


# --------------------------------------------------------------------------- raw images

def image_msg_to_bgr(msg: Image) -> np.ndarray:
    """``sensor_msgs/Image`` -> (H, W, 3) uint8 BGR view of ``msg.data`` (see module doc).

    Raises :class:`BadImageMessage` for zero size, an unknown encoding, a ``step`` shorter than a
    row, or ``len(data) != step * height``.
    """
    height, width, step, encoding = int(msg.height), int(msg.width), int(msg.step), msg.encoding
    if height <= 0 or width <= 0:
        raise BadImageMessage("zero_size", f"image has size {width!r}x{height!r} (width x height);"
                              " expected both > 0")
    channels = _ENCODINGS.get(encoding)
    if channels is None:
        raise BadImageMessage("unknown_encoding", f"image encoding {encoding!r} is not supported;"
                              f" expected one of {list(SUPPORTED_ENCODINGS)}")
    row_bytes = width * channels
    if step < row_bytes:
        raise BadImageMessage("bad_step", f"image step {step!r} < width * channels = {row_bytes}"
                              f" ({encoding}, width {width})")
    buf = np.frombuffer(msg.data, dtype=np.uint8)
    if buf.size != step * height:
        raise BadImageMessage("data_length", f"image data has {buf.size!r} bytes; expected step *"
                              f" height = {step} * {height} = {step * height}")
    rows = buf.reshape(height, step)[:, :row_bytes]       # drop row padding, still a view
    pixels = rows.reshape(height, width, channels)         # view: the last axis is contiguous
    return _to_bgr_view(pixels, encoding)


def _to_bgr_view(pixels: np.ndarray, encoding: str) -> np.ndarray:
    if encoding in ("bgr8", "8UC3"):
        return pixels
    if encoding == "rgb8":
        return pixels[..., ::-1]
    if encoding == "bgra8":
        return pixels[..., :3]
    if encoding == "rgba8":
        return pixels[..., 2::-1]
    return np.broadcast_to(pixels, (*pixels.shape[:2], 3))  # mono8 / 8UC1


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

def compressed_msg_to_bgr(msg: CompressedImage) -> np.ndarray:
    """``sensor_msgs/CompressedImage`` (JPEG or PNG) -> (H, W, 3) uint8 BGR (decoded copy).

    ``format`` may be empty (the container is sniffed), ``"jpeg"``/``"jpg"``/``"png"``, or the
    image_transport form ``"<enc>; <jpeg|png> compressed <enc>"``. Raises
    :class:`BadImageMessage` (``zero_size``, ``unknown_format``, ``corrupt_compressed``).
    """
    buf = np.frombuffer(msg.data, dtype=np.uint8)
    if buf.size == 0:
        raise BadImageMessage("zero_size", f"compressed image (format {msg.format!r}) has no data")
    kind = _compressed_kind(msg.format, buf)
    head = buf[:8].tobytes()
    if kind == "jpeg":
        tail = buf[-_JPEG_TRAILER_MAX:].tobytes()
        if not head.startswith(_JPEG_SOI) or _JPEG_EOI not in tail:
            raise BadImageMessage("corrupt_compressed", f"JPEG data ({buf.size} bytes) lacks the "
                                  f"start/end markers (starts {head[:4]!r}, ends {tail[-4:]!r});"
                                  " truncated or not JPEG")
    elif not head.startswith(_PNG_MAGIC):
        raise BadImageMessage("corrupt_compressed", f"PNG data starts with {head!r}; expected the"
                              f" PNG signature {_PNG_MAGIC!r}")
    image = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if image is None or image.size == 0:
        raise BadImageMessage("corrupt_compressed", f"cv2.imdecode could not decode {buf.size}"
                              f" bytes of {kind} (format {msg.format!r})")
    return image


def _compressed_kind(fmt: str, buf: np.ndarray) -> str:
    text = fmt.lower()
    if not text.strip():
        head = buf[:8].tobytes()
        if head.startswith(_PNG_MAGIC):
            return "png"
        if head.startswith(_JPEG_SOI):
            return "jpeg"
        raise BadImageMessage("unknown_format", f"compressed image has an empty format and data"
                              f" starting {head!r}; expected JPEG or PNG")
    if "jpeg" in text or "jpg" in text:
        return "jpeg"
    if "png" in text:
        return "png"
    raise BadImageMessage("unknown_format", f"compressed image format {fmt!r} is not supported;"
                          " expected 'jpeg' or 'png' (optionally image_transport style"
                          " '<enc>; jpeg compressed <enc>')")


# --------------------------------------------------------------------------- vehicle states

def states_to_pose_array(states: object, frame_id: str, stamp_ns: int) -> PoseArray:
    """``VehicleStateArray`` -> ``geometry_msgs/PoseArray``: (x_m, y_m, 0), yaw about +z."""
    poses = [_pose(v.x_m, v.y_m, 0.0, v.yaw_rad) for v in _vehicles(states)]
    return PoseArray(header=make_header(stamp_ns, frame_id), poses=poses)


def _pose(x_m: float, y_m: float, z_m: float, yaw_rad: float) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = float(x_m), float(y_m), float(z_m)
    pose.orientation = yaw_to_quaternion(yaw_rad)
    return pose


def _vehicles(states: object) -> Iterable:
    return getattr(states, "vehicles", ())
