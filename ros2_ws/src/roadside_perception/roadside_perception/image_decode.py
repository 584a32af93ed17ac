"""Image messages -> BGR arrays, for any object with the ``sensor_msgs`` field names.

The one decoder of ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` contents: the node
(rclpy messages, :mod:`rp.ros.conversions`) and the bag tool (rosbags dataclasses,
:mod:`rp.evaluation.frames`) both call it, so a frame is judged the same way live and offline.
It reads only the fields (``height, width, step, encoding, data`` / ``format, data``) and never
imports rclpy.

- Raw frames become *views* of the message buffer wherever the encoding allows (no copy): the
  row padding (``step``) is sliced away, RGB is reversed with a negative stride, the alpha channel
  of rgba8/bgra8 is sliced off, mono8 is broadcast to three channels (read-only view). Callers
  must not write into the result. ``is_bigendian`` is ignored: every supported encoding is 8-bit.
- Compressed frames (JPEG, PNG; ``format`` as written by image_transport, e.g. ``"jpeg"`` or
  ``"bgr8; jpeg compressed bgr8"``) are decoded with ``cv2.imdecode`` (a copy).
- A frame that cannot be used raises :class:`BadImageMessage` (an :class:`ImageError`) whose
  ``reason`` is one of :data:`BAD_FRAME_REASONS`.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .errors import ImageError

__all__ = ["BAD_FRAME_REASONS", "SUPPORTED_ENCODINGS", "BadImageMessage", "compressed_msg_to_bgr",
           "image_msg_to_bgr"]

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



def image_msg_to_bgr(msg: Any) -> np.ndarray:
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


def compressed_msg_to_bgr(msg: Any) -> np.ndarray:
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
