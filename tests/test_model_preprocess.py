"""Image input variants, validation errors and letterboxing."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from roadside_perception.errors import ConfigError, ImageError
from roadside_perception.model.preprocess import (
    PAD_VALUE,
    letterbox,
    preprocess,
    preprocess_image,
    to_rgb,
)


@pytest.fixture()
def bgr() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)


def test_bgr_rgb_bgra_gray_variants(bgr: np.ndarray) -> None:
    rgb = bgr[..., ::-1]
    np.testing.assert_array_equal(to_rgb(bgr), rgb)
    np.testing.assert_array_equal(to_rgb(rgb, color="rgb"), rgb)
    bgra = np.concatenate([bgr, np.full((30, 40, 1), 7, np.uint8)], axis=2)
    np.testing.assert_array_equal(to_rgb(bgra), rgb)
    np.testing.assert_array_equal(to_rgb(bgra[..., [2, 1, 0, 3]], color="rgb"), rgb)
    gray = bgr[..., 0]
    for g in (gray, gray[..., None]):
        out = to_rgb(g)
        assert out.shape == (30, 40, 3) and (out == gray[..., None]).all()
    assert to_rgb(bgr[:, ::2]).flags.c_contiguous  # non-contiguous views are fine


@pytest.mark.parametrize(
    ("image", "match"),
    [
        (np.zeros((4, 4, 3), np.float32), r"\(4, 4, 3\) dtype 'float32'; expected dtype uint8"),
        (np.zeros((4, 4, 2), np.uint8), "expected 1, 3 or 4 channels"),
        (np.zeros((4, 4, 3, 1), np.uint8), r"shape \(4, 4, 3, 1\)"),
        (np.zeros((0, 4, 3), np.uint8), "non-empty"),
        (np.zeros(5, np.uint8), r"shape \(5,\)"),
        ([[1, 2], [3, 4]], "got 'list'"),
    ],
)
def test_bad_images_raise(image: object, match: str) -> None:
    with pytest.raises(ImageError, match=match):
        to_rgb(image)  # type: ignore[arg-type]


def test_bad_color_and_imgsz(bgr: np.ndarray) -> None:
    with pytest.raises(ConfigError, match="color: 'hsv'"):
        to_rgb(bgr, color="hsv")
    with pytest.raises(ConfigError, match="imgsz: 100"):
        letterbox(bgr, 100)


def test_letterbox_geometry(bgr: np.ndarray) -> None:
    canvas, lb = letterbox(bgr, 64)  # 40 x 30 -> 64 x 48, pad 8 top and bottom
    assert canvas.shape == (64, 64, 3)
    assert (lb.scale, lb.pad_x_px, lb.pad_y_px) == (1.6, 0, 8)
    assert (canvas[:8] == PAD_VALUE).all() and (canvas[56:] == PAD_VALUE).all()
    assert not (canvas[8:56] == PAD_VALUE).all()
    uv = np.array([[0.0, 0.0], [39.0, 29.0]])
    np.testing.assert_allclose(lb.from_canvas(lb.to_canvas(uv)), uv)
    tall, lb2 = letterbox(np.zeros((100, 10, 3), np.uint8), 32)
    assert lb2.pad_y_px == 0 and lb2.pad_x_px == (32 - 3) // 2
    assert (tall[:, : lb2.pad_x_px] == PAD_VALUE).all()


def test_preprocess_batch_tensor(bgr: np.ndarray) -> None:
    x, boxes = preprocess([bgr, bgr[..., 0], np.zeros((1, 1, 4), np.uint8)], 64)
    assert x.shape == (3, 3, 64, 64) and x.dtype == torch.float32
    assert 0.0 <= x.min().item() and x.max().item() <= 1.0
    assert len(boxes) == 3 and boxes[2].scale == 64.0
    # channel 0 of the tensor is R = channel 2 of the BGR input
    one, _ = preprocess_image(bgr, 64)
    assert torch.equal(one, x[0])
    canvas, _ = letterbox(to_rgb(bgr), 64)
    assert x[0, 0, 20, 20].item() == pytest.approx(canvas[20, 20, 0] / 255.0)
    with pytest.raises(ImageError, match=r"images\[1\]: image: shape \(2, 2\) dtype 'int64'"):
        preprocess([bgr, np.zeros((2, 2), np.int64)], 64)
    with pytest.raises(ImageError, match="empty batch"):
        preprocess([], 64)
    with pytest.raises(ImageError, match="pass a list"):
        preprocess(bgr, 64)
