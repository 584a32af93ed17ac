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
  ``"bgr8; jpeg compressed bgr8"``) are decoded into a new array: JPEG by libjpeg-turbo through
  ``simplejpeg`` (pixel-identical to ``cv2.imdecode``, no EXIF rotation), *strictly* by default:
  a frame libjpeg warns about (garbage or flipped bits in the entropy-coded data, which
  ``cv2.imdecode`` silently decodes into a damaged image) is refused; PNG by ``cv2.imdecode``
  (libpng checks each chunk's CRC).
- **Admission before decoding**: the declared width x height of a compressed frame is read from
  its header by :func:`compressed_size` (the PNG ``IHDR`` / the JPEG ``SOFn`` marker; ~1-3 us,
  no pixel data touched; a small parser rather than Pillow's lazy open, whose own bomb guard
  hides the declared size and whose JPEG open costs ~50 us). The frame is refused
  (``too_large``) above ``max_pixels`` or (``size_mismatch``) when it differs from
  ``expected_size`` (the calibrated camera's ``(width, height)``), before a byte is
  decompressed; so is a frame whose data is far too short for its declared size (more than
  4096 pixels per byte for JPEG, 65536 for PNG: truncated, or a bomb). Raw frames are checked
  against ``expected_size`` too (their buffer already exists, so only the ``step``/length
  checks guard memory).
- A frame that cannot be used raises :class:`BadImageMessage` (an :class:`ImageError`) whose
  ``reason`` is one of :data:`BAD_FRAME_REASONS`; no other exception escapes (``cv2.error`` and
  Pillow's parser errors become ``corrupt_compressed``).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
import simplejpeg

from .errors import ImageError

__all__ = ["BAD_FRAME_REASONS", "DEFAULT_MAX_PIXELS", "SUPPORTED_ENCODINGS", "BadImageMessage",
           "compressed_msg_to_bgr", "compressed_msg_to_rgb", "compressed_size", "image_msg_to_bgr",
           "jpeg_scale_factor"]

#: channels and the BGR view recipe per supported raw encoding
_ENCODINGS: dict[str, int] = {
    "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono8": 1, "8UC3": 3, "8UC1": 1,
}
SUPPORTED_ENCODINGS: tuple[str, ...] = tuple(_ENCODINGS)

BAD_FRAME_REASONS: tuple[str, ...] = (
    "zero_size", "bad_step", "data_length", "unknown_encoding", "unknown_format",
    "corrupt_compressed", "too_large", "size_mismatch",
)

#: default admission limit on declared pixels (2**24 = 16.8 MP: 4096 x 4096 or 5K; 50 MB as BGR)
DEFAULT_MAX_PIXELS = 1 << 24
#: declared pixels per compressed byte above which a frame cannot be real: a uniform frame
#: compresses to ~85 px/byte as baseline JPEG and <= ~8300 px/byte as 1-bit PNG (deflate's limit)
_MAX_PIXELS_PER_BYTE = {"jpeg": 4096, "png": 65536}
#: JPEG start-of-frame markers (SOF0..SOF15 without DHT 0xC4, JPG 0xC8, DAC 0xCC)
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
#: JPEG markers without a length field (TEM, RST0..7, SOI, EOI)
_JPEG_STANDALONE = frozenset([0x01, *range(0xD0, 0xDA)])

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



def image_msg_to_bgr(msg: Any, *, expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """``sensor_msgs/Image`` -> (H, W, 3) uint8 BGR view of ``msg.data`` (see module doc).

    Raises :class:`BadImageMessage` for zero size, a size other than ``expected_size`` (width,
    height), an unknown encoding, a ``step`` shorter than a row, or ``len(data) != step *
    height``.
    """
    height, width, step, encoding = int(msg.height), int(msg.width), int(msg.step), msg.encoding
    if height <= 0 or width <= 0:
        raise BadImageMessage("zero_size", f"image has size {width!r}x{height!r} (width x height);"
                              " expected both > 0")
    _check_expected("image", width, height, expected_size)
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


def _check_expected(what: str, width: int, height: int,
                    expected_size: tuple[int, int] | None) -> None:
    if expected_size is not None and (width, height) != tuple(expected_size):
        raise BadImageMessage("size_mismatch", f"{what} is {width}x{height} (width x height);"
                              f" expected the calibrated camera's {expected_size[0]}x"
                              f"{expected_size[1]}")


def compressed_size(data: bytes | memoryview | np.ndarray, kind: str) -> tuple[int, int]:
    """Declared ``(width, height)`` from a JPEG/PNG header, nothing decompressed.

    PNG: the ``IHDR`` chunk right after the signature. JPEG: the first start-of-frame marker
    (baseline, progressive, lossless...) found by walking the marker segments from SOI.
    Raises :class:`BadImageMessage` (``corrupt_compressed``) when the header cannot be parsed.
    """
    head = memoryview(data).cast("B")      # no copy; segments are skipped by their lengths
    if kind == "png":
        if len(head) < 24 or head[12:16].tobytes() != b"IHDR":
            raise BadImageMessage("corrupt_compressed", f"PNG header ({len(head)} bytes) lacks"
                                  " the IHDR chunk after the signature")
        width, height = struct.unpack_from(">II", head, 16)
        return width, height
    i = 2
    while True:
        if i + 4 > len(head):
            raise BadImageMessage("corrupt_compressed", "JPEG header: no start-of-frame marker"
                                  f" in {len(head)} bytes")
        if head[i] != 0xFF:
            raise BadImageMessage("corrupt_compressed", f"JPEG header: byte {i} is"
                                  f" 0x{head[i]:02x}, expected a 0xFF marker")
        marker = head[i + 1]
        if marker == 0xFF:                     # fill byte
            i += 1
            continue
        if marker == 0x00:                     # a stuffed 0xFF: entropy data, not a header
            raise BadImageMessage("corrupt_compressed", f"JPEG header: 0xFF 0x00 at byte {i}"
                                  " (entropy-coded data) before a start-of-frame marker")
        if marker in _JPEG_STANDALONE:
            i += 2
            continue
        if marker == 0xDA:                     # start of scan before any frame header
            raise BadImageMessage("corrupt_compressed", "JPEG header: scan data before a"
                                  " start-of-frame marker")
        (seg_len,) = struct.unpack_from(">H", head, i + 2)
        if marker in _JPEG_SOF:
            if seg_len < 8 or i + 9 > len(head):
                raise BadImageMessage("corrupt_compressed", f"JPEG start-of-frame at byte {i}"
                                      " cut short")
            height, width = struct.unpack_from(">HH", head, i + 5)
            return width, height
        if seg_len < 2:
            raise BadImageMessage("corrupt_compressed", f"JPEG marker 0x{marker:02x} at byte"
                                  f" {i} has length {seg_len}; expected >= 2")
        i += 2 + seg_len


def compressed_msg_to_rgb(msg: Any, *, expected_size: tuple[int, int] | None = None,
                          max_pixels: int = DEFAULT_MAX_PIXELS, strict_jpeg: bool = True,
                          min_long_side_px: int | None = None,
                          out_for: Callable[[int, int], np.ndarray | None] | None = None
                          ) -> np.ndarray:
    """:func:`compressed_msg_to_bgr` (the same admission, strictness, scale and errors) with
    the pixels in **RGB** order, the network's, decoded straight into a caller's buffer where
    one fits: a JPEG is written into ``out_for(height, width)`` (its decoded size) when that
    returns an array (a writable, C-contiguous (height, width, 3) uint8 region, e.g. the rows
    of a letterbox canvas it lands on unscaled, :func:`rp.model.preprocess.letterbox_slot`), and
    that array is returned; otherwise (None, or a PNG) a new array is."""
    return _decode_compressed(msg, expected_size, max_pixels, strict_jpeg, min_long_side_px,
                              "RGB", out_for)


def compressed_msg_to_bgr(msg: Any, *, expected_size: tuple[int, int] | None = None,
                          max_pixels: int = DEFAULT_MAX_PIXELS,
                          strict_jpeg: bool = True,
                          min_long_side_px: int | None = None) -> np.ndarray:
    """``sensor_msgs/CompressedImage`` (JPEG or PNG) -> (H, W, 3) uint8 BGR (decoded copy).

    ``format`` may be empty (the container is sniffed), ``"jpeg"``/``"jpg"``/``"png"``, or the
    image_transport form ``"<enc>; <jpeg|png> compressed <enc>"``. The header is checked first
    (module doc): declared pixels above ``max_pixels`` -> ``too_large``, a size other than
    ``expected_size`` (width, height) -> ``size_mismatch``. ``strict_jpeg``: a JPEG that
    libjpeg warns about (damaged entropy data) is ``corrupt_compressed`` rather than a damaged
    image. ``min_long_side_px`` (JPEG only): decode at a reduced DCT scale, see
    :func:`jpeg_scale_factor` (the admission checks above use the declared full size). Raises
    :class:`BadImageMessage` (also ``zero_size``, ``unknown_format``, ``corrupt_compressed``).
    """
    return _decode_compressed(msg, expected_size, max_pixels, strict_jpeg, min_long_side_px,
                              "BGR", None)


def _decode_compressed(msg: Any, expected_size: tuple[int, int] | None, max_pixels: int,
                       strict_jpeg: bool, min_long_side_px: int | None, colorspace: str,
                       out_for: Callable[[int, int], np.ndarray | None] | None) -> np.ndarray:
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
    width, height = compressed_size(buf, kind)
    if width <= 0 or height <= 0:
        raise BadImageMessage("zero_size", f"{kind} header declares {width}x{height}")
    if width * height > max_pixels:
        raise BadImageMessage("too_large", f"{kind} header declares {width}x{height} = "
                              f"{width * height} pixels; expected at most {max_pixels}")
    _check_expected(f"{kind} frame", width, height, expected_size)
    if width * height > _MAX_PIXELS_PER_BYTE[kind] * buf.size:
        raise BadImageMessage("corrupt_compressed", f"{kind} header declares {width}x{height} "
                              f"but the data holds only {buf.size} bytes (at most "
                              f"{_MAX_PIXELS_PER_BYTE[kind]} pixels per byte); truncated, or a"
                              " decompression bomb")
    if kind == "jpeg":
        factor = jpeg_scale_factor(width, height, min_long_side_px)
        out = None if out_for is None else out_for(height // factor, width // factor)
        return _decode_jpeg(buf, strict_jpeg, (width, height), factor, colorspace, out)
    try:
        image = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    except cv2.error as err:
        raise BadImageMessage("corrupt_compressed", f"cv2.imdecode failed on {buf.size} bytes of"
                              f" {kind}: {str(err).strip().splitlines()[-1]}") from err
    if image is None or image.size == 0:
        raise BadImageMessage("corrupt_compressed", f"cv2.imdecode could not decode {buf.size}"
                              f" bytes of {kind} (format {msg.format!r})")
    if image.shape[:2] != (height, width):   # e.g. an EXIF rotation applied by imdecode
        _check_expected(f"decoded {kind} frame", image.shape[1], image.shape[0], expected_size)
    return image if colorspace == "BGR" else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def jpeg_scale_factor(width: int, height: int, min_long_side_px: int | None) -> int:
    """The DCT scale divisor (1, 2, 4 or 8) a ``width`` x ``height`` JPEG is decoded at for a
    consumer that needs a longer side of at least ``min_long_side_px`` (None: 1).

    libjpeg-turbo can run a smaller inverse DCT per 8x8 block and so decode straight to 1/2,
    1/4 or 1/8 of the size, at a fraction of the full decode's cost (no full-size image is
    ever built). The largest divisor ``f`` is taken for which the reduced longer side
    ``max(width, height) / f`` is still >= ``min_long_side_px`` *and* ``f`` divides both sides
    (so reduced pixel ``i`` is exactly the block of source pixels ``f i .. f i + f - 1``: the
    pixel geometry of a box-filter shrink by ``f``, e.g. ``cv2.INTER_AREA`` at an integer
    ratio). A consumer that letterboxes down to ``imgsz`` (the ground-plane detector) passes
    ``imgsz``: the image it sees is then shrunk by at most a further factor below 2.
    """
    if min_long_side_px is None or min_long_side_px <= 0:
        return 1
    long_side = max(width, height)
    for f in (8, 4, 2):
        if long_side >= f * min_long_side_px and width % f == 0 and height % f == 0:
            return f
    return 1


def _decode_jpeg(buf: np.ndarray, strict: bool, size: tuple[int, int],
                 factor: int = 1, colorspace: str = "BGR",
                 out: np.ndarray | None = None) -> np.ndarray:
    """libjpeg-turbo via simplejpeg, at 1/``factor`` of the declared ``size``
    (:func:`jpeg_scale_factor`), in ``colorspace`` ("BGR" or "RGB"), into ``out`` when given
    (shape checked); ``strict``: any libjpeg warning (corrupt entropy data, extraneous bytes,
    premature end) refuses the frame instead of returning a damaged image."""
    want = (size[1] // factor, size[0] // factor)  # (height, width)
    if out is not None and (out.shape != (*want, 3) or out.dtype != np.uint8
                            or not out.flags.c_contiguous or not out.flags.writeable):
        raise ValueError(f"decode buffer {out.shape} {out.dtype}: expected a writable "
                         f"C-contiguous {(*want, 3)} uint8 array")
    try:
        if factor == 1:
            image = simplejpeg.decode_jpeg(buf, colorspace=colorspace, strict=strict,
                                           buffer=out)
        else:  # simplejpeg picks the smallest libjpeg scale giving at least this size: 1/f
            image = simplejpeg.decode_jpeg(buf, colorspace=colorspace, strict=strict,
                                           min_height=want[0], min_width=want[1], buffer=out)
    except ValueError as err:
        raise BadImageMessage("corrupt_compressed", f"JPEG ({buf.size} bytes) does not decode "
                              f"{'cleanly ' if strict else ''}(libjpeg: {str(err).strip()})"
                              ) from err
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[:2] != want:
        raise BadImageMessage("corrupt_compressed", f"JPEG decoded to shape {image.shape}; its"
                              f" header declares {size[0]}x{size[1]}"
                              + (f" (decoded at 1/{factor}: expected {want[1]}x{want[0]})"
                                 if factor > 1 else ""))
    return image if out is None else out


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
