"""Image/stamp/yaw conversion: zero-copy views, every encoding with row padding, bad frames."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from roadside_perception.errors import ImageError
from roadside_perception.ros.conversions import (
    BAD_FRAME_REASONS,
    BadImageMessage,
    bgr_to_image_msg,
    compressed_msg_to_bgr,
    image_msg_to_bgr,
    make_header,
    ns_to_stamp,
    quaternion_to_yaw,
    stamp_to_ns,
    yaw_to_quaternion,
)
from ros_helpers import bgr_frame, compressed_msg, image_msg
from sensor_msgs.msg import CompressedImage, Image

ENCODINGS = ["bgr8", "rgb8", "bgra8", "rgba8"]


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("pad", [0, 5])
def test_raw_encodings_are_zero_copy_bgr_views(encoding: str, pad: int) -> None:
    image = bgr_frame(10, 2, 30, height=7, width=9)
    msg = image_msg(image, 1, encoding=encoding, pad=pad)
    out = image_msg_to_bgr(msg)
    assert out.shape == (7, 9, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out, image)
    assert np.shares_memory(out, np.frombuffer(msg.data, np.uint8)), "expected a view, not a copy"


@pytest.mark.parametrize("pad", [0, 3])
def test_mono8_broadcasts_gray_to_three_channels(pad: int) -> None:
    gray = np.arange(6 * 5, dtype=np.uint8).reshape(6, 5)
    msg = Image(header=make_header(0, "c"), height=6, width=5, encoding="mono8", step=5 + pad)
    msg.data = np.pad(gray, ((0, 0), (0, pad))).tobytes()
    out = image_msg_to_bgr(msg)
    assert out.shape == (6, 5, 3)
    for c in range(3):
        np.testing.assert_array_equal(out[..., c], gray)
    assert np.shares_memory(out, np.frombuffer(msg.data, np.uint8))


def _raw(**kw: object) -> Image:
    base = dict(height=4, width=4, encoding="bgr8", step=12)
    base.update(kw)
    data = base.pop("data", None)
    msg = Image(header=make_header(0, "c"), **base)
    msg.data = bytes(data if data is not None else base["step"] * base["height"])
    return msg


@pytest.mark.parametrize(("msg_kw", "reason", "match"), [
    (dict(height=0, step=12, data=b""), "zero_size", r"size 4x0"),
    (dict(width=0, step=0, data=b""), "zero_size", r"size 0x4"),
    (dict(step=11, data=bytes(44)), "bad_step", r"step 11 < width \* channels = 12"),
    (dict(data=bytes(47)), "data_length", r"47 bytes; expected step \* height = 12 \* 4 = 48"),
    (dict(encoding="yuv422", step=8, data=bytes(32)), "unknown_encoding", r"'yuv422'"),
    (dict(encoding="16UC1", step=8, data=bytes(32)), "unknown_encoding", r"'16UC1'"),
])
def test_bad_raw_frames_raise_with_reason(msg_kw: dict, reason: str, match: str) -> None:
    with pytest.raises(BadImageMessage, match=match) as info:
        image_msg_to_bgr(_raw(**msg_kw))
    assert info.value.reason == reason
    assert isinstance(info.value, ImageError)
    assert reason in BAD_FRAME_REASONS


@pytest.mark.parametrize("fmt", ["jpeg", "png", "bgr8; jpeg compressed bgr8", ""])
def test_compressed_decodes_to_bgr(fmt: str) -> None:
    image = bgr_frame(200, 3, 10, height=16, width=16)
    image[:] = image[0, 0]            # flat colour: survives JPEG nearly exactly
    msg = compressed_msg(image, 5, fmt=fmt or "jpeg")
    msg.format = fmt
    out = compressed_msg_to_bgr(msg)
    assert out.shape == (16, 16, 3)
    assert np.abs(out.astype(int) - image.astype(int)).max() <= 3


def _jpeg_bytes() -> bytes:
    return bytes(compressed_msg(bgr_frame(1, 2, 3), 0).data)


@pytest.mark.parametrize(("fmt", "data", "reason", "match"), [
    ("jpeg", b"", "zero_size", r"no data"),
    ("jpeg", b"\x00garbage" * 20, "corrupt_compressed", r"lacks the start/end markers"),
    ("jpeg", "truncated", "corrupt_compressed", r"truncated or not JPEG"),
    ("jpeg", "scrambled", "corrupt_compressed", r"JPEG header: 0xFF 0x00 at byte 2"),
    ("png", b"\x89PNX" + bytes(40), "corrupt_compressed", r"PNG signature"),
    ("theora", b"abc", "unknown_format", r"'theora' is not supported"),
    ("", b"abcdefgh", "unknown_format", r"empty format"),
])
def test_bad_compressed_frames_raise_with_reason(fmt: str, data: object, reason: str,
                                                 match: str) -> None:
    if data == "truncated":
        data = _jpeg_bytes()[:-200]
    elif data == "scrambled":               # valid markers, garbage in between
        good = _jpeg_bytes()
        data = good[:3] + bytes(200) + good[-2:]
    msg = CompressedImage(header=make_header(0, "c"), format=fmt, data=data)
    with pytest.raises(BadImageMessage, match=match) as info:
        compressed_msg_to_bgr(msg)
    assert info.value.reason == reason


def test_bgr_to_image_msg_round_trip() -> None:
    image = bgr_frame(1, 2, 3, height=5, width=6)
    msg = bgr_to_image_msg(image[:, ::-1], make_header(7, "cam"))   # non-contiguous input
    assert (msg.encoding, msg.step, msg.header.stamp.nanosec) == ("bgr8", 18, 7)
    np.testing.assert_array_equal(image_msg_to_bgr(msg), image[:, ::-1])
    with pytest.raises(ImageError, match=r"expected \(H, W, 3\) uint8"):
        bgr_to_image_msg(np.zeros((4, 4), np.uint8), make_header(0, ""))


@given(st.integers(min_value=-(2**31) * 10**9, max_value=2**31 * 10**9 - 1))  # int32 sec
def test_stamp_round_trip(stamp_ns: int) -> None:
    stamp = ns_to_stamp(stamp_ns)
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert stamp_to_ns(stamp) == stamp_ns


@given(st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False))
def test_yaw_quaternion_round_trip(yaw: float) -> None:
    q = yaw_to_quaternion(yaw)
    assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, rel_tol=1e-12)
    assert math.isclose(math.remainder(quaternion_to_yaw(q) - yaw, 2 * math.pi), 0.0,
                        abs_tol=1e-9)
