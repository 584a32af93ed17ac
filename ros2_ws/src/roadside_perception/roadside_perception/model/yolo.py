"""YOLOv5 (v6.0+) assembled from its architecture dict, with a replaceable layer-24 head.

The architecture dict is the one stored as ``model.yaml`` in official checkpoints (and in
``yolov5{n,s,m,l,x}.yaml``): ``backbone`` and ``head`` are lists of ``[from, number, module,
args]`` rows, scaled by ``depth_multiple`` (repeats: ``max(round(n * gd), 1)`` for n > 1) and
``width_multiple`` (channels: ``ceil(c * gw / 8) * 8``). :data:`YOLOV5_V6_ARCH` is the standard v6
layout; :func:`yolov5_arch` returns it with the n/s/m/l/x multiples.

``YoloModel.model`` is an ``nn.Sequential`` whose children 0–23 carry exactly the official module
and parameter names (``model.0.conv.weight`` … ``model.23.cv3.bn.running_var``); child 24 is the
head chosen by :class:`~rp.model.heads.HeadConfig` (``model.24.m.{0,1,2}``). The last row of the
dict's ``head`` list (``Detect``) only supplies the head's input layers (``from``, normally
``[17, 20, 23]``); its classes and anchors come from the ``HeadConfig``.

``forward(x)`` takes a float tensor (B, 3, H, W), H and W multiples of 32, and returns the head's
raw outputs: a list of 3 tensors (B, na, ny, nx, no) with ny = H/8, H/16, H/32.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import torch
from torch import nn

from roadside_perception.errors import ModelError
from roadside_perception.model.blocks import C3, SPPF, Concat, Conv
from roadside_perception.model.heads import HeadConfig, _HeadBase, build_head

# depth_multiple, width_multiple of the official model sizes
MULTIPLES: dict[str, tuple[float, float]] = {
    "n": (0.33, 0.25),
    "s": (0.33, 0.50),
    "m": (0.67, 0.75),
    "l": (1.0, 1.0),
    "x": (1.33, 1.25),
}

# The standard YOLOv5 v6.0 architecture (yolov5l.yaml layout, multiples 1.0).
YOLOV5_V6_ARCH: dict[str, Any] = {
    "nc": 80,
    "depth_multiple": 1.0,
    "width_multiple": 1.0,
    "anchors": [
        [10, 13, 16, 30, 33, 23],  # P3/8
        [30, 61, 62, 45, 59, 119],  # P4/16
        [116, 90, 156, 198, 373, 326],  # P5/32
    ],
    "backbone": [
        [-1, 1, "Conv", [64, 6, 2, 2]],  # 0 P1/2
        [-1, 1, "Conv", [128, 3, 2]],  # 1 P2/4
        [-1, 3, "C3", [128]],  # 2
        [-1, 1, "Conv", [256, 3, 2]],  # 3 P3/8
        [-1, 6, "C3", [256]],  # 4
        [-1, 1, "Conv", [512, 3, 2]],  # 5 P4/16
        [-1, 9, "C3", [512]],  # 6
        [-1, 1, "Conv", [1024, 3, 2]],  # 7 P5/32
        [-1, 3, "C3", [1024]],  # 8
        [-1, 1, "SPPF", [1024, 5]],  # 9
    ],
    "head": [
        [-1, 1, "Conv", [512, 1, 1]],  # 10
        [-1, 1, "nn.Upsample", [None, 2, "nearest"]],  # 11
        [[-1, 6], 1, "Concat", [1]],  # 12 cat backbone P4
        [-1, 3, "C3", [512, False]],  # 13
        [-1, 1, "Conv", [256, 1, 1]],  # 14
        [-1, 1, "nn.Upsample", [None, 2, "nearest"]],  # 15
        [[-1, 4], 1, "Concat", [1]],  # 16 cat backbone P3
        [-1, 3, "C3", [256, False]],  # 17 P3/8 out
        [-1, 1, "Conv", [256, 3, 2]],  # 18
        [[-1, 14], 1, "Concat", [1]],  # 19 cat head P4
        [-1, 3, "C3", [512, False]],  # 20 P4/16 out
        [-1, 1, "Conv", [512, 3, 2]],  # 21
        [[-1, 10], 1, "Concat", [1]],  # 22 cat head P5
        [-1, 3, "C3", [1024, False]],  # 23 P5/32 out
        [[17, 20, 23], 1, "Detect", ["nc", "anchors"]],  # 24 head
    ],
}

_CHANNEL_MODULES = {"Conv": Conv, "C3": C3, "SPPF": SPPF}


def yolov5_arch(size: str = "s") -> dict[str, Any]:
    """The v6 architecture dict with the multiples of ``yolov5{size}`` (n, s, m, l, x)."""
    if size not in MULTIPLES:
        raise ModelError(f"yolov5_arch: size {size!r} is not one of {sorted(MULTIPLES)}")
    arch = copy.deepcopy(YOLOV5_V6_ARCH)
    arch["depth_multiple"], arch["width_multiple"] = MULTIPLES[size]
    return arch


def make_divisible(x: float, divisor: int = 8) -> int:
    """Smallest multiple of ``divisor`` >= x."""
    return int(math.ceil(x / divisor) * divisor)


def _arg(a: Any) -> Any:
    return None if a == "None" else a


def _sources(i: int, row: Any) -> list[int]:
    """Absolute input layer indices of row ``i`` (−1: the network input)."""
    try:
        f, _, _, _ = row
        srcs = [int(f)] if isinstance(f, int) else [int(s) for s in f]
    except (TypeError, ValueError) as err:
        raise ModelError(f"architecture layer {i}: row {row!r} is not "
                         "[from, number, module, args]") from err
    absf = [i + s if s < 0 else s for s in srcs]
    if any(s >= i or s < -1 for s in absf):
        raise ModelError(f"architecture layer {i}: 'from' {row[0]!r} refers to a later layer")
    return absf


def _build_layer(
    i: int, row: Any, c_in: list[int], gd: float, gw: float
) -> tuple[nn.Module, int, float]:
    """One layer from a ``[from, number, module, args]`` row -> (module, c_out, downsample)."""
    _, n, name, args = row
    args = [_arg(a) for a in args]
    n_ = max(round(n * gd), 1) if n > 1 else n  # scaled repeats
    if name in _CHANNEL_MODULES:
        c2 = make_divisible(args[0] * gw, 8)
        margs = [c_in[0], c2, *args[1:]]
        if name == "C3":
            margs.insert(2, n_)
            n_ = 1
        cls = _CHANNEL_MODULES[name]
        mods = [cls(*margs) for _ in range(n_)]
        down = float(margs[3]) if name == "Conv" and len(margs) > 3 else 1.0
        module = mods[0] if n_ == 1 else nn.Sequential(*mods)
        return module, c2, down
    if name == "Concat":
        return Concat(*args), sum(c_in), 1.0
    if name in ("nn.Upsample", "Upsample"):
        size, scale, mode = (args + [None, 2, "nearest"][len(args) :])[:3]
        return nn.Upsample(size=size, scale_factor=scale, mode=mode), c_in[0], 1.0 / float(scale)
    raise ModelError(
        f"architecture layer {i}: module {name!r} is not supported "
        f"(expected Conv, C3, SPPF, Concat, nn.Upsample, Detect; YOLOv5 v6.0+ layout)"
    )


class YoloModel(nn.Module):
    """YOLOv5 v6 backbone + PAN neck from ``arch`` with the head given by ``head``."""

    def __init__(self, arch: dict[str, Any], head: HeadConfig, ch: int = 3) -> None:
        super().__init__()
        self.arch = copy.deepcopy(arch)
        self.head_cfg = head
        try:
            gd = float(arch["depth_multiple"])
            gw = float(arch["width_multiple"])
            rows = list(arch["backbone"]) + list(arch["head"])
        except (KeyError, TypeError, ValueError) as err:
            raise ModelError(f"architecture dict: missing or bad key ({err}); got keys "
                             f"{sorted(arch) if isinstance(arch, dict) else arch!r}") from err
        if not rows or rows[-1][2] != "Detect":
            raise ModelError(f"architecture dict: last head row must be Detect, got {rows[-1:]!r}")
        channels: list[int] = []
        strides: list[float] = []
        layers: list[nn.Module] = []
        self.sources: list[int | list[int]] = []  # "from" of each layer, absolute indices
        for i, row in enumerate(rows[:-1]):
            absf = _sources(i, row)
            c_in = [ch if s < 0 else channels[s] for s in absf]
            module, c2, down = _build_layer(i, row, c_in, gd, gw)
            strides.append((strides[absf[0]] if absf[0] >= 0 else 1.0) * down)
            channels.append(c2)
            layers.append(module)
            self.sources.append(absf if isinstance(row[0], list) else absf[0])
        head_from = _sources(len(rows) - 1, rows[-1])
        layers.append(build_head([channels[s] for s in head_from],
                                 [strides[s] for s in head_from], head))
        self.sources.append(head_from)
        self.model = nn.Sequential(*layers)
        self.stride = torch.tensor([strides[s] for s in head_from])
        self._keep = {s for f in self.sources for s in ([f] if isinstance(f, int) else f)}

    @property
    def head(self) -> _HeadBase:
        head = self.model[-1]
        assert isinstance(head, _HeadBase)
        return head

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[2] % 32 or x.shape[3] % 32:
            raise ModelError(f"YoloModel input: shape {tuple(x.shape)!r}, expected (B, 3, H, W) "
                             "with H, W multiples of 32")
        saved: dict[int, torch.Tensor] = {}
        last = len(self.model) - 1
        for i, layer in enumerate(self.model):
            src = self.sources[i]
            if i == last:
                assert isinstance(src, list)
                return layer([saved[s] for s in src])  # type: ignore[no-any-return]
            if isinstance(src, list):
                x = layer([x if s == i - 1 else saved[s] for s in src])
            else:
                x = layer(x if src == i - 1 else saved[src])
            if i in self._keep:
                saved[i] = x
        raise ModelError("YoloModel has no head")  # unreachable: the head is always built

    def decode(self, preds: list[torch.Tensor]) -> torch.Tensor:
        """The head's decoded predictions, see :meth:`GroundPlaneHead.decode` / Detect2D."""
        return self.head.decode(preds)  # type: ignore[operator, no-any-return]


def build_model(size: str = "s", head: HeadConfig | None = None) -> YoloModel:
    """``YoloModel(yolov5_arch(size), head or HeadConfig())``."""
    return YoloModel(yolov5_arch(size), head or HeadConfig())
