"""Foxglove image schemas read as their ``sensor_msgs`` equivalents (no rclpy).

MCAP files written by Foxglove / Lichtblick tools and the Foxglove SDK carry images as
``foxglove.CompressedImage`` (``timestamp, frame_id, data, format``) and ``foxglove.RawImage``
(``timestamp, frame_id, width, height, encoding, step, data``). Supported here:

- JSON message encoding (schema encoding ``jsonschema``): ``data`` is base64, ``timestamp`` is
  ``{"sec": s, "nsec": ns}``;
- ROS 2 CDR of ``foxglove_msgs/msg/CompressedImage`` / ``RawImage`` (decoded with the schema
  stored in the file, then mapped here).

Each becomes a ``sensor_msgs/msg/CompressedImage`` / ``Image`` typestore dataclass whose header
stamp is the Foxglove ``timestamp``, so the decoder, ``eval`` and ``play`` treat it as a ROS image.
Protobuf and FlatBuffers encodings are not decoded (the reader names the encoding when it skips
them).
"""

from __future__ import annotations

import base64
import binascii
import json
from typing import Any

import numpy as np

from ..errors import BagError
from ..stamps import NS_PER_S
from .messages import COMPRESSED_IMAGE, IMAGE, _t, header

#: Foxglove schema name (JSON) or ROS 2 type -> the sensor_msgs type it is read as
FOXGLOVE_IMAGE_TYPES: dict[str, str] = {
    "foxglove.CompressedImage": COMPRESSED_IMAGE,
    "foxglove.RawImage": IMAGE,
    "foxglove_msgs/msg/CompressedImage": COMPRESSED_IMAGE,
    "foxglove_msgs/msg/RawImage": IMAGE,
}
JSON_TYPES = ("foxglove.CompressedImage", "foxglove.RawImage")


def _get(doc: Any, key: str) -> Any:
    if isinstance(doc, dict):
        if key not in doc:
            raise BagError(f"missing field {key!r}")
        return doc[key]
    return getattr(doc, key)


def _stamp_ns(ts: Any) -> int:
    sec, nsec = int(_get(ts, "sec")), int(_get(ts, "nsec" if isinstance(ts, dict)
                                               else "nanosec"))
    if sec < 0 or not 0 <= nsec < NS_PER_S:
        raise BagError(f"timestamp sec={sec!r}, nsec={nsec!r}; expected sec >= 0 and "
                       "0 <= nsec < 1e9")
    return sec * NS_PER_S + nsec


def _bytes(value: Any) -> np.ndarray:
    if isinstance(value, str):
        try:
            return np.frombuffer(base64.b64decode(value, validate=True), np.uint8)
        except (binascii.Error, ValueError) as err:
            raise BagError(f"field 'data' is not base64 ({err})") from err
    return np.asarray(value, dtype=np.uint8).reshape(-1)


def to_ros(schema: str, msg: Any) -> Any:
    """A Foxglove image (a parsed JSON dict or a decoded ``foxglove_msgs`` dataclass) as the
    ``sensor_msgs`` dataclass; BagError naming the field on malformed input."""
    try:
        hdr = header(_stamp_ns(_get(msg, "timestamp")), str(_get(msg, "frame_id")))
        data = _bytes(_get(msg, "data"))
        if FOXGLOVE_IMAGE_TYPES[schema] == COMPRESSED_IMAGE:
            return _t(COMPRESSED_IMAGE)(header=hdr, format=str(_get(msg, "format")), data=data)
        dims = {k: int(_get(msg, k)) for k in ("width", "height", "step")}
        if min(dims.values()) < 0 or max(dims.values()) >= 2**32:
            raise BagError(f"width/height/step {dims} out of the uint32 range")
        return _t(IMAGE)(header=hdr, encoding=str(_get(msg, "encoding")), is_bigendian=0,
                         data=data, **dims)
    except BagError as err:
        raise BagError(f"{schema}: {err}") from err
    except (TypeError, ValueError, AttributeError, OverflowError) as err:
        raise BagError(f"{schema}: malformed message ({type(err).__name__}: {err})") from err


def from_json(schema: str, data: bytes | memoryview) -> Any:
    """Parse one JSON-encoded Foxglove image message into the ``sensor_msgs`` dataclass."""
    try:
        doc = json.loads(bytes(data))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise BagError(f"{schema}: not valid JSON ({err})") from err
    if not isinstance(doc, dict):
        raise BagError(f"{schema}: JSON message is a {type(doc).__name__}; expected an object")
    return to_ros(schema, doc)
