"""Model and loss for a TrainConfig (the model session's API: yolo, heads, loss, weights) and
the lookup of a bare weights name on :func:`weights_search_path`."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from torch import nn

from roadside_perception.errors import WeightsError
from roadside_perception.model.train.config import TrainConfig


def weights_search_path() -> list[Path]:
    """Directories searched for a bare weights name: $RP_WEIGHTS_DIR, ../shared/weights next to
    the repository checkout, ./models (relative to the working directory)."""
    dirs = [Path(p) for p in os.environ.get("RP_WEIGHTS_DIR", "").split(os.pathsep) if p]
    repo_root = Path(__file__).resolve().parents[6]
    dirs += [repo_root.parent / "shared" / "weights", Path.cwd() / "models"]
    return dirs


def resolve_weights(spec: str) -> Path | None:
    """``scratch`` -> None; an existing path -> it; a bare name -> first hit on the search path."""
    if spec == "scratch":
        return None
    path = Path(spec).expanduser()
    if path.is_file():
        return path
    if path.parent == Path("."):
        for d in weights_search_path():
            if (d / path.name).is_file():
                return d / path.name
    searched = ", ".join(str(d) for d in weights_search_path())
    raise WeightsError(
        f"weights {spec!r} not found (as a path, or by name in: {searched}); "
        "expected an existing .pt file, a name in one of those dirs, or 'scratch'"
    )


def build_model(cfg: TrainConfig, size_norm_m: float) -> tuple[nn.Module, str]:
    """The ground-plane model for ``cfg``; returns (model, description of the initialisation).

    Official YOLOv5 weights: architecture from the checkpoint's yaml, layers 0-23 copied by name
    and shape through the safe loader, head (layer 24) left random (the paper's transfer
    learning). One of our own ground-plane checkpoints with the same ``size_norm_m``: everything,
    head included, is loaded (fine-tuning); with another class output (a vehicle-only
    checkpoint under ``--road-user-classes``) layers 0-23 are loaded and the head is transferred
    per anchor (:func:`~rp.model.weights.transfer_ground_plane_head`: box rows of the nearest
    anchor, class logits new); otherwise again only layers 0-23.
    """
    from roadside_perception.model.heads import HeadConfig
    from roadside_perception.model.weights import (
        BACKBONE_NECK_LAYERS,
        load_checkpoint,
        load_into,
        transfer_ground_plane_head,
    )
    from roadside_perception.model.yolo import YoloModel, yolov5_arch
    from roadside_perception.road_users import HEAD_CLASSES

    if cfg.head == "2d":
        return _build_model_2d(cfg)
    head = HeadConfig(kind="ground_plane", size_norm_m=size_norm_m,
                      num_classes=len(HEAD_CLASSES) if cfg.road_user_classes else 0)
    path = resolve_weights(cfg.weights)
    if path is None:
        return YoloModel(yolov5_arch(cfg.arch), head), f"scratch (yolov5{cfg.arch} layout)"
    ckpt = load_checkpoint(path)
    if ckpt.arch is None:
        raise WeightsError(f"{path}: a plain state dict without architecture; expected an "
                           "official YOLOv5 checkpoint or one of ours")
    ground_plane = (ckpt.kind == "roadside" and ckpt.head is not None
                    and ckpt.head.kind == "ground_plane" and ckpt.head.size_norm_m == size_norm_m)
    whole = ground_plane and ckpt.head.num_classes == head.num_classes  # type: ignore[union-attr]
    model = YoloModel(ckpt.arch, ckpt.head if whole else head)  # type: ignore[arg-type]
    layers = None if whole else BACKBONE_NECK_LAYERS
    keys = load_into(model, ckpt.state_dict, source=str(path), layers=layers)
    what = "all layers" if whole else "layers 0-23, head 24 random"
    if ground_plane and not whole:
        # Another class output (e.g. vehicle-only -> road-user classes): keep the box rows.
        mapping = transfer_ground_plane_head(model, ckpt.state_dict, ckpt.head,  # type: ignore[arg-type]
                                             source=str(path))
        fresh = sum(j is None for _, _, j in mapping)
        what = (f"layers 0-23, head 24 transferred per anchor ({len(mapping) - fresh} from the "
                f"nearest anchor, {fresh} new, class logits new)")
    return model, f"{path} ({ckpt.kind}: {len(keys)} tensors, {what})"


def _build_model_2d(cfg: TrainConfig) -> tuple[nn.Module, str]:
    """``--head 2d``: the standard Detect head. From a 2-D checkpoint (official COCO YOLOv5,
    ``models/coco_yolov5n.pt``, an earlier 2-D run) every layer, head included, is loaded:
    fine-tuning the COCO detector, its 80 classes kept (the labels use the COCO ids)."""
    from roadside_perception.model.heads import HeadConfig
    from roadside_perception.model.weights import load_checkpoint, load_into
    from roadside_perception.model.yolo import YoloModel, yolov5_arch

    path = resolve_weights(cfg.weights)
    if path is None:
        model = YoloModel(yolov5_arch(cfg.arch), HeadConfig(kind="detect2d", nc=80))
        return model, f"scratch (yolov5{cfg.arch} layout, Detect head, 80 classes)"
    ckpt = load_checkpoint(path)
    if ckpt.arch is None or ckpt.head is None or ckpt.head.kind != "detect2d":
        kind = None if ckpt.head is None else ckpt.head.kind
        raise WeightsError(f"{path}: --head 2d fine-tunes a 2-D (Detect) checkpoint such as "
                           f"yolov5n.pt or models/coco_yolov5n.pt, got head {kind!r}")
    model = YoloModel(ckpt.arch, ckpt.head)
    keys = load_into(model, ckpt.state_dict, source=str(path))
    return model, f"{path} ({ckpt.kind}: {len(keys)} tensors, all layers, Detect head)"


class _Detect2DTrainLoss:
    """:class:`Detect2DLoss` with the ``total`` item (per image, gains applied) the loop logs."""

    def __init__(self, model: nn.Module) -> None:
        from roadside_perception.model.loss import Detect2DLoss

        self.loss = Detect2DLoss(model)

    def __call__(self, preds: Any, targets: Any) -> tuple[Any, dict[str, Any]]:
        total, items = self.loss(preds, targets)
        c = self.loss.cfg
        per_image = c.box_gain * items["box"] + c.obj_gain * items["obj"] + \
            c.cls_gain * items["cls"]
        return total, {**items, "total": per_image}


def build_loss(model: nn.Module, cfg: TrainConfig) -> Callable[..., Any]:
    if cfg.head == "2d":
        return _Detect2DTrainLoss(model)
    from roadside_perception.model.loss import GroundPlaneLoss

    return GroundPlaneLoss(model, loss_config(cfg))


def loss_config(cfg: TrainConfig) -> Any:
    """The model session's LossConfig for ``cfg``: ``loss_weights`` = (alpha, beta, gamma),
    ``yaw_encoding`` selects the yaw loss (``paper`` MSE on psi_hat, or ``wrapped``)."""
    from roadside_perception.model.loss import LossConfig

    a, b, g = cfg.loss_weights
    return LossConfig(alpha=a, beta=b, gamma=g, yaw_loss=cfg.yaw_encoding,
                      reduction=cfg.loss_reduction)
