"""Losses: the paper's ground-plane loss and the standard YOLOv5 2-D detection loss.

GroundPlaneLoss (paper Sec. III-B)
----------------------------------
``targets``: (T, 7) float rows ``[image_index_in_batch, vehicle_id, x̂, ŷ, ŵ, l̂, ψ̂]`` (DESIGN.md;
ŵ = width_m / size_norm_m, ψ̂ = (wrap_angle(ψ) + π) / 2π). Positives per layer come from
:func:`rp.model.targets.assign_layer` (centre cell + 2 neighbours, anchor ratio test on (ŵ, l̂)).
For the positives of layer l (notation of :mod:`rp.model.heads`)::

    L_pos  = mean_P [ (2σ(tx) − 0.5 − ox)² + (2σ(ty) − 0.5 − oy)² ]   o = centre offset in the cell
    L_size = mean_P [ (â_w (2σ(tw))² − ŵ)² + (â_l (2σ(tl))² − l̂)² ]   â = anchor_m / size_norm_m
    L_yaw  = mean_P [ (σ(tψ) − ψ̂)² ]                         yaw_loss="paper" (jumps at ±π)
           = mean_P [ (wrap_angle(2π (σ(tψ) − ψ̂)) / 2π)² ]   yaw_loss="wrapped" (same outputs)
    L_obj  = BCE(tp, tobj) over all cells and anchors, weighted by balance[l] = 4.0, 1.0, 0.4

Road-user class output (``HeadConfig.num_classes`` K > 0): ``targets`` may have an eighth
column, the class index (:data:`rp.road_users.HEAD_CLASSES`; −1: no class label). For the
positives with a class, ``L_cls = mean_P CE(class logits, class)`` (cross-entropy of the
softmax the decoder reports), added as ``δ L_cls`` (``LossConfig.delta``, default 1) beside the
box terms; returned as ``cls`` (0 without a class head). Objects without a label stay
negatives for objectness, as in the paper, so pedestrians and cyclists *without* labels teach
a vehicle-only head not to fire on them, and with labels teach a class head their class.

Position is the offset within the grid cell, **in cell units** (YOLOv5's box-offset convention and
the paper's wording "offset error within the grid cell"). This deviates from the paper's equation,
which writes the normalised position x̂ ∈ [0, 1] of the whole grid: that error is ours divided by
the layer's cells per side (nx), so relative to L_size and L_yaw our L_pos weighs nx² more
(40² / 20² / 10² at 320 px). Sizes and yaw use the paper's [0, 1] normalisation. ``tobj`` is 1
at positives (``obj_target="one"``) or, with ``obj_target="quality"``, ``exp(−2 |Δo|²)`` of the
detached centre error in cells (in the spirit of YOLOv5's IoU-valued objectness target); 0
elsewhere.

Reduction. ``reduction="mean"`` (default, YOLOv5-like): per-layer means over positives, summed
over layers; ``total = B · (obj_gain L_obj + α L_pos + β L_size + γ L_yaw)`` with B the batch
size (a deviation from the paper, whose equations sum). ``reduction="sum"`` (the paper's
equations): box terms are sums over all positives instead of means; ``total = B · obj_gain L_obj
+ α L_pos + β L_size + γ L_yaw``. The returned components
(``box = α L_pos + β L_size + γ L_yaw``, ``obj``, ``pos``, ``size``, ``yaw``) are detached and not
multiplied by B.

Detect2DLoss (standard YOLOv5 recipe, for a two-stage baseline)
---------------------------------------------------------------
``targets``: (T, 6) rows ``[image_index, class, cx, cy, w, h]`` normalised to the (letterboxed)
network input. CIoU box loss on positives, objectness BCE with target CIoU.clamp(0) (detached),
class BCE; ``total = B · (box_gain L_box + obj_gain L_obj + cls_gain L_cls)``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from roadside_perception.errors import ConfigError, ModelError
from roadside_perception.model.heads import Detect2D, GroundPlaneHead
from roadside_perception.model.targets import LayerTargets, assign_layer

TWO_PI = 2.0 * math.pi


def wrap_angle_t(a: torch.Tensor) -> torch.Tensor:
    """Torch twin of ``rp.geometry.wrap_angle``: wrap to (−π, π] (differentiable, slope 1)."""
    return a + TWO_PI * torch.floor((math.pi - a) / TWO_PI)


@dataclass(frozen=True)
class LossConfig:
    """Weights and options of :class:`GroundPlaneLoss` (module docstring)."""

    alpha: float = 5.0  # position weight
    beta: float = 1.0  # size weight
    gamma: float = 10.0  # yaw weight
    delta: float = 1.0  # class weight (class head only)
    obj_gain: float = 1.0
    balance: tuple[float, float, float] = (4.0, 1.0, 0.4)  # objectness weight per layer P3..P5
    anchor_t: float = 4.0
    yaw_loss: str = "paper"  # "paper" | "wrapped"
    obj_target: str = "one"  # "one" | "quality"
    reduction: str = "mean"  # "mean" (YOLOv5-like) | "sum" (paper)

    def __post_init__(self) -> None:
        for name in ("alpha", "beta", "gamma", "delta", "obj_gain"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"LossConfig.{name}: {getattr(self, name)!r}, expected >= 0")
        if len(self.balance) != 3 or any(b < 0 for b in self.balance):
            raise ConfigError(f"LossConfig.balance: {self.balance!r}, expected 3 values >= 0")
        if not self.anchor_t > 1:
            raise ConfigError(f"LossConfig.anchor_t: {self.anchor_t!r}, expected > 1")
        choices = (("yaw_loss", ("paper", "wrapped")), ("obj_target", ("one", "quality")),
                   ("reduction", ("mean", "sum")))
        for name, allowed in choices:
            if getattr(self, name) not in allowed:
                raise ConfigError(f"LossConfig.{name}: {getattr(self, name)!r}, expected one of "
                                  f"{allowed}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["balance"] = list(self.balance)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LossConfig:
        try:
            return cls(**{**d, "balance": tuple(d.get("balance", cls.balance))})
        except TypeError as err:
            raise ConfigError(f"LossConfig: {err}") from err


def _check_targets(targets: torch.Tensor, cols: int | tuple[int, ...], batch: int) -> None:
    allowed = (cols,) if isinstance(cols, int) else cols
    if targets.ndim != 2 or targets.shape[1] not in allowed:
        raise ModelError(f"loss targets: shape {tuple(targets.shape)!r}, expected (T, "
                         f"{' or '.join(map(str, allowed))})")
    if targets.numel() and (targets[:, 0].min() < 0 or targets[:, 0].max() >= batch):
        raise ModelError(f"loss targets: image index range [{targets[:, 0].min().item()!r}, "
                         f"{targets[:, 0].max().item()!r}] outside batch of {batch}")


class GroundPlaneLoss:
    """``loss(preds, targets) -> (total, {"box", "obj", "pos", "size", "yaw", "cls"})``."""

    def __init__(self, model: nn.Module, cfg: LossConfig | None = None) -> None:
        head = getattr(model, "head", model)
        if not isinstance(head, GroundPlaneHead):
            raise ModelError(f"GroundPlaneLoss needs a GroundPlaneHead, got {type(head).__name__}")
        self.head = head
        self.cfg = cfg or LossConfig()

    def __call__(self, preds: list[torch.Tensor], targets: torch.Tensor
                 ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        cfg = self.cfg
        batch = preds[0].shape[0]
        targets = targets.to(preds[0].device, torch.float32)
        _check_targets(targets, (7, 8), batch)
        if targets.shape[1] == 8 and targets.numel() and \
                targets[:, 7].max() >= max(self.head.num_classes, 1):
            raise ModelError(f"loss targets: class index {int(targets[:, 7].max())} for a head "
                             f"with {self.head.num_classes} classes")
        anchors = self.head.anchors_hat().to(preds[0].device)
        zero = preds[0].sum() * 0.0
        pos, size, yaw, obj, cls = zero, zero, zero, zero, zero
        for i, p in enumerate(preds):
            _, _, ny, nx, _ = p.shape
            lt = assign_layer(targets[:, 0], targets[:, 2:4], targets[:, 4:6], anchors[i],
                              ny, nx, cfg.anchor_t)
            tobj = torch.zeros_like(p[..., 0])
            if lt.b.numel():
                lp, ls, ly, quality = self._positives(p, lt, targets, anchors[i])
                pos, size, yaw = pos + lp, size + ls, yaw + ly
                cls = cls + self._class_loss(p, lt, targets)
                tobj[lt.b, lt.a, lt.gj, lt.gi] = quality.to(tobj.dtype)
            obj = obj + cfg.balance[i] * F.binary_cross_entropy_with_logits(p[..., 0], tobj)
        box = cfg.alpha * pos + cfg.beta * size + cfg.gamma * yaw
        if cfg.reduction == "mean":
            total = batch * (cfg.obj_gain * obj + box + cfg.delta * cls)
        else:
            total = batch * cfg.obj_gain * obj + box + cfg.delta * cls
        parts = {"box": box, "obj": obj, "pos": pos, "size": size, "yaw": yaw, "cls": cls}
        return total, {k: v.detach() for k, v in parts.items()}

    def _class_loss(self, p: torch.Tensor, lt: LayerTargets, targets: torch.Tensor
                    ) -> torch.Tensor:
        """Cross-entropy of the class logits at one layer's positives with a class label."""
        if not self.head.num_classes or targets.shape[1] < 8:
            return p.sum() * 0.0
        tcls = targets[lt.t, 7].long()
        labelled = tcls >= 0
        if not bool(labelled.any()):
            return p.sum() * 0.0
        logits = p[lt.b, lt.a, lt.gj, lt.gi][labelled][:, 6:].float()
        return F.cross_entropy(logits, tcls[labelled],
                               reduction="mean" if self.cfg.reduction == "mean" else "sum")

    def _positives(self, p: torch.Tensor, lt: LayerTargets, targets: torch.Tensor,
                   anchors: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Position, size, yaw losses of one layer's positives and their objectness targets."""
        s = p[lt.b, lt.a, lt.gj, lt.gi][:, :6].float().sigmoid()  # (P, 6)
        tgt = targets[lt.t]
        pxy = 2.0 * s[:, 1:3] - 0.5
        pwl = anchors[lt.a] * (2.0 * s[:, 3:5]) ** 2
        if self.cfg.yaw_loss == "paper":
            dyaw = s[:, 5] - tgt[:, 6]
        else:
            dyaw = wrap_angle_t(TWO_PI * (s[:, 5] - tgt[:, 6])) / TWO_PI
        terms = (((pxy - lt.offset) ** 2).sum(1), ((pwl - tgt[:, 4:6]) ** 2).sum(1), dyaw**2)
        red = torch.mean if self.cfg.reduction == "mean" else torch.sum
        if self.cfg.obj_target == "one":
            quality = torch.ones_like(s[:, 0])
        else:
            quality = torch.exp(-2.0 * ((pxy.detach() - lt.offset) ** 2).sum(1))
        return red(terms[0]), red(terms[1]), red(terms[2]), quality


def bbox_ciou(box1: torch.Tensor, box2: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Complete IoU of paired (N, 4) ``[cx, cy, w, h]`` boxes (Zheng et al. 2020)."""
    (x1, y1, w1, h1), (x2, y2, w2, h2) = box1.unbind(-1), box2.unbind(-1)
    ix = (torch.minimum(x1 + w1 / 2, x2 + w2 / 2) - torch.maximum(x1 - w1 / 2, x2 - w2 / 2))
    iy = (torch.minimum(y1 + h1 / 2, y2 + h2 / 2) - torch.maximum(y1 - h1 / 2, y2 - h2 / 2))
    inter = ix.clamp(min=0) * iy.clamp(min=0)
    union = w1 * h1 + w2 * h2 - inter + eps
    iou = inter / union
    cw = torch.maximum(x1 + w1 / 2, x2 + w2 / 2) - torch.minimum(x1 - w1 / 2, x2 - w2 / 2)
    ch = torch.maximum(y1 + h1 / 2, y2 + h2 / 2) - torch.minimum(y1 - h1 / 2, y2 - h2 / 2)
    c2 = cw**2 + ch**2 + eps  # squared diagonal of the enclosing box
    rho2 = (x2 - x1) ** 2 + (y2 - y1) ** 2  # squared centre distance
    v = (4 / math.pi**2) * (torch.atan(w2 / (h2 + eps)) - torch.atan(w1 / (h1 + eps))) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + (1 + eps))
    return iou - (rho2 / c2 + v * alpha)


@dataclass(frozen=True)
class Detect2DLossConfig:
    """Gains of :class:`Detect2DLoss` (YOLOv5's scratch hyper-parameters as defaults)."""

    box_gain: float = 0.05
    obj_gain: float = 1.0
    cls_gain: float = 0.5
    balance: tuple[float, float, float] = (4.0, 1.0, 0.4)
    anchor_t: float = 4.0


class Detect2DLoss:
    """``loss(preds, targets) -> (total, {"box", "obj", "cls"})`` for a :class:`Detect2D` head."""

    def __init__(self, model: nn.Module, cfg: Detect2DLossConfig | None = None) -> None:
        head = getattr(model, "head", model)
        if not isinstance(head, Detect2D):
            raise ModelError(f"Detect2DLoss needs a Detect2D head, got {type(head).__name__}")
        self.head = head
        self.cfg = cfg or Detect2DLossConfig()

    def __call__(self, preds: list[torch.Tensor], targets: torch.Tensor
                 ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        cfg, head = self.cfg, self.head
        batch = preds[0].shape[0]
        targets = targets.to(preds[0].device, torch.float32)
        _check_targets(targets, 6, batch)
        zero = preds[0].sum() * 0.0
        lbox, lobj, lcls = zero, zero, zero
        for i, p in enumerate(preds):
            _, _, ny, nx, _ = p.shape
            scale = torch.tensor([nx, ny], device=p.device, dtype=torch.float32)
            anchors = head.anchors[i].to(p.device)  # grid units
            lt = assign_layer(targets[:, 0], targets[:, 2:4], targets[:, 4:6] * scale, anchors,
                              ny, nx, cfg.anchor_t)
            tobj = torch.zeros_like(p[..., 4])
            if lt.b.numel():
                ps = p[lt.b, lt.a, lt.gj, lt.gi].float()
                pxy = 2.0 * ps[:, 0:2].sigmoid() - 0.5
                pwh = (2.0 * ps[:, 2:4].sigmoid()) ** 2 * anchors[lt.a]
                twh = targets[lt.t, 4:6] * scale
                ciou = bbox_ciou(torch.cat((pxy, pwh), 1), torch.cat((lt.offset, twh), 1))
                lbox = lbox + (1.0 - ciou).mean()
                tobj[lt.b, lt.a, lt.gj, lt.gi] = ciou.detach().clamp(min=0).to(tobj.dtype)
                if head.nc > 1:
                    tcls = torch.zeros_like(ps[:, 5:])
                    tcls[torch.arange(len(lt.t)), targets[lt.t, 1].long()] = 1.0
                    lcls = lcls + F.binary_cross_entropy_with_logits(ps[:, 5:], tcls)
            lobj = lobj + cfg.balance[i] * F.binary_cross_entropy_with_logits(p[..., 4], tobj)
        total = batch * (cfg.box_gain * lbox + cfg.obj_gain * lobj + cfg.cls_gain * lcls)
        return total, {"box": lbox.detach(), "obj": lobj.detach(), "cls": lcls.detach()}
