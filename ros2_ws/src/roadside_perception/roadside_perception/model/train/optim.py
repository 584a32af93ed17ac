"""The recipe's trainable state: freezing in paper numbering, YOLOv5's three SGD parameter
groups, the linear LR schedule with warm-up, and the EMA of the weights (package docstring)."""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
from torch import nn

from roadside_perception.errors import ConfigError
from roadside_perception.model.train.config import TrainConfig


def apply_freeze(model: nn.Module, freeze: int) -> list[int]:
    """Freeze paper layers 1..K = ``model.model[0:K]``; returns the 0-based frozen indices."""
    layers = model.model
    if freeze > len(layers) - 1:
        raise ConfigError(
            f"freeze = {freeze!r}: the model has {len(layers)} layers (paper 1..{len(layers)}, "
            f"the last one is the head); expected 0..{len(layers) - 1}"
        )
    for p in model.parameters():
        p.requires_grad_(True)
    for i in range(freeze):
        for p in layers[i].parameters():
            p.requires_grad_(False)
    return list(range(freeze))


def set_train_mode(model: nn.Module, frozen: list[int], freeze_bn_stats: bool) -> None:
    """model.train(); with ``freeze_bn_stats`` the frozen layers go back to eval mode."""
    model.train()
    if freeze_bn_stats:
        layers = model.model
        for i in frozen:
            layers[i].eval()


def param_groups(model: nn.Module) -> dict[str, list[nn.Parameter]]:
    """Trainable parameters in YOLOv5's three groups: ``decay`` (weights of convs/linears),
    ``no_decay`` (BatchNorm weights and other 1-D tensors), ``bias`` (every ``*.bias``)."""
    groups: dict[str, list[nn.Parameter]] = {"decay": [], "no_decay": [], "bias": []}
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        key = "bias" if name.endswith(".bias") else ("no_decay" if p.ndim <= 1 else "decay")
        groups[key].append(p)
    return groups


def make_optimizer(model: nn.Module, cfg: TrainConfig, weight_decay: float) -> torch.optim.SGD:
    groups = param_groups(model)
    opt = torch.optim.SGD(
        [{"params": groups["decay"], "weight_decay": weight_decay, "name": "decay"},
         {"params": groups["no_decay"], "weight_decay": 0.0, "name": "no_decay"},
         {"params": groups["bias"], "weight_decay": 0.0, "name": "bias"}],
        lr=cfg.lr0, momentum=cfg.momentum, nesterov=cfg.nesterov,
    )
    return opt


def lr_factor(epoch: int, cfg: TrainConfig) -> float:
    """YOLOv5's linear schedule: 1 at epoch 0, falling to ``lrf`` at epoch E."""
    return (1.0 - epoch / cfg.epochs) * (1.0 - cfg.lrf) + cfg.lrf


def set_lr(opt: torch.optim.Optimizer, cfg: TrainConfig, epoch: int, ni: int, nw: int) -> None:
    """Learning rate and momentum of every group at global iteration ``ni`` of ``epoch``."""
    target = cfg.lr0 * lr_factor(epoch, cfg)
    for g in opt.param_groups:
        if ni < nw:
            start = cfg.warmup_bias_lr if g["name"] == "bias" else 0.0
            g["lr"] = float(np.interp(ni, [0, nw], [start, target]))
            g["momentum"] = float(np.interp(ni, [0, nw], [cfg.warmup_momentum, cfg.momentum]))
        else:
            g["lr"], g["momentum"] = target, cfg.momentum


class ModelEMA:
    """Exponential moving average of a model's floating-point state (parameters and BN stats);
    decay ramps up as ``decay * (1 - exp(-updates / tau))`` so early updates follow the model."""

    def __init__(self, model: nn.Module, decay: float, tau: float, updates: int = 0) -> None:
        self.ema = copy.deepcopy(model).eval()
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self.decay, self.tau, self.updates = decay, tau, updates

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1.0 - math.exp(-self.updates / self.tau))
        msd = model.state_dict()
        for k, v in self.ema.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1.0 - d)
            else:
                v.copy_(msd[k])
