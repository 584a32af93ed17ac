"""Checkpoints: safe loading of official YOLOv5 files and of our own, saving ours.

Three inputs are accepted by :func:`load_checkpoint`:

* **ours** (``"format": "roadside-perception-checkpoint"``): loaded with
  ``torch.load(weights_only=True)``; dict keys ``format, version, arch, head, imgsz, grid,
  size_norm_m, train_config, state_dict, epoch, metrics`` (DESIGN.md "Model").
* **official YOLOv5** (``yolov5{n,s,m,l,x}.pt``, v6.0+): a torch zip archive whose pickle holds
  ``{"model": models.yolo.Model, "ema": ..., "epoch", ...}``. It is read by the allow-listing
  :class:`~rp.model.unpickle.SafeUnpickler` (no YOLOv5 code, nothing executed); the weights
  (``ema`` if present, else ``model``), converted to float32, and ``model.yaml`` (the arch dict)
  are kept; the head is ``HeadConfig(kind="detect2d", nc, anchors)`` from the yaml.
* **plain state dicts** (``{name: tensor}``, optionally under ``"state_dict"`` or ``"model"``):
  weights only (``arch`` / ``head`` None); use :func:`load_into` with a model you build.

Weights are copied into a :class:`~rp.model.yolo.YoloModel` by name *and* shape
(:func:`load_into`); any missing key or shape mismatch raises WeightsError naming the file and the
first few offending keys (e.g. a checkpoint for another head or width). Anything that is not a
readable zip checkpoint — a bare pickle, a truncated file, a pickle referring to globals outside
the allow-list — raises WeightsError too.
"""

from __future__ import annotations

import dataclasses
import math
import pickle
import zipfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from roadside_perception.atomic import atomic_open
from roadside_perception.errors import ModelError, WeightsError
from roadside_perception.model.heads import HeadConfig
from roadside_perception.model.unpickle import module_state_dict, pickle_globals, read_zip_pickle
from roadside_perception.model.yolo import YoloModel

FORMAT = "roadside-perception-checkpoint"
VERSION = 1
BACKBONE_NECK_LAYERS = tuple(range(24))  # layers 0–23: official names, transferable


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint. ``state_dict``: float32 CPU tensors with model names."""

    path: Path
    kind: str  # "roadside" | "official" | "state_dict"
    state_dict: dict[str, torch.Tensor]
    arch: dict[str, Any] | None = None
    head: HeadConfig | None = None
    imgsz: int | None = None
    grid: dict[str, float] | None = None
    size_norm_m: float | None = None
    train_config: dict[str, Any] = field(default_factory=dict)
    epoch: int | None = None
    metrics: dict[str, Any] = field(default_factory=dict)

    def build_model(self) -> YoloModel:
        """A :class:`YoloModel` with this checkpoint's arch, head and weights (eval mode)."""
        if self.arch is None or self.head is None:
            raise WeightsError(f"{self.path}: plain state dict without arch/head; build the "
                               "model yourself and use load_into()")
        try:
            model = YoloModel(self.arch, self.head)
        except ModelError as err:
            raise WeightsError(f"{self.path}: cannot build its architecture: {err}") from err
        load_into(model, self.state_dict, source=str(self.path))
        return model.eval()


def _layer_of(key: str) -> int | None:
    parts = key.split(".")
    return int(parts[1]) if len(parts) > 2 and parts[0] == "model" and parts[1].isdigit() else None


def load_into(
    model: nn.Module,
    state_dict: Mapping[str, torch.Tensor],
    *,
    source: str,
    layers: Iterable[int] | None = None,
) -> list[str]:
    """Copy ``state_dict`` into ``model`` by name and shape; returns the copied keys.

    ``layers``: only keys ``model.<i>.*`` with ``i`` in ``layers`` (e.g.
    :data:`BACKBONE_NECK_LAYERS` to transfer a pretrained backbone + neck under a new head). Every
    selected model key must be present with the same shape, and (without ``layers``) the
    checkpoint must not hold extra keys; otherwise WeightsError lists the first offenders.
    """
    wanted = None if layers is None else set(layers)
    target = {k: v for k, v in model.state_dict().items()
              if wanted is None or _layer_of(k) in wanted}
    missing = [k for k in target if k not in state_dict]
    shape = [f"{k}: file {tuple(state_dict[k].shape)} vs model {tuple(v.shape)}"
             for k, v in target.items() if k in state_dict and state_dict[k].shape != v.shape]
    extra = [k for k in state_dict if k not in target
             and (wanted is None or _layer_of(k) in wanted)]
    problems = [f"shape {s}" for s in shape] + [f"missing {k}" for k in missing]
    problems += [f"unexpected {k}" for k in extra]
    if problems:
        head = getattr(model, "head_cfg", None)
        what = f" (model head {head.kind!r})" if isinstance(head, HeadConfig) else ""
        raise WeightsError(
            f"{source}: checkpoint does not fit the model{what}: {len(shape)} shape mismatches, "
            f"{len(missing)} missing, {len(extra)} unexpected keys; first: {problems[:4]!r} "
            "(a checkpoint for another head, width or depth?)"
        )
    with torch.no_grad():
        for k, v in target.items():
            v.copy_(state_dict[k].to(v.dtype))
    return list(target)


def transfer_ground_plane_head(model: YoloModel, state_dict: Mapping[str, torch.Tensor],
                               source_head: HeadConfig, *, source: str,
                               anchor_t: float = 4.0) -> list[tuple[int, int, int | None]]:
    """Initialise ``model``'s ground-plane head from another ground-plane head's weights.

    For fine-tuning a vehicle-only checkpoint into a road-user class head (or between anchor
    sets): per output layer, each target anchor takes the ``[p, x̂, ŷ, ŵ, l̂, ψ̂]`` rows of the
    source anchor of the same layer nearest in log size. A target anchor that no source anchor
    of its layer passes within the assignment's ratio test (``anchor_t``, e.g. the 0.7 m person
    anchor against 1.8 x 4.2 m cars) keeps the box rows but gets the objectness prior (weights
    0, bias as :meth:`GroundPlaneHead.reset_bias`): it must not fire on the vehicles it was
    copied from. Class logits start at 0 (uniform). Both heads must have the same number of
    layers, channels and ``size_norm_m``. Returns ``(layer, target anchor, source anchor or
    None)`` per anchor; raises WeightsError naming ``source`` when the heads do not fit.
    """
    head = model.head
    cfg = model.head_cfg
    if cfg.kind != "ground_plane" or source_head.kind != "ground_plane":
        raise WeightsError(f"{source}: head transfer needs two ground-plane heads, got "
                           f"{source_head.kind!r} -> {cfg.kind!r}")
    if source_head.size_norm_m != cfg.size_norm_m:
        raise WeightsError(f"{source}: size_norm_m {source_head.size_norm_m} vs the model's "
                           f"{cfg.size_norm_m}; the box rows would mean other sizes")
    src_anchors = source_head.resolved_anchors
    dst_anchors = cfg.resolved_anchors
    if len(src_anchors) != len(dst_anchors):
        raise WeightsError(f"{source}: {len(src_anchors)} head layers vs the model's "
                           f"{len(dst_anchors)}")
    no_s, no_t, k = source_head.no, cfg.no, 6
    mapping: list[tuple[int, int, int | None]] = []
    with torch.no_grad():
        for i, conv in enumerate(head.m):
            w = state_dict.get(f"model.24.m.{i}.weight")
            b = state_dict.get(f"model.24.m.{i}.bias")
            if w is None or b is None or w.shape[0] != len(src_anchors[i]) * no_s \
                    or w.shape[1:] != conv.weight.shape[1:]:
                got = None if w is None else tuple(w.shape)
                raise WeightsError(f"{source}: head layer {i} weight {got} does not fit "
                                   f"{len(src_anchors[i])} anchors x {no_s} outputs into "
                                   f"{tuple(conv.weight.shape)}")
            wv = w.view(len(src_anchors[i]), no_s, *w.shape[1:])
            bv = b.view(len(src_anchors[i]), no_s)
            tw = conv.weight.view(len(dst_anchors[i]), no_t, *conv.weight.shape[1:])
            tb = conv.bias.view(len(dst_anchors[i]), no_t)
            tw.zero_()
            tb.zero_()
            for a, (aw, al) in enumerate(dst_anchors[i]):
                dist = [abs(math.log(aw / sw)) + abs(math.log(al / sl))
                        for sw, sl in src_anchors[i]]
                j = int(min(range(len(dist)), key=dist.__getitem__))
                sw, sl = src_anchors[i][j]
                ratio = max(aw / sw, sw / aw, al / sl, sl / al)
                tw[a, :k] = wv[j, :k].to(tw.dtype)
                tb[a, :k] = bv[j, :k].to(tb.dtype)
                if ratio > anchor_t:
                    tw[a, 0] = 0.0
                    tb[a, 0] = head._objectness_prior(head.strides[i])
                    mapping.append((i, a, None))
                else:
                    mapping.append((i, a, j))
    return mapping


def load_pretrained(model: YoloModel, path: str | Path,
                    layers: Iterable[int] = BACKBONE_NECK_LAYERS) -> list[str]:
    """Transfer layers 0–23 (default) of any checkpoint into ``model``; the head stays as is."""
    ckpt = load_checkpoint(path)
    return load_into(model, ckpt.state_dict, source=str(ckpt.path), layers=layers)


def _to_float32(sd: Mapping[str, Any], source: str) -> dict[str, torch.Tensor]:
    out: dict[str, torch.Tensor] = {}
    for k, v in sd.items():
        if not isinstance(k, str) or not isinstance(v, torch.Tensor):
            raise WeightsError(f"{source}: state dict entry {k!r} is {type(v).__name__}, "
                               "expected str -> tensor")
        out[k] = v.detach().to("cpu", torch.float32 if v.is_floating_point() else v.dtype).clone()
    return out


def _official(obj: dict[str, Any], path: Path) -> Checkpoint:
    stub = obj.get("ema") or obj.get("model")
    arch = getattr(stub, "yaml", None)
    if not isinstance(arch, dict) or "backbone" not in arch or "head" not in arch:
        raise WeightsError(f"{path}: official checkpoint without a model.yaml architecture dict")
    raw = module_state_dict(stub, str(path))
    # early v6 files register Detect.anchor_grid (anchors x stride, derived) as a buffer
    sd = _to_float32({k: v for k, v in raw.items() if not k.endswith(".anchor_grid")}, str(path))
    nc = int(arch.get("nc", 80))
    anchors = arch.get("anchors")
    if not isinstance(anchors, list) and "model.24.anchors" in sd:
        stride = torch.tensor([8.0, 16.0, 32.0]).view(-1, 1, 1)
        anchors = (sd["model.24.anchors"] * stride).tolist()
    try:
        head = HeadConfig(kind="detect2d", nc=nc, anchors=anchors)
    except ModelError as err:
        raise WeightsError(f"{path}: unusable Detect head in model.yaml: {err}") from err
    epoch = obj.get("epoch")
    return Checkpoint(path=path, kind="official", state_dict=sd, arch=dict(arch), head=head,
                      epoch=int(epoch) if isinstance(epoch, int) else None)


def _ours(obj: dict[str, Any], path: Path) -> Checkpoint:
    if obj.get("version") != VERSION:
        raise WeightsError(f"{path}: checkpoint version {obj.get('version')!r}, "
                           f"expected {VERSION}")
    try:
        head = HeadConfig.from_dict(obj["head"])
        return Checkpoint(
            path=path, kind="roadside", state_dict=_to_float32(obj["state_dict"], str(path)),
            arch=dict(obj["arch"]), head=head, imgsz=int(obj["imgsz"]),
            grid=dict(obj["grid"]) if obj.get("grid") is not None else None,
            size_norm_m=float(obj.get("size_norm_m", head.size_norm_m)),
            train_config=dict(obj.get("train_config") or {}),
            epoch=int(obj.get("epoch") or 0), metrics=dict(obj.get("metrics") or {}),
        )
    except KeyError as err:
        raise WeightsError(f"{path}: checkpoint lacks key {err.args[0]!r}") from err
    except (ModelError, TypeError, ValueError) as err:
        raise WeightsError(f"{path}: malformed checkpoint field: {err}") from err


def _read_pickle_bytes(path: Path) -> bytes:
    try:
        with zipfile.ZipFile(path) as z:
            names = [n for n in z.namelist() if n.endswith("data.pkl")]
            if len(names) != 1:
                raise WeightsError(f"{path}: expected one data.pkl in the archive, "
                                   f"found {names!r}")
            return z.read(names[0])
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
        raise WeightsError(f"{path}: not a readable torch zip checkpoint ({err})") from err


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Load ours / an official YOLOv5 file / a plain state dict (module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: checkpoint file not found")
    if not zipfile.is_zipfile(path):
        raise WeightsError(f"{path}: not a torch zip checkpoint (bare pickles and legacy torch "
                           "files are refused: they can run code)")
    try:
        official = any(m == "models" or m.startswith("models.")
                       for m, _ in pickle_globals(_read_pickle_bytes(path)))
    except (ValueError, pickle.UnpicklingError, EOFError) as err:
        raise WeightsError(f"{path}: corrupt pickle in checkpoint ({err})") from err
    if official:
        obj = read_zip_pickle(path)
    else:
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True)
        except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as err:
            raise WeightsError(f"{path}: refused by torch.load(weights_only=True): "
                               f"{str(err).splitlines()[0] if str(err) else type(err).__name__}"
                               ) from err
    if not isinstance(obj, dict):
        raise WeightsError(f"{path}: checkpoint holds {type(obj).__name__!r}, expected a dict")
    if official:
        return _official(obj, path)
    if obj.get("format") == FORMAT:
        return _ours(obj, path)
    inner = obj.get("state_dict", obj.get("model", obj))
    tensors_only = isinstance(inner, dict) and all(
        isinstance(v, torch.Tensor) for v in inner.values()
    )
    if inner and tensors_only:
        return Checkpoint(path=path, kind="state_dict", state_dict=_to_float32(inner, str(path)))
    raise WeightsError(f"{path}: unknown checkpoint layout, keys {sorted(map(str, obj))[:8]!r}")


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    return value


def save_checkpoint(
    path: str | Path,
    model: YoloModel,
    *,
    imgsz: int,
    grid: Any,
    train_config: Mapping[str, Any] | None = None,
    epoch: int = 0,
    metrics: Mapping[str, Any] | None = None,
) -> Path:
    """Write our checkpoint format (state dict + config, no pickled code) atomically.

    ``grid``: a ``GridBounds`` or its dict; ``train_config``/``metrics``: plain values only
    (str, int, float, bool, None, lists, dicts) so that ``weights_only`` loading accepts them.
    """
    path = Path(path)
    sd = {k: v.detach().to("cpu").clone() for k, v in model.state_dict().items()}
    sd = {k: (v.float() if v.is_floating_point() else v) for k, v in sd.items()}
    obj = {
        "format": FORMAT, "version": VERSION, "arch": model.arch,
        "head": model.head_cfg.to_dict(), "imgsz": int(imgsz), "grid": _plain(grid),
        "size_norm_m": float(model.head_cfg.size_norm_m),
        "train_config": dict(_plain(train_config) or {}), "state_dict": sd,
        "epoch": int(epoch), "metrics": dict(metrics or {}),
    }
    with atomic_open(path, "wb") as f:
        torch.save(obj, f)
    return path
