"""TrainConfig: every setting of a training run, validated in ``__post_init__``, stored as plain
data (``to_dict``/``from_dict``) in each checkpoint's ``train_config``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from roadside_perception.errors import ConfigError
from roadside_perception.model.data import AugmentConfig

ARCH_SIZES = ("n", "s", "m", "l", "x")
HEADS = ("ground_plane", "2d")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (stored in every checkpoint as ``train_config``).

    ``weights``: ``scratch``, a path, or a bare file name searched in :func:`weights_search_path`.
    ``arch``: YOLOv5 width/depth (n/s/m/l/x) used when ``weights == "scratch"``; otherwise the
    architecture comes from the checkpoint. ``freeze``: paper "freeze 1-K" (0 = none).
    ``patience``: stop after this many validations without improvement (0 = never).
    ``max_train_images`` / ``max_val_images``: seeded subsets for quick runs (None = all).
    ``head``: ``ground_plane`` (the paper's model) or ``2d`` (the standard YOLOv5 Detect head,
    80 COCO classes, trained on the dataset's ``labels2d/`` with :class:`Detect2DLoss`: the
    two-stage baseline fine-tuned on exactly the frames the one-stage model sees).
    """

    data: Path
    out: Path = Path("runs/train")
    weights: str = "yolov5s.pt"
    arch: str = "s"
    epochs: int = 30
    batch: int = 32
    nominal_batch: int = 64
    imgsz: int = 640
    lr0: float = 0.01
    lrf: float = 0.01
    momentum: float = 0.937
    nesterov: bool = True
    weight_decay: float = 5e-4
    warmup_epochs: float = 3.0
    warmup_min_iters: int = 100
    warmup_momentum: float = 0.8
    warmup_bias_lr: float = 0.1
    grad_clip_norm: float = 10.0
    freeze: int = 0
    freeze_bn_stats: bool = False
    yaw_encoding: str = "paper"
    loss_weights: tuple[float, float, float] = (5.0, 1.0, 10.0)
    loss_reduction: str = "mean"
    road_user_classes: bool = False  # class logits per anchor (HeadConfig.num_classes = 6)
    ema: bool = True
    ema_decay: float = 0.9999
    ema_tau: float = 2000.0
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    workers: int = 2
    device: str = "auto"
    amp: bool = True
    seed: int = 0
    deterministic: bool = True
    max_train_images: int | None = None
    max_val_images: int | None = None
    val_every: int = 1
    patience: int = 0
    log_every: int = 10
    head: str = "ground_plane"  # or "2d": the standard Detect head on labels2d/ (two_stage)

    def __post_init__(self) -> None:
        object.__setattr__(self, "data", Path(self.data))
        object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "loss_weights", tuple(float(w) for w in self.loss_weights))
        _positive = ("epochs", "batch", "nominal_batch", "imgsz", "lr0", "val_every", "log_every")
        for name in _positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"TrainConfig.{name} = {getattr(self, name)!r}, expected > 0")
        _nonneg = ("freeze", "workers", "patience", "weight_decay", "warmup_epochs",
                   "warmup_min_iters", "grad_clip_norm")
        for name in _nonneg:
            if getattr(self, name) < 0:
                raise ConfigError(f"TrainConfig.{name} = {getattr(self, name)!r}, expected >= 0")
        if self.imgsz % 32:
            raise ConfigError(f"TrainConfig.imgsz = {self.imgsz!r}, expected a multiple of 32")
        if not (0.0 < self.lrf <= 1.0 and 0.0 <= self.momentum < 1.0):
            raise ConfigError(f"TrainConfig lrf={self.lrf!r} (expected in (0, 1]), "
                              f"momentum={self.momentum!r} (expected in [0, 1))")
        if self.head not in HEADS:
            raise ConfigError(f"TrainConfig.head = {self.head!r}, expected one of {HEADS}")
        if self.arch not in ARCH_SIZES:
            raise ConfigError(f"TrainConfig.arch = {self.arch!r}, expected one of {ARCH_SIZES}")
        if self.yaw_encoding not in ("paper", "wrapped"):
            raise ConfigError(f"TrainConfig.yaw_encoding = {self.yaw_encoding!r}, paper|wrapped")
        if self.loss_reduction not in ("mean", "sum"):
            raise ConfigError(f"TrainConfig.loss_reduction = {self.loss_reduction!r}, mean|sum")
        if len(self.loss_weights) != 3 or min(self.loss_weights) < 0:
            raise ConfigError(f"TrainConfig.loss_weights = {self.loss_weights!r}, 3 values >= 0")
        if self.device not in ("auto", "cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ConfigError(f"TrainConfig.device = {self.device!r}, expected cpu|cuda|auto")
        for name in ("max_train_images", "max_val_images"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ConfigError(f"TrainConfig.{name} = {value!r}, expected None or >= 1")

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (str paths, lists): JSON-able and ``weights_only``-loadable."""
        d = dataclasses.asdict(self)
        d["data"], d["out"] = str(self.data), str(self.out)
        d["loss_weights"] = list(self.loss_weights)
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"train_config: unknown keys {unknown!r}")
        d = dict(d)
        if isinstance(d.get("augment"), dict):
            d["augment"] = AugmentConfig(**d["augment"])
        return TrainConfig(**d)
