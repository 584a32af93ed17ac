"""Training data: the on-disk dataset (docs/DESIGN.md "Dataset on disk"), augmentation, batching.

Conventions
- A sample is one roadside frame exactly as recorded (raw, distorted pixels, BGR as decoded by
  OpenCV) and its label rows ``vehicle_id x_hat y_hat w_hat l_hat psi_hat`` (ground-plane values
  normalised by the dataset's grid and ``size_norm_m``, yaw in the paper encoding).
- The image goes through the detector's own input path (:mod:`rp.model.preprocess`: ``to_rgb``,
  then ``letterbox`` to a square ``imgsz``), then becomes RGB float in [0, 1], NCHW.
- A batch is ``(images (B, 3, S, S) float32, targets (T, 7) float32, indices (B,) int64)`` with
  target rows ``[image_index_in_batch, vehicle_id, x_hat, y_hat, w_hat, l_hat, psi_hat]`` (the
  loss contract in DESIGN.md).

Why only photometric augmentation
The labels are *not* image coordinates: they are positions on the intersection ground plane, and
the network has to learn the fixed mapping "pixel of this camera -> point of the ground" (the
homography plus lens distortion) implicitly. Any geometric change of the image (flip, mosaic,
crop, scale, translation, rotation, perspective) moves the vehicles' pixels while their ground
labels stay where they are, so it would teach the network a *different* camera mapping per sample
and destroy exactly what it must learn. A horizontal flip would only be consistent together with
mirroring the camera about a ground axis, i.e. a different (mirror-image) site calibration: that
is not a valid sample of this site. The letterbox is geometric too, but it is the same fixed
transform for every frame of the camera and is applied identically at inference, so the mapping
stays one fixed function. What remains valid are changes of appearance only: HSV / brightness /
contrast jitter (lighting, weather, exposure), gaussian sensor noise, blur (focus, motion) and
JPEG re-compression (the camera stream's codec). They are applied to the raw frame before the
letterbox, so the grey padding is the same constant value as at inference.

Determinism
Every random draw of a sample comes from ``np.random.default_rng([seed, epoch, index])``: the
augmentation of image ``index`` in epoch ``epoch`` is the same whatever the number of loader
workers, the batch composition or the process (rank) that loads it. The epoch travels with the
key (:class:`EpochSampler` yields ``(epoch, index)`` pairs), so persistent workers need no state
update. The shuffling order comes from :func:`epoch_permutation` (seeded by ``seed`` and
``epoch``), so a resumed run sees the same data order as an uninterrupted one.

Loader workers are started with ``spawn`` and kept for the whole run: forking a process whose
OpenCV thread pool is already running deadlocks the child in OpenCV (observed with
``cv2.setNumThreads`` and pool teardown in forked DataLoader workers); spawn also stays safe once
CUDA is initialised.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from roadside_perception.errors import ConfigError, DatasetError
from roadside_perception.ground_truth.labels import in_grid, read_label_classes, read_label_file
from roadside_perception.ground_truth.manifest import (  # noqa: F401  (re-exported)
    DatasetItem,
    DatasetManifest,
    load_manifest,
)
from roadside_perception.model.preprocess import letterbox, to_rgb

logger = logging.getLogger(__name__)

def read_labels(path: Path) -> np.ndarray:
    """Label file -> (N, 6) float32 ``[vehicle_id, x_hat, y_hat, w_hat, l_hat, psi_hat]``
    (the format's one home is :mod:`rp.ground_truth.labels`); DatasetError naming file:line."""
    ids, labels = read_label_file(path)
    if not np.all(np.isfinite(labels)):
        raise DatasetError(f"{path}: non-finite label values {labels[~np.isfinite(labels)]!r}")
    return np.column_stack([ids.astype(np.float32), labels.astype(np.float32)]).reshape(-1, 6)


@dataclass(frozen=True)
class AugmentConfig:
    """Photometric augmentation only (see the module docstring). Probabilities in [0, 1].

    hsv_*: YOLOv5-style HSV gains (fractions), brightness: shift as a fraction of 255,
    contrast: gain range 1 +- contrast, noise_std: max gaussian sigma as a fraction of 255,
    blur_kernel_px: max (odd) gaussian kernel size, jpeg_quality_min: lowest re-encode quality.
    """

    hsv_h: float = 0.015
    hsv_s: float = 0.7
    hsv_v: float = 0.4
    brightness: float = 0.1
    contrast: float = 0.2
    brightness_contrast_prob: float = 0.5
    noise_std: float = 0.02
    noise_prob: float = 0.3
    blur_kernel_px: int = 5
    blur_prob: float = 0.1
    jpeg_quality_min: int = 40
    jpeg_prob: float = 0.3

    def __post_init__(self) -> None:
        for name in ("brightness_contrast_prob", "noise_prob", "blur_prob", "jpeg_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"AugmentConfig.{name} = {getattr(self, name)!r}, in [0, 1]")
        for name in ("hsv_h", "hsv_s", "hsv_v", "brightness", "contrast", "noise_std"):
            if getattr(self, name) < 0.0:
                raise ConfigError(f"AugmentConfig.{name} = {getattr(self, name)!r}, expected >= 0")
        if self.blur_kernel_px < 1 or not 1 <= self.jpeg_quality_min <= 100:
            raise ConfigError(
                f"AugmentConfig blur_kernel_px={self.blur_kernel_px!r} (>= 1), "
                f"jpeg_quality_min={self.jpeg_quality_min!r} (1..100)"
            )

    @staticmethod
    def off() -> AugmentConfig:
        """No augmentation at all (validation, overfit tests)."""
        return AugmentConfig(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1, 0.0, 100, 0.0)


def augment_image(img_bgr: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """Photometric augmentation of a uint8 BGR image; returns a new uint8 array, same shape."""
    img = img_bgr
    if cfg.jpeg_prob > 0 and rng.random() < cfg.jpeg_prob:
        quality = int(rng.integers(cfg.jpeg_quality_min, 101))
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if cfg.blur_kernel_px >= 3 and cfg.blur_prob > 0 and rng.random() < cfg.blur_prob:
        k = 2 * int(rng.integers(1, cfg.blur_kernel_px // 2 + 1)) + 1
        img = cv2.GaussianBlur(img, (k, k), 0)
    if cfg.hsv_h or cfg.hsv_s or cfg.hsv_v:
        img = _hsv_jitter(img, cfg, rng)
    if cfg.brightness_contrast_prob > 0 and rng.random() < cfg.brightness_contrast_prob:
        gain = 1.0 + rng.uniform(-cfg.contrast, cfg.contrast)
        shift = 255.0 * rng.uniform(-cfg.brightness, cfg.brightness)
        img = cv2.convertScaleAbs(img, alpha=gain, beta=shift)
    if cfg.noise_std > 0 and cfg.noise_prob > 0 and rng.random() < cfg.noise_prob:
        sigma = 255.0 * rng.uniform(0.0, cfg.noise_std)
        noisy = img.astype(np.float32) + rng.normal(0.0, sigma, img.shape).astype(np.float32)
        img = np.clip(noisy, 0, 255).astype(np.uint8)
    return img if img is not img_bgr else img_bgr.copy()


def _hsv_jitter(img: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """Random gains on hue (cyclic, OpenCV's 0..179), saturation and value (lookup tables)."""
    gains = rng.uniform(-1.0, 1.0, 3) * np.array([cfg.hsv_h, cfg.hsv_s, cfg.hsv_v]) + 1.0
    hue, sat, val = cv2.split(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
    x = np.arange(256, dtype=np.float32)
    lut_h = ((x * gains[0]) % 180).astype(np.uint8)
    lut_s = np.clip(x * gains[1], 0, 255).astype(np.uint8)
    lut_v = np.clip(x * gains[2], 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(hue, lut_h), cv2.LUT(sat, lut_s), cv2.LUT(val, lut_v)))
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def epoch_permutation(n: int, seed: int, epoch: int) -> np.ndarray:
    """The shuffled sample order of one epoch: a pure function of (n, seed, epoch)."""
    return np.random.default_rng([seed, epoch, 0x5EED]).permutation(n)


class GroundPlaneDataset(torch.utils.data.Dataset):  # type: ignore[type-arg]
    """Images + ground-plane labels of some splits of a dataset directory.

    ``max_images`` keeps a seeded random subset (for quick runs). Keys are ``index`` (epoch 0)
    or ``(epoch, index)``; the epoch enters the augmentation seed.
    Label rows whose (x_hat, y_hat) fall outside [0, 1] (outside the detector's grid) are dropped.
    ``with_classes``: each sample's label rows get a seventh column, the road-user class index
    (``rp.ground_truth.labels.read_label_classes``; −1 where a row has none), so batches carry
    (T, 8) targets for a class head.
    """

    def __init__(
        self,
        manifest: DatasetManifest,
        splits: Sequence[str],
        imgsz: int,
        augment: AugmentConfig | None = None,
        seed: int = 0,
        max_images: int | None = None,
        with_classes: bool = False,
    ) -> None:
        items = manifest.split(splits)
        if max_images is not None and max_images < len(items):
            rng = np.random.default_rng([seed, 0xA11])
            keep = np.sort(rng.choice(len(items), max_images, replace=False))
            items = tuple(items[i] for i in keep)
        self.root = manifest.root
        self.items = items
        self.imgsz = int(imgsz)
        self.augment = augment
        self.seed = int(seed)
        self.with_classes = bool(with_classes)
        self._labels = [self._load_labels(it) for it in items]

    def _load_labels(self, item: DatasetItem) -> np.ndarray:
        labels = read_labels(self.root / item.label)
        inside = in_grid(labels[:, 1:])
        if not inside.all():
            logger.warning("%s: dropped %d label rows outside the grid", item.label,
                           int((~inside).sum()))
        if self.with_classes:
            classes = read_label_classes(self.root / item.label).astype(np.float32)
            labels = np.column_stack([labels, classes]).astype(np.float32)
        return labels[inside]

    def __len__(self) -> int:
        return len(self.items)

    def labels(self, index: int) -> np.ndarray:
        """(N, 6) float32 label rows of sample ``index`` ((N, 7) ``with_classes``)."""
        return self._labels[index]

    def load_image(self, index: int) -> np.ndarray:
        """Decoded uint8 BGR frame of sample ``index`` (no augmentation, no letterbox)."""
        path = self.root / self.items[index].file
        data = np.fromfile(str(path), dtype=np.uint8) if path.is_file() else None
        img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data is not None and data.size else None
        if img is None:
            raise DatasetError(f"{path}: missing or not a decodable image")
        return img

    def __getitem__(self, key: int | tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor, int]:
        epoch, index = (0, int(key)) if not isinstance(key, tuple) else (int(key[0]), int(key[1]))
        img = self.load_image(index)
        if self.augment is not None:
            rng = np.random.default_rng([self.seed, epoch, index])
            img = augment_image(img, self.augment, rng)
        canvas, _ = letterbox(to_rgb(img, "bgr"), self.imgsz)  # the detector's input path
        chw = np.ascontiguousarray(canvas.transpose(2, 0, 1))
        return torch.from_numpy(chw), torch.from_numpy(self._labels[index]), index


class Box2DDataset(GroundPlaneDataset):
    """Images + 2-D box labels (``labels2d/``: YOLO rows ``class cx cy w h`` normalised by the
    source image) for the standard Detect head. Items are ``(image, (N, 5) [class, cx, cy, w,
    h] normalised by the letterboxed canvas, index)``: the letterbox is the detector's fixed
    input transform, so the boxes are moved with it; augmentation is photometric only, as for
    the ground-plane model."""

    def _load_labels(self, item: DatasetItem) -> np.ndarray:
        if item.label2d is None:
            raise DatasetError(f"{self.root}: image {item.file!r} has no 2-D labels "
                               "('label2d'); rebuild the dataset with this version's "
                               "make_dataset to train --head 2d")
        path = self.root / item.label2d
        try:
            empty = path.stat().st_size == 0  # a frame without labelled vehicles
            rows = np.zeros((0, 5), np.float32) if empty else \
                np.loadtxt(path, dtype=np.float32, ndmin=2)
        except (OSError, ValueError) as err:
            raise DatasetError(f"{path}: unreadable 2-D label file ({err})") from err
        rows = rows.reshape(-1, 5) if rows.size else np.zeros((0, 5), np.float32)
        if rows.size and (not np.all(np.isfinite(rows)) or rows[:, 1:].min() < 0
                          or rows[:, 1:].max() > 1 or rows[:, 0].min() < 0):
            raise DatasetError(f"{path}: expected rows 'class cx cy w h' with a class id >= 0 "
                               "and values in [0, 1]")
        return rows

    def __getitem__(self, key: int | tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor, int]:
        epoch, index = (0, int(key)) if not isinstance(key, tuple) else (int(key[0]), int(key[1]))
        img = self.load_image(index)
        h, w = img.shape[:2]
        if self.augment is not None:
            rng = np.random.default_rng([self.seed, epoch, index])
            img = augment_image(img, self.augment, rng)
        canvas, lb = letterbox(to_rgb(img, "bgr"), self.imgsz)
        rows = self._labels[index].copy()
        if len(rows):
            centre = lb.to_canvas(rows[:, 1:3] * [w, h])
            rows[:, 1:3] = centre / self.imgsz
            rows[:, 3:5] = rows[:, 3:5] * [w, h] * lb.scale / self.imgsz
        chw = np.ascontiguousarray(canvas.transpose(2, 0, 1))
        return torch.from_numpy(chw), torch.from_numpy(rows.astype(np.float32)), index


def collate(
    batch: Sequence[tuple[torch.Tensor, torch.Tensor, int]],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Stack images (uint8 -> float [0, 1]) and build the (T, 7) target tensor."""
    images = torch.stack([b[0] for b in batch]).float().div_(255.0)
    rows = [
        torch.cat([torch.full((len(b[1]), 1), float(i)), b[1]], dim=1) for i, b in enumerate(batch)
    ]
    targets = torch.cat(rows) if rows else torch.zeros((0, 7))
    indices = torch.tensor([b[2] for b in batch], dtype=torch.int64)
    return images, targets.float(), indices


class EpochSampler(torch.utils.data.Sampler):  # type: ignore[type-arg]
    """Seeded per-epoch shuffling, optionally sharded over ``world_size`` ranks (DDP).

    Like ``DistributedSampler``, the permutation is padded (by repeating its head) to a multiple of
    ``world_size`` and rank ``r`` takes every ``world_size``-th index starting at ``r``.
    ``world_size = 1`` is plain seeded shuffling; ``shuffle=False`` keeps manifest order.
    Yields ``(epoch, index)`` keys for :class:`GroundPlaneDataset`; :meth:`indices` gives the
    bare indices.
    """

    def __init__(
        self, n: int, seed: int, shuffle: bool = True, rank: int = 0, world_size: int = 1
    ) -> None:
        self.n, self.seed, self.shuffle = n, seed, shuffle
        self.rank, self.world_size = rank, world_size
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def indices(self) -> list[int]:
        if self.shuffle:
            idx = epoch_permutation(self.n, self.seed, self.epoch).tolist()
        else:
            idx = list(range(self.n))
        total = int(math.ceil(self.n / self.world_size)) * self.world_size
        idx += idx[: total - len(idx)] if idx else []
        return idx[self.rank : total : self.world_size]

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter([(self.epoch, i) for i in self.indices()])

    def __len__(self) -> int:
        return int(math.ceil(self.n / self.world_size))


def make_loader(
    dataset: GroundPlaneDataset,
    batch_size: int,
    sampler: EpochSampler,
    workers: int,
) -> torch.utils.data.DataLoader:  # type: ignore[type-arg]
    """A DataLoader with :func:`collate`; ``workers`` > 0: persistent spawned worker processes
    (module docstring)."""
    extra: dict[str, Any] = {}
    if workers > 0:
        extra = {"multiprocessing_context": "spawn", "persistent_workers": True,
                 "worker_init_fn": _worker_init}
    return torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, sampler=sampler, num_workers=workers,
        collate_fn=collate, pin_memory=False, drop_last=False, **extra,
    )


def _worker_init(worker_id: int) -> None:
    """Each (spawned) loader worker: one OpenCV and one torch thread, seeded torch/numpy/random
    (augmentation draws from its own per-sample generator; this guards third-party code)."""
    import random

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)
