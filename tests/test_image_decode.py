"""rp.image_decode without ROS: header admission (bombs, wrong sizes) and a decoder fuzz.

The fuzz feeds damaged JPEG/PNG bytes and arbitrary raw-image fields; the only exception allowed
out of the decoder is the project's own BadImageMessage with a known reason.
"""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from roadside_perception.fuzzing import jpeg_header_bomb, mutate_image_bytes, png_header_bomb
from roadside_perception.image_decode import (
    BAD_FRAME_REASONS,
    BadImageMessage,
    compressed_msg_to_bgr,
    compressed_size,
    image_msg_to_bgr,
    jpeg_scale_factor,
)


def _encoded(ext: str, width: int = 40, height: int = 30) -> bytes:
    rng = np.random.default_rng(0)
    ok, buf = cv2.imencode(ext, rng.integers(0, 256, (height, width, 3), dtype=np.uint8))
    assert ok
    return buf.tobytes()


JPEG, PNG = _encoded(".jpg"), _encoded(".png")


def _comp(data: bytes, fmt: str = "") -> SimpleNamespace:
    return SimpleNamespace(format=fmt, data=data)


def _reason(fn, *args, **kw) -> str:
    with pytest.raises(BadImageMessage) as info:
        fn(*args, **kw)
    assert info.value.reason in BAD_FRAME_REASONS
    return info.value.reason


def test_header_size_is_read_without_decoding() -> None:
    assert compressed_size(JPEG, "jpeg") == (40, 30)
    assert compressed_size(PNG, "png") == (40, 30)
    assert compressed_size(png_header_bomb(100_000, 99_999), "png") == (100_000, 99_999)


@pytest.mark.parametrize("data", [png_header_bomb(100_000, 100_000),
                                  jpeg_header_bomb(30_000, 30_000),
                                  jpeg_header_bomb(65_500, 16_000), png_header_bomb(8000, 8000)],
                         ids=["png_1e5^2", "jpeg_3e4^2", "jpeg_65500x16000", "png_8000^2"])
def test_decompression_bombs_refused_from_the_header(data: bytes) -> None:
    assert len(data) < 1000
    assert _reason(compressed_msg_to_bgr, _comp(data)) == "too_large"


def test_max_pixels_and_expected_size() -> None:
    assert compressed_msg_to_bgr(_comp(JPEG, "jpeg"), max_pixels=40 * 30).shape == (30, 40, 3)
    assert _reason(compressed_msg_to_bgr, _comp(JPEG, "jpeg"), max_pixels=40 * 30 - 1) == (
        "too_large")
    assert compressed_msg_to_bgr(_comp(PNG), expected_size=(40, 30)).shape == (30, 40, 3)
    assert _reason(compressed_msg_to_bgr, _comp(PNG), expected_size=(30, 40)) == "size_mismatch"
    raw = SimpleNamespace(height=2, width=3, step=9, encoding="bgr8", data=bytes(18))
    assert image_msg_to_bgr(raw, expected_size=(3, 2)).shape == (2, 3, 3)
    assert _reason(image_msg_to_bgr, raw, expected_size=(640, 480)) == "size_mismatch"


def test_cv2_errors_become_bad_image_messages() -> None:
    # a PNG header above cv2's own pixel limit but below ours would raise cv2.error in imdecode
    assert _reason(compressed_msg_to_bgr, _comp(png_header_bomb(20_000, 20_000)),
                   max_pixels=10**9) in ("too_large", "corrupt_compressed")
    assert _reason(compressed_msg_to_bgr, _comp(png_header_bomb(64, 64))) == "corrupt_compressed"


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), png=st.booleans(),
       fmt=st.sampled_from(["", "jpeg", "png", "bgr8; jpeg compressed bgr8", "tiff"]),
       rounds=st.integers(1, 3))
def test_fuzz_damaged_compressed_frames(seed: int, png: bool, fmt: str, rounds: int) -> None:
    rng = np.random.default_rng(seed)
    data = PNG if png else JPEG
    for _ in range(rounds):
        data = mutate_image_bytes(data, rng)
    try:
        out = compressed_msg_to_bgr(_comp(data, fmt), max_pixels=640 * 480)
    except BadImageMessage as err:
        assert err.reason in BAD_FRAME_REASONS
    else:
        assert out.dtype == np.uint8 and out.ndim == 3 and out.shape[2] == 3
        assert out.shape[0] * out.shape[1] <= 640 * 480


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=300), fmt=st.sampled_from(["", "jpeg", "png"]))
def test_fuzz_arbitrary_bytes(data: bytes, fmt: str) -> None:
    for prefix in (b"", b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n"):
        try:
            compressed_msg_to_bgr(_comp(prefix + data, fmt))
        except BadImageMessage as err:
            assert err.reason in BAD_FRAME_REASONS


@settings(max_examples=300, deadline=None)
@given(height=st.integers(-2, 40), width=st.integers(-2, 40), step=st.integers(-5, 200),
       encoding=st.sampled_from(["bgr8", "rgb8", "rgba8", "bgra8", "mono8", "8UC1", "8UC3",
                                 "16UC1", "", "bayer_rggb8"]),
       n=st.integers(0, 2000))
def test_fuzz_raw_fields(height: int, width: int, step: int, encoding: str, n: int) -> None:
    msg = SimpleNamespace(height=height, width=width, step=step, encoding=encoding,
                          data=bytes(n))
    try:
        out = image_msg_to_bgr(msg)
    except BadImageMessage as err:
        assert err.reason in BAD_FRAME_REASONS
    else:
        assert out.shape == (height, width, 3)


def test_data_too_short_for_the_declared_size_is_refused_before_decoding() -> None:
    bomb = jpeg_header_bomb(3000, 3000)           # 9 MP in ~600 bytes: below max_pixels
    assert _reason(compressed_msg_to_bgr, _comp(bomb)) == "corrupt_compressed"
    with pytest.raises(BadImageMessage, match=r"declares 3000x3000 but the data holds only"):
        compressed_msg_to_bgr(_comp(bomb))
    uniform = cv2.imencode(".png", np.zeros((2000, 2000), np.uint8))[1].tobytes()
    assert compressed_msg_to_bgr(_comp(uniform)).shape == (2000, 2000, 3)   # real, tiny PNG
    flat = cv2.imencode(".jpg", np.full((1000, 1000, 3), 90, np.uint8))[1].tobytes()
    assert compressed_msg_to_bgr(_comp(flat)).shape == (1000, 1000, 3)


def test_damaged_jpeg_data_is_refused_not_smeared() -> None:
    """Garbage inside the entropy-coded data: cv2.imdecode returns a damaged image without a
    word; the strict decoder refuses the frame (strict_jpeg=False decodes it as cv2 does)."""
    good = _encoded(".jpg", 320, 240)
    buf = bytearray(good)
    mid = len(buf) // 2
    buf[mid:mid + 200] = np.random.default_rng(3).bytes(200)
    bad = bytes(buf)
    assert cv2.imdecode(np.frombuffer(bad, np.uint8), cv2.IMREAD_COLOR) is not None
    with pytest.raises(BadImageMessage, match=r"does not decode cleanly \(libjpeg: ") as info:
        compressed_msg_to_bgr(_comp(bad, "jpeg"))
    assert info.value.reason == "corrupt_compressed"
    assert compressed_msg_to_bgr(_comp(bad, "jpeg"), strict_jpeg=False).shape == (240, 320, 3)
    np.testing.assert_array_equal(compressed_msg_to_bgr(_comp(good, "jpeg")),
                                  cv2.imdecode(np.frombuffer(good, np.uint8), cv2.IMREAD_COLOR))


@pytest.mark.parametrize("kind", ["gray", "progressive", "444", "420"])
def test_strict_jpeg_decoder_matches_opencv(kind: str) -> None:
    rng = np.random.default_rng(5)
    img = rng.integers(0, 256, (48, 64) if kind == "gray" else (48, 64, 3), dtype=np.uint8)
    params = {"progressive": [cv2.IMWRITE_JPEG_PROGRESSIVE, 1],
              "444": [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
              }.get(kind, [])
    data = cv2.imencode(".jpg", img, params)[1].tobytes()
    np.testing.assert_array_equal(compressed_msg_to_bgr(_comp(data, "jpeg")),
                                  cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR))


@pytest.mark.parametrize(("width", "height", "side", "factor"), [
    (640, 480, 320, 2), (640, 480, 321, 1), (640, 480, 160, 4), (640, 480, 80, 8),
    (1280, 720, 320, 4), (1920, 1080, 320, 4), (2560, 1440, 320, 8), (640, 480, 640, 1),
    (642, 480, 320, 2),  # 642 x 480 -> 321 x 240: both whole, 321 >= 320
    (644, 482, 160, 2), (641, 480, 320, 1), (640, 480, None, 1), (640, 480, 0, 1),
])
def test_jpeg_scale_factor(width: int, height: int, side: int | None, factor: int) -> None:
    """The largest of 8, 4, 2 whose reduced longer side stays >= ``side`` and which divides
    both sides; else 1."""
    assert jpeg_scale_factor(width, height, side) == factor


@pytest.mark.parametrize("kind", ["420", "444", "progressive", "gray"])
@pytest.mark.parametrize(("factor", "flag"), [(2, cv2.IMREAD_REDUCED_COLOR_2),
                                              (4, cv2.IMREAD_REDUCED_COLOR_4),
                                              (8, cv2.IMREAD_REDUCED_COLOR_8)])
def test_reduced_jpeg_decode_is_libjpegs_scaled_idct(kind: str, factor: int, flag: int) -> None:
    """``min_long_side_px``: the frame comes out at 1/f, pixel for pixel what OpenCV's
    IMREAD_REDUCED_COLOR_f gives (libjpeg-turbo's scaled inverse DCT), and within ~1 gray level
    on average of a full decode shrunk by INTER_AREA (the letterbox's own shrink)."""
    rng = np.random.default_rng(11)
    shape = (96, 128) if kind == "gray" else (96, 128, 3)
    img = cv2.GaussianBlur(rng.integers(0, 256, shape, dtype=np.uint8), (0, 0), 2)
    params = {"progressive": [cv2.IMWRITE_JPEG_PROGRESSIVE, 1],
              "444": [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
              }.get(kind, [])
    data = cv2.imencode(".jpg", img, params)[1].tobytes()
    got = compressed_msg_to_bgr(_comp(data, "jpeg"), min_long_side_px=128 // factor,
                                expected_size=(128, 96))
    assert got.shape == (96 // factor, 128 // factor, 3)
    np.testing.assert_array_equal(got, cv2.imdecode(np.frombuffer(data, np.uint8), flag))
    full = compressed_msg_to_bgr(_comp(data, "jpeg"))
    area = cv2.resize(full, (128 // factor, 96 // factor), interpolation=cv2.INTER_AREA)
    assert np.abs(got.astype(int) - area).mean() < 1.5
    # a longer side the reduced frame would fall below: full size
    assert compressed_msg_to_bgr(_comp(data, "jpeg"),
                                 min_long_side_px=128 // factor + 1).shape[:2] != got.shape[:2]


def test_reduced_decode_keeps_admission_and_strictness() -> None:
    """The header checks use the declared full size; a damaged JPEG is refused at any scale;
    PNG ignores the hint."""
    good = _encoded(".jpg", 320, 240)
    assert compressed_msg_to_bgr(_comp(good, "jpeg"), min_long_side_px=160,
                                 expected_size=(320, 240)).shape == (120, 160, 3)
    assert _reason(compressed_msg_to_bgr, _comp(good, "jpeg"), min_long_side_px=160,
                   expected_size=(160, 120)) == "size_mismatch"
    assert _reason(compressed_msg_to_bgr, _comp(good, "jpeg"), min_long_side_px=160,
                   max_pixels=320 * 240 - 1) == "too_large"
    buf = bytearray(good)
    buf[len(buf) // 2:len(buf) // 2 + 200] = np.random.default_rng(3).bytes(200)
    assert _reason(compressed_msg_to_bgr, _comp(bytes(buf), "jpeg"),
                   min_long_side_px=160) == "corrupt_compressed"
    png = _encoded(".png", 320, 240)
    assert compressed_msg_to_bgr(_comp(png, "png"), min_long_side_px=160).shape == (240, 320, 3)
