"""Image validation, colour conversion and letterboxing: one input path for training and inference.

Accepted images: ``uint8`` numpy arrays of any size (>= 1 x 1)

* ``(H, W, 3)``: BGR (``color="bgr"``, the OpenCV/ROS ``bgr8`` default) or RGB (``color="rgb"``);
* ``(H, W, 4)``: BGRA / RGBA (alpha dropped);
* ``(H, W)`` or ``(H, W, 1)``: grayscale (replicated to three channels; ``color`` ignored).

Anything else (other dtype, ndim, channel count, an empty array, not an ndarray) raises
:class:`~rp.errors.ImageError` naming the shape and dtype.

Letterbox: the image is scaled by ``r = imgsz / max(H, W)`` (aspect kept; ``cv2.INTER_AREA`` when
shrinking, ``INTER_LINEAR`` when enlarging) to ``(round(H r), round(W r))`` and centred on a square
``imgsz x imgsz`` canvas of gray 114; the left/top padding is ``(imgsz − new) // 2``. Letterboxed
pixel ``u' = u r + pad_x`` (same for v), see :class:`Letterbox`. The network input is then
``float32`` NCHW **RGB** in [0, 1] (``uint8 / 255`` in float32).

The arithmetic is numpy (:func:`preprocess_array`); :func:`preprocess` wraps the same array
as a torch tensor without a copy. Doing it in torch cost ~25 ms a frame instead of ~1 ms
next to onnxruntime: torch's OpenMP workers spin after each op and fight onnxruntime's pool
for the cores (benchmarks/results/bench_node_overhead.txt).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from roadside_perception.errors import ConfigError, ImageError

COLORS = ("bgr", "rgb")
PAD_VALUE = 114  # letterbox padding gray level (YOLOv5's)
STRIDE_MAX = 32  # imgsz must be a multiple of the coarsest stride


@dataclass(frozen=True)
class Letterbox:
    """How one source image was placed on the square canvas: ``u' = u * scale + pad_x_px``."""

    scale: float
    pad_x_px: int
    pad_y_px: int
    src_width_px: int
    src_height_px: int
    imgsz: int

    def to_canvas(self, uv_px: np.ndarray) -> np.ndarray:
        """(N, 2) source pixels -> letterboxed pixels."""
        return np.asarray(uv_px, float) * self.scale + [self.pad_x_px, self.pad_y_px]

    def from_canvas(self, uv_canvas_px: np.ndarray) -> np.ndarray:
        """(N, 2) letterboxed pixels -> source pixels."""
        return (np.asarray(uv_canvas_px, float) - [self.pad_x_px, self.pad_y_px]) / self.scale


def check_imgsz(imgsz: int) -> int:
    """``imgsz`` as int; ConfigError unless a positive multiple of 32."""
    if isinstance(imgsz, bool) or not isinstance(imgsz, int | np.integer) or imgsz <= 0 \
            or imgsz % STRIDE_MAX:
        raise ConfigError(f"imgsz: {imgsz!r}, expected a positive multiple of {STRIDE_MAX}")
    return int(imgsz)


def to_rgb(image: np.ndarray, color: str = "bgr") -> np.ndarray:
    """Validate ``image`` and return it as a contiguous (H, W, 3) uint8 RGB array."""
    if color not in COLORS:
        raise ConfigError(f"color: {color!r}, expected one of {COLORS}")
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image: got {type(image).__name__!r}, expected a numpy uint8 array")
    desc = f"shape {image.shape!r} dtype {str(image.dtype)!r}"
    if image.dtype != np.uint8:
        raise ImageError(f"image: {desc}; expected dtype uint8")
    if image.ndim not in (2, 3) or image.size == 0:
        raise ImageError(f"image: {desc}; expected non-empty (H, W), (H, W, 1|3|4)")
    if image.ndim == 2 or image.shape[2] == 1:
        gray = np.ascontiguousarray(image.reshape(image.shape[0], image.shape[1]))
        return cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB)
    channels = image.shape[2]
    if channels not in (3, 4):
        raise ImageError(f"image: {desc}; expected 1, 3 or 4 channels")
    img = np.ascontiguousarray(image)
    if channels == 4:
        code = cv2.COLOR_BGRA2RGB if color == "bgr" else cv2.COLOR_RGBA2RGB
    else:
        code = cv2.COLOR_BGR2RGB if color == "bgr" else None
    return cv2.cvtColor(img, code) if code is not None else img.copy()


def letterbox(image_rgb: np.ndarray, imgsz: int) -> tuple[np.ndarray, Letterbox]:
    """(H, W, 3) uint8 -> (imgsz, imgsz, 3) uint8 canvas and its :class:`Letterbox`."""
    imgsz = check_imgsz(imgsz)
    canvas = np.full((imgsz, imgsz, 3), PAD_VALUE, np.uint8)
    return canvas, letterbox_into(canvas, image_rgb)


def _placement(h: int, w: int, imgsz: int) -> tuple[float, int, int, int, int]:
    """(scale r, new width, new height, pad x, pad y) of an h x w image on the canvas."""
    r = imgsz / max(h, w)
    nw, nh = min(imgsz, max(1, round(w * r))), min(imgsz, max(1, round(h * r)))
    return r, nw, nh, (imgsz - nw) // 2, (imgsz - nh) // 2


def letterbox_into(canvas: np.ndarray, image_rgb: np.ndarray) -> Letterbox:
    """:func:`letterbox` onto an existing (S, S, 3) uint8 ``canvas`` filled with
    :data:`PAD_VALUE` (e.g. one image of a (B, S, S, 3) batch): the image is scaled and copied
    in, unless it already is the canvas's :func:`letterbox_slot` (decoded in place)."""
    imgsz = canvas.shape[0]
    h, w = image_rgb.shape[:2]
    r, nw, nh, px, py = _placement(h, w, imgsz)
    region = canvas[py : py + nh, px : px + nw]
    if (nw, nh) != (w, h):
        interp = cv2.INTER_AREA if r < 1 else cv2.INTER_LINEAR
        image_rgb = cv2.resize(image_rgb, (nw, nh), interpolation=interp)
    if not np.may_share_memory(region, image_rgb):
        region[...] = image_rgb
    return Letterbox(r, px, py, w, h, imgsz)


def letterbox_slot(canvas: np.ndarray, height: int, width: int) -> np.ndarray | None:
    """The region of an (S, S, 3) ``canvas`` where a ``height`` x ``width`` image lands
    *unscaled* (its longer side is S) as a C-contiguous view (full rows: the image is as wide
    as the canvas), so that a decoder can write the image there directly
    (:func:`rp.image_decode.compressed_msg_to_rgb`); None when the image would be scaled or the
    region is not contiguous (then decode, and :func:`letterbox_into`)."""
    imgsz = canvas.shape[0]
    if height < 1 or width < 1:
        return None
    _, nw, nh, px, py = _placement(height, width, imgsz)
    if (nw, nh) != (width, height) or nw != imgsz or not canvas.flags.c_contiguous:
        return None
    return canvas[py : py + nh]


def canvas_to_array(canvases: Sequence[np.ndarray] | np.ndarray,
                    out: np.ndarray | None = None) -> np.ndarray:
    """List of (S, S, 3) uint8 RGB canvases (or one (B, S, S, 3) array of them) -> contiguous
    (B, 3, S, S) float32 in [0, 1], into ``out`` when given (a C-contiguous float32 array of
    that shape, e.g. a buffer reused from batch to batch: a fresh 1.2 MB a frame costs ~300
    page faults, ``benchmarks/results/quiet7``)."""
    batch = (canvases if isinstance(canvases, np.ndarray) and canvases.ndim == 4
             else np.stack(canvases)).transpose(0, 3, 1, 2)
    if out is not None and (out.shape != batch.shape or out.dtype != np.float32
                            or not out.flags.c_contiguous):
        raise ConfigError(f"canvas_to_array out: {out.shape} {out.dtype}; expected a "
                          f"C-contiguous float32 {batch.shape}")
    return np.divide(batch, np.float32(255.0), dtype=np.float32, out=out)  # C-contiguous


def canvas_to_tensor(canvases: Sequence[np.ndarray]) -> torch.Tensor:
    """List of (S, S, 3) uint8 RGB canvases -> (B, 3, S, S) float32 tensor in [0, 1]."""
    return torch.from_numpy(canvas_to_array(canvases))


def preprocess_image(image: np.ndarray, imgsz: int, color: str = "bgr"
                     ) -> tuple[torch.Tensor, Letterbox]:
    """One image -> (3, imgsz, imgsz) float32 RGB tensor in [0, 1] and its Letterbox."""
    canvas, lb = letterbox(to_rgb(image, color), imgsz)
    return canvas_to_tensor([canvas])[0], lb


def preprocess(images: Sequence[np.ndarray], imgsz: int, color: str = "bgr"
               ) -> tuple[torch.Tensor, list[Letterbox]]:
    """Images -> (B, 3, imgsz, imgsz) float32 RGB tensor in [0, 1] and one Letterbox each."""
    x, boxes = preprocess_array(images, imgsz, color)
    return torch.from_numpy(x), boxes


def preprocess_array(images: Sequence[np.ndarray], imgsz: int, color: str = "bgr",
                     out: np.ndarray | None = None) -> tuple[np.ndarray, list[Letterbox]]:
    """:func:`preprocess` as a numpy (B, 3, imgsz, imgsz) float32 array (no torch op), into
    ``out`` when given (:func:`canvas_to_array`)."""
    if isinstance(images, np.ndarray) and images.ndim != 4:
        raise ImageError(f"images: a single array of shape {images.shape!r}; pass a list of "
                         "images (or a (B, H, W, C) array)")
    if len(images) == 0:
        raise ImageError("images: empty batch, expected at least one image")
    canvases, boxes = [], []
    for i, img in enumerate(images):
        try:
            canvas, lb = letterbox(to_rgb(img, color), imgsz)
        except ImageError as err:
            raise ImageError(f"images[{i}]: {err}") from err
        canvases.append(canvas)
        boxes.append(lb)
    return canvas_to_array(canvases, out), boxes
