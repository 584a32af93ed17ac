"""Output heads (layer 24): the paper's ground-plane head and the standard 2-D YOLOv5 Detect head.

Both heads are ``nl = 3`` 1x1 convolutions ``m.0/1/2`` on the P3/P4/P5 features (strides 8, 16,
32), each with ``na = 3`` anchors x ``no`` outputs. ``forward`` returns the raw logits reshaped to
``(B, na, ny, nx, no)``; ``decode`` turns them into per-anchor predictions.

Ground-plane head (``no = 6``, channel order ``[p, x̂, ŷ, ŵ, l̂, ψ̂]``, the paper's eq. (output))
-------------------------------------------------------------------------------------------------
The three output grids (``nx = ny = imgsz / stride`` for the square letterboxed input) tile the
top-view rectangle ``GridBounds`` of frame F, *not* the image: column ``cx`` / row ``cy`` of an
output grid is a patch of the ground (north-up raster, DESIGN.md "Top-view grid"). With ``σ`` the
logistic function and ``t*`` the raw outputs of one anchor in cell ``(cx, cy)``::

    p  = σ(tp)                                   objectness
    x̂  = (cx + 2σ(tx) − 0.5) / nx                normalised position in GridBounds, [0, 1]
    ŷ  = (cy + 2σ(ty) − 0.5) / ny                (the centre may lie up to 1.5 cells away)
    w  = a_w (2σ(tw))²  [m],   ŵ = w / size_norm_m
    l  = a_l (2σ(tl))²  [m],   l̂ = l / size_norm_m
    ψ̂  = σ(tψ) ∈ (0, 1),       yaw_rad = unit_to_yaw(ψ̂) = 2π ψ̂ − π   (rp.geometry)

``(a_w, a_l)`` are anchor footprints (width, length) in metres, see :data:`GROUND_PLANE_ANCHORS_M`.
The head predicts the *full* heading (front of the vehicle, −π..π], not an axis modulo π: a
vehicle's front is visible in the roadside image, and the tracker needs the direction of travel.

Road-user class output (``HeadConfig.num_classes`` K > 0; default 0 = the paper's head)
------------------------------------------------------------------------------------------
The same 1x1 convolutions get K more channels per anchor: class logits beside
``[p, x̂, ŷ, ŵ, l̂, ψ̂]`` (``no = 6 + K``), in the order of :data:`rp.road_users.HEAD_CLASSES`
(car, truck, bus, motorcycle, bicycle, pedestrian). ``decode`` appends their softmax
(K probabilities summing to 1, given an object): ``(B, N, 6 + K)``. One head, not a second
one, because the class is a property of the very anchor that found the object: no second
assignment or NMS, one ONNX output, and the box channels keep their meaning so a vehicle-only
checkpoint's box weights are the starting point of a fine-tune. Pedestrians (0.5 m) and
cyclists are far below the vehicle anchors' ratio test (anchor_t = 4 against 1.8 x 4.2 m), so
a class head uses :data:`ROAD_USER_ANCHORS_M` by default: P3's smallest anchor becomes a
0.7 x 0.7 m person / 0.7 x 1.8 m two-wheeler pair and the rest shift up one place.

2-D head (:class:`Detect2D`, ``no = 5 + nc``)
---------------------------------------------
Standard YOLOv5 v6 decoding in input pixels: ``xy = (2σ(t) − 0.5 + c) s``, ``wh = (2σ(t))² a``,
objectness and class scores ``σ``. Anchors are stored (buffer ``anchors``) in grid units like the
official checkpoints, so an official ``model.24`` loads into it unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from roadside_perception.errors import ModelError

HEAD_KINDS = ("ground_plane", "detect2d")

# Ground-plane anchors (width_m, length_m) per output layer.  P3 (finest grid): passenger cars;
# P4: large cars, SUVs, vans, pick-ups; P5 (coarsest grid): box trucks and buses.
GROUND_PLANE_ANCHORS_M: tuple[tuple[tuple[float, float], ...], ...] = (
    ((1.8, 4.2), (1.9, 4.7), (2.0, 5.2)),
    ((2.0, 5.6), (2.1, 6.2), (2.3, 7.0)),
    ((2.5, 8.0), (2.55, 10.0), (2.6, 12.5)),
)
# With the road-user class output: P3 gets a person and a two-wheeler anchor (module docstring).
ROAD_USER_ANCHORS_M: tuple[tuple[tuple[float, float], ...], ...] = (
    ((0.7, 0.7), (0.7, 1.8), (1.8, 4.4)),
    ((1.9, 4.9), (2.0, 5.6), (2.2, 6.6)),
    ((2.4, 8.0), (2.55, 10.0), (2.6, 12.5)),
)
# Official YOLOv5 COCO anchors (width_px, height_px) per output layer (P3/8, P4/16, P5/32).
YOLOV5_ANCHORS_PX: tuple[tuple[tuple[float, float], ...], ...] = (
    ((10, 13), (16, 30), (33, 23)),
    ((30, 61), (62, 45), (59, 119)),
    ((116, 90), (156, 198), (373, 326)),
)
OBJECTS_PER_IMAGE_PRIOR = 8.0  # YOLOv5's objectness prior: ~8 objects per 640 x 640 image
PRIOR_IMGSZ = 640


def _anchor_tuple(anchors: Any) -> tuple[tuple[tuple[float, float], ...], ...]:
    """Anchors given as (3, 3, 2) nested lists or YOLOv5's flat [w, h, w, h, ...] rows."""
    rows = []
    for row in anchors:
        pairs = [pair if isinstance(pair, list | tuple) else [pair] for pair in row]
        flat = [float(v) for pair in pairs for v in pair]
        if len(flat) % 2 or not flat:
            raise ModelError(f"head anchors: row {row!r} is not a list of (w, h) pairs")
        rows.append(tuple((flat[i], flat[i + 1]) for i in range(0, len(flat), 2)))
    if len(rows) != 3 or len({len(r) for r in rows}) != 1:
        raise ModelError(f"head anchors: expected 3 rows of equal length, got {anchors!r}")
    if any(v <= 0 for r in rows for pair in r for v in pair):
        raise ModelError(f"head anchors: sizes must be > 0, got {anchors!r}")
    return tuple(rows)


@dataclass(frozen=True)
class HeadConfig:
    """Which head replaces layer 24, and its parameters.

    kind: ``"ground_plane"`` (the paper's head) or ``"detect2d"`` (standard YOLOv5 Detect).
    anchors: per layer ``na`` (w, l) pairs; metres for the ground-plane head, input pixels for
        the 2-D head. ``None`` selects :data:`GROUND_PLANE_ANCHORS_M` / :data:`YOLOV5_ANCHORS_PX`;
        YOLOv5's flat rows ``[w, h, w, h, ...]`` are accepted. Stored normalised as tuples.
    nc: number of classes of the 2-D head (ignored by the ground-plane head).
    size_norm_m: ŵ = width_m / size_norm_m (ground-plane head; DESIGN.md "Sizes").
    num_classes: ground-plane head only: 0 (default) = the paper's vehicle-only head; K > 0 =
        K road-user class logits per anchor (module docstring; K = len(HEAD_CLASSES) = 6), and
        :data:`ROAD_USER_ANCHORS_M` as the default anchors.
    """

    kind: str = "ground_plane"
    anchors: tuple[tuple[tuple[float, float], ...], ...] | None = None
    nc: int = 80
    size_norm_m: float = 20.0
    num_classes: int = 0

    def __post_init__(self) -> None:
        if self.kind not in HEAD_KINDS:
            raise ModelError(f"HeadConfig.kind: {self.kind!r} is not one of {HEAD_KINDS}")
        if self.nc < 1:
            raise ModelError(f"HeadConfig.nc: {self.nc!r}, expected >= 1")
        if not self.size_norm_m > 0:
            raise ModelError(f"HeadConfig.size_norm_m: {self.size_norm_m!r}, expected > 0")
        if isinstance(self.num_classes, bool) or not isinstance(self.num_classes, int) \
                or self.num_classes < 0 or (self.num_classes and self.kind != "ground_plane"):
            raise ModelError(f"HeadConfig.num_classes: {self.num_classes!r}, expected an "
                             f"integer >= 0 (> 0 only for the ground-plane head)")
        if self.kind != "ground_plane":
            default = YOLOV5_ANCHORS_PX
        else:
            default = ROAD_USER_ANCHORS_M if self.num_classes else GROUND_PLANE_ANCHORS_M
        resolved = _anchor_tuple(default if self.anchors is None else self.anchors)
        object.__setattr__(self, "anchors", resolved)  # normalised: (nl, na, 2) tuples

    @property
    def resolved_anchors(self) -> tuple[tuple[tuple[float, float], ...], ...]:
        """The anchors as (nl, na, 2) nested tuples (never None after construction)."""
        assert self.anchors is not None
        return self.anchors

    @property
    def no(self) -> int:
        """Outputs per anchor."""
        return 6 + self.num_classes if self.kind == "ground_plane" else 5 + self.nc

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "kind": self.kind,
            "anchors": [[list(p) for p in row] for row in self.resolved_anchors],
            "nc": self.nc,
            "size_norm_m": self.size_norm_m,
        }
        if self.num_classes:  # left out at 0: vehicle-only checkpoints stay byte-identical
            d["num_classes"] = self.num_classes
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HeadConfig:
        unknown = set(d) - {"kind", "anchors", "nc", "size_norm_m", "num_classes"}
        if unknown:
            raise ModelError(f"head config: unknown keys {sorted(unknown)!r}")
        anchors = d.get("anchors")
        return cls(
            kind=str(d.get("kind", "ground_plane")),
            anchors=None if anchors is None else _anchor_tuple(anchors),
            nc=int(d.get("nc", 80)),
            size_norm_m=float(d.get("size_norm_m", 20.0)),
            num_classes=int(d.get("num_classes", 0)),
        )


def _cell_grid(ny: int, nx: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Column and row index of every cell, shaped (1, 1, ny, nx) for broadcasting."""
    ys = torch.arange(ny, device=like.device, dtype=like.dtype)
    xs = torch.arange(nx, device=like.device, dtype=like.dtype)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return gx.view(1, 1, ny, nx), gy.view(1, 1, ny, nx)


class _HeadBase(nn.Module):
    """Shared structure: ``m`` = ModuleList of nl 1x1 convs with na * no outputs."""

    def __init__(self, ch: Sequence[int], strides: Sequence[float], cfg: HeadConfig) -> None:
        super().__init__()
        if len(ch) != 3 or len(strides) != 3:
            raise ModelError(f"head: expected 3 input layers, got channels {list(ch)!r}")
        self.cfg = cfg
        self.nl = len(ch)  # number of output layers
        self.na = len(cfg.resolved_anchors[0])  # anchors per layer
        self.no = cfg.no  # outputs per anchor
        self.strides = tuple(float(s) for s in strides)
        self.m = nn.ModuleList(nn.Conv2d(c, self.na * self.no, 1) for c in ch)

    def _objectness_prior(self, stride: float) -> float:
        cells = (PRIOR_IMGSZ / stride) ** 2
        return math.log(OBJECTS_PER_IMAGE_PRIOR / cells)

    def forward(self, feats: list[torch.Tensor]) -> list[torch.Tensor]:
        out = []
        for conv, x in zip(self.m, feats, strict=True):
            b, _, ny, nx = x.shape
            y = conv(x).view(b, self.na, self.no, ny, nx).permute(0, 1, 3, 4, 2)
            out.append(y.contiguous())
        return out


class GroundPlaneHead(_HeadBase):
    """The paper's head: per anchor ``[p, x̂, ŷ, ŵ, l̂, ψ̂]`` on a top-view grid (see module)."""

    def __init__(self, ch: Sequence[int], strides: Sequence[float], cfg: HeadConfig) -> None:
        if cfg.kind != "ground_plane":
            raise ModelError(f"GroundPlaneHead needs kind 'ground_plane', got {cfg.kind!r}")
        super().__init__(ch, strides, cfg)
        self.size_norm_m = cfg.size_norm_m
        self.num_classes = cfg.num_classes
        anchors = torch.tensor(cfg.resolved_anchors, dtype=torch.float32)  # (nl, na, 2) metres
        self.register_buffer("anchors_m", anchors, persistent=False)
        self.reset_bias()

    def reset_bias(self) -> None:
        """YOLOv5-style prior: objectness bias log(8 / cells at 640 px); other biases 0."""
        for conv, s in zip(self.m, self.strides, strict=True):
            assert conv.bias is not None
            with torch.no_grad():
                b = conv.bias.view(self.na, self.no)
                b.zero_()
                b[:, 0] += self._objectness_prior(s)

    def anchors_hat(self) -> torch.Tensor:
        """Anchors as (nl, na, 2) normalised sizes (ŵ, l̂) = metres / size_norm_m."""
        return self.anchors_m / self.size_norm_m

    def decode(self, preds: list[torch.Tensor]) -> torch.Tensor:
        """Raw outputs -> (B, N, 6) ``[p, x̂, ŷ, ŵ, l̂, ψ̂]``, N = Σ na·ny·nx, layers in order;
        with K classes (B, N, 6 + K), the class probabilities (softmax) appended."""
        rows = []
        anchors = self.anchors_hat()
        for i, p in enumerate(preds):
            b, na, ny, nx, _ = p.shape
            s = p.sigmoid()
            gx, gy = _cell_grid(ny, nx, s)
            a = anchors[i].to(s.dtype).view(1, na, 1, 1, 2)
            x = (gx + 2.0 * s[..., 1] - 0.5) / nx
            y = (gy + 2.0 * s[..., 2] - 0.5) / ny
            wl = a * (2.0 * s[..., 3:5]) ** 2
            parts = [s[..., 0:1], x.unsqueeze(-1), y.unsqueeze(-1), wl, s[..., 5:6]]
            if self.num_classes:
                parts.append(p[..., 6:].softmax(dim=-1))
            dec = torch.cat(parts, dim=-1)
            rows.append(dec.reshape(b, -1, self.no))
        return torch.cat(rows, dim=1)


class Detect2D(_HeadBase):
    """Standard YOLOv5 Detect head (image-plane boxes, ``nc`` classes), official names/shapes."""

    def __init__(self, ch: Sequence[int], strides: Sequence[float], cfg: HeadConfig) -> None:
        if cfg.kind != "detect2d":
            raise ModelError(f"Detect2D needs kind 'detect2d', got {cfg.kind!r}")
        super().__init__(ch, strides, cfg)
        self.nc = cfg.nc  # number of classes
        px = torch.tensor(cfg.resolved_anchors, dtype=torch.float32)
        grid_units = px / torch.tensor(self.strides).view(-1, 1, 1)
        self.register_buffer("anchors", grid_units)  # (nl, na, 2) in grid units, as official
        self.reset_bias()

    def reset_bias(self) -> None:
        """YOLOv5 priors: objectness log(8 / cells at 640 px), classes log(0.6 / (nc − 0.99))."""
        for conv, s in zip(self.m, self.strides, strict=True):
            assert conv.bias is not None
            with torch.no_grad():
                b = conv.bias.view(self.na, self.no)
                b.zero_()
                b[:, 4] += self._objectness_prior(s)
                b[:, 5:] += math.log(0.6 / (self.nc - 0.99))

    def decode(self, preds: list[torch.Tensor]) -> torch.Tensor:
        """Raw outputs -> (B, N, 5 + nc): ``[cx, cy, w, h]`` input pixels, objectness, classes."""
        rows = []
        for i, p in enumerate(preds):
            b, na, ny, nx, no = p.shape
            s = p.sigmoid()
            gx, gy = _cell_grid(ny, nx, s)
            grid = torch.stack((gx, gy), dim=-1)  # (1, 1, ny, nx, 2)
            stride = self.strides[i]
            xy = (2.0 * s[..., 0:2] - 0.5 + grid) * stride
            wh = (2.0 * s[..., 2:4]) ** 2 * (self.anchors[i] * stride).view(1, na, 1, 1, 2)
            rows.append(torch.cat((xy, wh, s[..., 4:]), dim=-1).reshape(b, -1, no))
        return torch.cat(rows, dim=1)


def build_head(ch: Sequence[int], strides: Sequence[float], cfg: HeadConfig) -> _HeadBase:
    """The head module for ``cfg.kind``."""
    if cfg.kind == "ground_plane":
        return GroundPlaneHead(ch, strides, cfg)
    return Detect2D(ch, strides, cfg)
