"""Our training checkpoints (``last.pt``/``best.pt``): layout in :func:`checkpoint_dict`, atomic
save, ``weights_only`` load, and the TrainConfig of a run to resume."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

import torch
from torch import nn

from roadside_perception.atomic import atomic_open
from roadside_perception.errors import WeightsError
from roadside_perception.model.train.build import loss_config
from roadside_perception.model.train.config import TrainConfig
from roadside_perception.model.train.optim import ModelEMA

CHECKPOINT_FORMAT = "roadside-perception-checkpoint"
CHECKPOINT_VERSION = 1


def _float_state(module: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().to("cpu", copy=True) for k, v in module.state_dict().items()}


def checkpoint_dict(
    model: nn.Module, ema: ModelEMA | None, cfg: TrainConfig, grid: dict[str, float],
    epoch: int, metrics: dict[str, float | None], train_state: dict[str, Any] | None,
) -> dict[str, Any]:
    """Our checkpoint (DESIGN.md keys plus two): ``state_dict`` holds the weights to deploy (the
    EMA when enabled, ``"ema": True`` then); ``train_state`` (``last.pt`` only) holds what
    ``resume`` needs: ``model`` (raw weights), ``optimizer``, ``scaler``, ``ema_updates``,
    ``best_fitness``, ``best_epoch``, ``bad_epochs``, ``history`` (results.csv rows), ``rng``."""
    deploy = ema.ema if ema is not None else model
    return {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "arch": copy.deepcopy(model.arch),  # type: ignore[union-attr]
        "head": model.head_cfg.to_dict(),  # type: ignore[union-attr]
        "imgsz": cfg.imgsz,
        "grid": dict(grid),
        "size_norm_m": float(model.head_cfg.size_norm_m),  # type: ignore[union-attr]
        "yaw_encoding": cfg.yaw_encoding,
        "loss": loss_config(cfg).to_dict(),
        "train_config": cfg.to_dict(),
        "state_dict": _float_state(deploy),
        "ema": ema is not None,
        "epoch": epoch,
        "metrics": dict(metrics),
        **({"train_state": train_state} if train_state is not None else {}),
    }


def save_checkpoint_file(ckpt: dict[str, Any], path: Path) -> None:
    """Atomic write (temp file + rename) so an interrupted save never leaves a torn last.pt."""
    with atomic_open(path, "wb") as f:
        torch.save(ckpt, f)


def load_training_checkpoint(path: Path) -> dict[str, Any]:
    """Our own checkpoint with ``torch.load(weights_only=True)``; WeightsError when unusable."""
    try:
        ckpt = torch.load(Path(path), map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError) as err:
        raise WeightsError(f"{path}: cannot load checkpoint: {err}") from err
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise WeightsError(f"{path}: not a {CHECKPOINT_FORMAT!r} file")
    return ckpt


def resume_config(path: Path, **overrides: Any) -> TrainConfig:
    """The TrainConfig stored in ``path`` (a last.pt with ``train_state``), with ``overrides``
    (e.g. ``device``, ``workers``, ``epochs`` to extend a finished run)."""
    ckpt = load_training_checkpoint(path)
    if "train_state" not in ckpt:
        raise WeightsError(f"{path}: has no 'train_state' (resume needs a last.pt, not best.pt)")
    return dataclasses.replace(TrainConfig.from_dict(ckpt["train_config"]), **overrides)
