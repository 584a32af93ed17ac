"""Training of the ground-plane YOLOv5 (paper Sec. III "Training results"), YOLOv5-style loop.

Recipe (paper Table I, the rest as in YOLOv5's trainer, re-implemented here)
- SGD, lr0 0.01, momentum 0.937 (Nesterov), weight decay 5e-4, batch 32, 30 epochs, 640 px.
- Three parameter groups: conv/linear weights (with weight decay), BatchNorm weights and biases
  (without). Weight decay is scaled by ``batch * accumulate / nominal_batch`` and gradients are
  accumulated to ``nominal_batch`` = 64 images per optimizer step (YOLOv5's ``nbs``); the last
  partial accumulation of an epoch is stepped too, so an epoch is self-contained (exact resume).
- Warm-up over ``max(warmup_epochs * batches, warmup_min_iters)`` iterations: biases' lr falls
  from ``warmup_bias_lr`` (0.1), the other groups' rises from 0, momentum rises from 0.8, all
  linearly to the epoch's scheduled values. Schedule: ``lr = lr0 * ((1 - e / E)(1 - lrf) + lrf)``.
- Gradient-norm clipping at 10, EMA of the weights (decay ``0.9999 (1 - exp(-updates / 2000))``),
  validation losses with the EMA weights, ``best.pt`` = lowest validation total loss.
- The loss is the model session's :class:`GroundPlaneLoss` (``L = L_obj + L_box``,
  ``L_box = a L_pos + b L_size + g L_yaw``).

Freezing ("freeze the weights and biases from layer 1 up to a certain layer"): the paper numbers
the layers from 1 (backbone 1-10, neck 11-24, head 25), our ``model.model`` list is 0-based, so
paper layer k is ``model.model[k - 1]`` and ``freeze = K`` freezes ``model.model[0:K]`` (the same
as YOLOv5's ``--freeze K``). Table II confirms the mapping: rows 1-11/1-12/1-13 are identical
because paper layers 12 and 13 are ``model.model[11]`` Upsample and ``[12]`` Concat, which have no
parameters (likewise 1-15..17, 1-19..20, 1-22..23). Frozen parameters get ``requires_grad =
False`` and are left out of the optimizer. Their BatchNorm layers stay in training mode by
default, as in YOLOv5 and therefore in the paper: the running mean/variance keep adapting to the
roadside images while the affine weights stay fixed. ``freeze_bn_stats = True`` instead keeps
frozen layers in eval mode (truly fixed functions, the usual fine-tuning practice); it is an
option, not the default, because the paper's Table II was produced the YOLOv5 way.

Distributed: under ``torchrun`` (env ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``) the model is wrapped
in DistributedDataParallel (NCCL on CUDA, gloo on CPU), each rank loads ``batch / world_size``
images of a seeded sharded permutation, and only rank 0 validates and writes files.

Outputs in ``out``: ``results.csv`` (one row per epoch, train_*/val_* losses), ``results.png``,
``last.pt`` (with ``train_state`` for ``resume``) and ``best.pt``; the checkpoint layout is
described in :func:`checkpoint_dict`.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import logging
import math
import os
import random
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from roadside_perception.errors import ConfigError, WeightsError
from roadside_perception.model.data import (
    AugmentConfig,
    EpochSampler,
    GroundPlaneDataset,
    load_manifest,
    make_loader,
)

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "roadside-perception-checkpoint"
CHECKPOINT_VERSION = 1
LOSS_KEYS = ("box", "obj", "pos", "size", "yaw", "total")
ARCH_SIZES = ("n", "s", "m", "l", "x")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (stored in every checkpoint as ``train_config``).

    ``weights``: ``scratch``, a path, or a bare file name searched in :func:`weights_search_path`.
    ``arch``: YOLOv5 width/depth (n/s/m/l/x) used when ``weights == "scratch"``; otherwise the
    architecture comes from the checkpoint. ``freeze``: paper "freeze 1-K" (0 = none).
    ``patience``: stop after this many validations without improvement (0 = never).
    ``max_train_images`` / ``max_val_images``: seeded subsets for quick runs (None = all).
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


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` returns (on every rank; files are written by rank 0 only)."""

    out_dir: Path
    last_path: Path
    best_path: Path
    history: tuple[dict[str, float | None], ...]
    best_epoch: int
    best_fitness: float
    stopped_early: bool
    model: nn.Module = field(repr=False)


# ---------------------------------------------------------------------------------------------
# weights lookup, model, freezing, optimizer, EMA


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


# ---------------------------------------------------------------------------------------------
# distributed, device, seeding


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _dist_from_env() -> DistInfo:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    return DistInfo(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))


def select_device(spec: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> CUDA when available, else CPU; ``cuda`` under DDP -> ``cuda:LOCAL_RANK``."""
    if spec == "auto":
        spec = "cuda" if torch.cuda.is_available() else "cpu"
    if spec.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"device {spec!r} requested but torch sees no CUDA device")
        return torch.device(spec if ":" in spec else f"cuda:{local_rank}")
    return torch.device("cpu")


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


@contextmanager
def _deterministic(enabled: bool, device: torch.device) -> Iterator[None]:
    """Deterministic kernels for the run (warn-only: a kernel without a deterministic variant
    warns instead of failing), restored afterwards."""
    before = torch.are_deterministic_algorithms_enabled()
    cudnn = (torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark)
    if enabled:
        if device.type == "cuda":
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
            torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = True, False
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before, warn_only=True)
        torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = cudnn



# ---------------------------------------------------------------------------------------------
# model, loss and checkpoints (the model session's API: yolo, heads, loss, weights)


def build_model(cfg: TrainConfig, size_norm_m: float) -> tuple[nn.Module, str]:
    """The ground-plane model for ``cfg``; returns (model, description of the initialisation).

    Official YOLOv5 weights: architecture from the checkpoint's yaml, layers 0-23 copied by name
    and shape through the safe loader, head (layer 24) left random (the paper's transfer
    learning). One of our own ground-plane checkpoints with the same ``size_norm_m``: everything,
    head included, is loaded (fine-tuning); otherwise again only layers 0-23.
    """
    from roadside_perception.model.heads import HeadConfig
    from roadside_perception.model.weights import BACKBONE_NECK_LAYERS, load_checkpoint, load_into
    from roadside_perception.model.yolo import YoloModel, yolov5_arch

    head = HeadConfig(kind="ground_plane", size_norm_m=size_norm_m)
    path = resolve_weights(cfg.weights)
    if path is None:
        return YoloModel(yolov5_arch(cfg.arch), head), f"scratch (yolov5{cfg.arch} layout)"
    ckpt = load_checkpoint(path)
    if ckpt.arch is None:
        raise WeightsError(f"{path}: a plain state dict without architecture; expected an "
                           "official YOLOv5 checkpoint or one of ours")
    whole = (ckpt.kind == "roadside" and ckpt.head is not None
             and ckpt.head.kind == "ground_plane" and ckpt.head.size_norm_m == size_norm_m)
    model = YoloModel(ckpt.arch, ckpt.head if whole else head)  # type: ignore[arg-type]
    layers = None if whole else BACKBONE_NECK_LAYERS
    keys = load_into(model, ckpt.state_dict, source=str(path), layers=layers)
    what = "all layers" if whole else "layers 0-23, head 24 random"
    return model, f"{path} ({ckpt.kind}: {len(keys)} tensors, {what})"


def build_loss(model: nn.Module, cfg: TrainConfig) -> Callable[..., Any]:
    from roadside_perception.model.loss import GroundPlaneLoss

    return GroundPlaneLoss(model, loss_config(cfg))


def loss_config(cfg: TrainConfig) -> Any:
    """The model session's LossConfig for ``cfg``: ``loss_weights`` = (alpha, beta, gamma),
    ``yaw_encoding`` selects the yaw loss (``paper`` MSE on psi_hat, or ``wrapped``)."""
    from roadside_perception.model.loss import LossConfig

    a, b, g = cfg.loss_weights
    return LossConfig(alpha=a, beta=b, gamma=g, yaw_loss=cfg.yaw_encoding,
                      reduction=cfg.loss_reduction)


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
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(ckpt, tmp)
    tmp.replace(path)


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


# ---------------------------------------------------------------------------------------------
# the training loop


@dataclass
class _Run:
    """Mutable state of one training run (internal)."""

    cfg: TrainConfig
    dist: DistInfo
    device: torch.device
    model: nn.Module  # unwrapped
    net: nn.Module  # what is called: model or DDP(model)
    ema: ModelEMA | None
    opt: torch.optim.SGD
    scaler: torch.amp.GradScaler
    loss_fn: Callable[..., Any]
    train_ds: GroundPlaneDataset
    val_ds: GroundPlaneDataset
    sampler: EpochSampler
    loader: torch.utils.data.DataLoader  # type: ignore[type-arg]
    val_loader: torch.utils.data.DataLoader | None  # type: ignore[type-arg]
    grid: dict[str, float]
    frozen: list[int]
    accumulate: int
    history: list[dict[str, float | None]] = field(default_factory=list)
    best_fitness: float = math.inf
    best_epoch: int = 0
    bad_epochs: int = 0
    start_epoch: int = 0

    @property
    def amp(self) -> bool:
        return self.cfg.amp and self.device.type == "cuda"


def _setup(cfg: TrainConfig, dist: DistInfo, device: torch.device, resume: Path | None) -> _Run:
    seed_everything(cfg.seed)
    manifest = load_manifest(cfg.data)
    ckpt = load_training_checkpoint(resume) if resume is not None else None
    if ckpt is not None:
        from roadside_perception.model.heads import HeadConfig
        from roadside_perception.model.yolo import YoloModel

        model: nn.Module = YoloModel(ckpt["arch"], HeadConfig.from_dict(ckpt["head"]))
        model.load_state_dict(ckpt["train_state"]["model"])
        how = f"resumed from {resume} (epoch {ckpt['epoch']})"
    else:
        model, how = build_model(cfg, manifest.size_norm_m)
    model.to(device)
    frozen = apply_freeze(model, cfg.freeze)
    logger.info("model: %s; frozen paper layers 1-%d (model.model[0:%d])", how, cfg.freeze,
                cfg.freeze)
    per_rank = cfg.batch // dist.world_size
    if per_rank * dist.world_size != cfg.batch:
        raise ConfigError(f"batch {cfg.batch!r} is not divisible by WORLD_SIZE {dist.world_size}")
    accumulate = max(round(cfg.nominal_batch / cfg.batch), 1)
    opt = make_optimizer(model, cfg, cfg.weight_decay * cfg.batch * accumulate / cfg.nominal_batch)
    ema = ModelEMA(model, cfg.ema_decay, cfg.ema_tau) if cfg.ema else None
    train_ds = GroundPlaneDataset(manifest, ["train"], cfg.imgsz, cfg.augment, cfg.seed,
                                  cfg.max_train_images)
    val_ds = GroundPlaneDataset(manifest, ["val"], cfg.imgsz, None, cfg.seed, cfg.max_val_images)
    if len(train_ds) == 0:
        raise ConfigError(f"{cfg.data}: the dataset has no 'train' images")
    sampler = EpochSampler(len(train_ds), cfg.seed, True, dist.rank, dist.world_size)
    net = model
    if dist.world_size > 1:
        ids = [device.index] if device.type == "cuda" else None
        net = nn.parallel.DistributedDataParallel(model, device_ids=ids)
    run = _Run(cfg, dist, device, model, net, ema, opt,
               torch.amp.GradScaler("cuda", enabled=cfg.amp and device.type == "cuda"),
               build_loss(model, cfg), train_ds, val_ds, sampler,
               make_loader(train_ds, per_rank, sampler, cfg.workers),
               make_loader(val_ds, per_rank, EpochSampler(len(val_ds), 0, False), cfg.workers)
               if len(val_ds) and dist.is_main else None,
               manifest.grid, frozen, accumulate)
    if ckpt is not None:
        _restore(run, ckpt)
    return run


def _restore(run: _Run, ckpt: dict[str, Any]) -> None:
    ts = ckpt["train_state"]
    run.opt.load_state_dict(ts["optimizer"])
    run.scaler.load_state_dict(ts["scaler"])
    if run.ema is not None:
        if not ckpt.get("ema"):
            raise WeightsError("resume: checkpoint was trained without EMA, config asks for EMA")
        run.ema.ema.load_state_dict(ckpt["state_dict"])
        run.ema.updates = int(ts["ema_updates"])
    run.history = [dict(r) for r in ts["history"]]
    run.best_fitness, run.best_epoch = float(ts["best_fitness"]), int(ts["best_epoch"])
    run.bad_epochs = int(ts["bad_epochs"])
    run.start_epoch = int(ckpt["epoch"])
    torch.set_rng_state(ts["rng"]["torch"])


def _loss_items(items: dict[str, Any], total: torch.Tensor) -> dict[str, float]:
    out = {k: float(items[k]) for k in LOSS_KEYS if k != "total"}
    out["total"] = float(items["total"]) if "total" in items else out["box"] + out["obj"]
    return out


def _train_epoch(run: _Run, epoch: int) -> dict[str, float]:
    cfg, opt = run.cfg, run.opt
    run.sampler.set_epoch(epoch)
    set_train_mode(run.model, run.frozen, cfg.freeze_bn_stats)
    nb = len(run.loader)
    nw = max(round(cfg.warmup_epochs * nb), cfg.warmup_min_iters) if cfg.warmup_epochs else 0
    sums = torch.zeros(len(LOSS_KEYS) + 1, dtype=torch.float64)  # + number of batches
    t0, n_img = time.perf_counter(), 0
    opt.zero_grad(set_to_none=True)
    for i, (imgs, targets, _) in enumerate(run.loader):
        set_lr(opt, cfg, epoch, i + nb * epoch, nw)
        imgs, targets = imgs.to(run.device, non_blocking=True), targets.to(run.device)
        with torch.autocast(run.device.type, enabled=run.amp):
            total, items = run.loss_fn(run.net(imgs), targets)
        run.scaler.scale(total * run.dist.world_size).backward()
        if (i + 1) % run.accumulate == 0 or i == nb - 1:
            _optimizer_step(run)
        vals = _loss_items(items, total)
        sums += torch.tensor([vals[k] for k in LOSS_KEYS] + [1.0], dtype=torch.float64)
        n_img += imgs.shape[0]
        if run.dist.is_main and ((i + 1) % cfg.log_every == 0 or i == nb - 1):
            _progress(run, epoch, i, nb, n_img, time.perf_counter() - t0, vals)
    sums = _all_reduce(run, sums)
    elapsed = time.perf_counter() - t0
    means = {k: float(sums[j] / max(sums[-1], 1.0)) for j, k in enumerate(LOSS_KEYS)}
    means["images_per_s"] = n_img * run.dist.world_size / max(elapsed, 1e-9)
    means["lr"] = float(opt.param_groups[0]["lr"])
    return means


def _optimizer_step(run: _Run) -> None:
    run.scaler.unscale_(run.opt)
    if run.cfg.grad_clip_norm > 0:
        params = [p for g in run.opt.param_groups for p in g["params"]]
        torch.nn.utils.clip_grad_norm_(params, max_norm=run.cfg.grad_clip_norm)
    run.scaler.step(run.opt)
    run.scaler.update()
    run.opt.zero_grad(set_to_none=True)
    if run.ema is not None:
        run.ema.update(run.model)


def _all_reduce(run: _Run, t: torch.Tensor) -> torch.Tensor:
    if run.dist.world_size == 1:
        return t
    buf = t.to(run.device)
    torch.distributed.all_reduce(buf)
    return buf.cpu()


def _progress(run: _Run, epoch: int, i: int, nb: int, n_img: int, dt: float,
              vals: dict[str, float]) -> None:
    rate = n_img * run.dist.world_size / max(dt, 1e-9)
    per_batch = dt / (i + 1)
    eta_s = per_batch * ((nb - i - 1) + nb * (run.cfg.epochs - epoch - 1))
    logger.info(
        "epoch %d/%d batch %d/%d  box %.4f obj %.4f total %.4f  %.1f img/s  ETA %s",
        epoch + 1, run.cfg.epochs, i + 1, nb, vals["box"], vals["obj"], vals["total"], rate,
        time.strftime("%H:%M:%S", time.gmtime(eta_s)) if eta_s < 86400 else f"{eta_s / 3600:.0f}h",
    )


@torch.no_grad()
def evaluate_losses(model: nn.Module, loss_fn: Callable[..., Any],
                    loader: torch.utils.data.DataLoader,  # type: ignore[type-arg]
                    device: torch.device) -> dict[str, float]:
    """Mean per-batch losses of ``model`` (eval mode) over ``loader`` (YOLOv5's val losses)."""
    was_training = model.training
    model.eval()
    sums = dict.fromkeys(LOSS_KEYS, 0.0)
    n = 0
    for imgs, targets, _ in loader:
        total, items = loss_fn(model(imgs.to(device)), targets.to(device))
        for k, v in _loss_items(items, total).items():
            sums[k] += v
        n += 1
    model.train(was_training)
    return {k: v / max(n, 1) for k, v in sums.items()}


def _end_epoch(run: _Run, epoch: int, tr: dict[str, float]) -> bool:
    """Validate (rank 0), record, save last/best; returns True when patience says stop."""
    cfg = run.cfg
    row: dict[str, float | None] = {"epoch": float(epoch + 1), "lr": tr["lr"]}
    row.update({f"train_{k}": tr[k] for k in LOSS_KEYS})
    validate = (epoch + 1) % cfg.val_every == 0 or epoch + 1 == cfg.epochs
    val = None
    if validate and run.val_loader is not None:
        model = run.ema.ema if run.ema is not None else run.model
        val = evaluate_losses(model, run.loss_fn, run.val_loader, run.device)
    row.update({f"val_{k}": (val[k] if val else None) for k in LOSS_KEYS})
    row["images_per_s"] = tr["images_per_s"]
    run.history.append(row)
    improved = False
    if validate:
        fitness = val["total"] if val else tr["total"]
        improved = fitness < run.best_fitness
        if improved:
            run.best_fitness, run.best_epoch, run.bad_epochs = fitness, epoch + 1, 0
        else:
            run.bad_epochs += 1
    _save(run, epoch + 1, row, improved)
    logger.info("epoch %d/%d  train box %.4f obj %.4f | val box %s obj %s%s", epoch + 1,
                cfg.epochs, tr["box"], tr["obj"], _fmt(row["val_box"]), _fmt(row["val_obj"]),
                "  (best)" if improved else "")
    return cfg.patience > 0 and run.bad_epochs >= cfg.patience


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4f}"


def _save(run: _Run, epoch: int, row: dict[str, float | None], improved: bool) -> None:
    out = run.cfg.out
    state = {
        "model": _float_state(run.model), "optimizer": run.opt.state_dict(),
        "scaler": run.scaler.state_dict(), "ema_updates": run.ema.updates if run.ema else 0,
        "best_fitness": run.best_fitness, "best_epoch": run.best_epoch,
        "bad_epochs": run.bad_epochs, "history": [dict(r) for r in run.history],
        "rng": {"torch": torch.get_rng_state()},
    }
    ckpt = checkpoint_dict(run.model, run.ema, run.cfg, run.grid, epoch, row, state)
    save_checkpoint_file(ckpt, out / "last.pt")
    if improved or not (out / "best.pt").exists():
        del ckpt["train_state"]
        save_checkpoint_file(ckpt, out / "best.pt")
    write_results_csv(run.history, out / "results.csv")


RESULT_COLUMNS = ("epoch", "lr", *(f"train_{k}" for k in LOSS_KEYS),
                  *(f"val_{k}" for k in LOSS_KEYS), "images_per_s")


def write_results_csv(history: list[dict[str, float | None]], path: Path) -> None:
    """One row per epoch; empty cells where an epoch was not validated."""
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(RESULT_COLUMNS)
        for r in history:
            w.writerow(["" if r.get(c) is None else (int(r[c]) if c == "epoch" else  # type: ignore[arg-type]
                        f"{r[c]:.6g}") for c in RESULT_COLUMNS])


def read_results_csv(path: Path) -> list[dict[str, float | None]]:
    with path.open(newline="", encoding="utf-8") as f:
        return [{k: (float(v) if v != "" else None) for k, v in r.items()}
                for r in csv.DictReader(f)]


def plot_results(history: list[dict[str, float | None]], path: Path) -> None:
    """results.png: one panel per loss component, train and val against epoch (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    ep = [r["epoch"] for r in history]
    for ax, k in zip(axes.flat, LOSS_KEYS, strict=True):
        for split, style in (("train", "-o"), ("val", "--s")):
            pts = [(e, r[f"{split}_{k}"]) for e, r in zip(ep, history, strict=True)
                   if r[f"{split}_{k}"] is not None]
            if pts:
                ax.plot(*zip(*pts, strict=True), style, ms=3, label=split)
        ax.set_title(f"{k} loss")
        ax.set_xlabel("epoch")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def train(
    cfg: TrainConfig,
    resume: Path | None = None,
    on_epoch_end: Callable[[int, dict[str, float | None]], bool | None] | None = None,
) -> TrainResult:
    """Train ``cfg`` (or continue the run in ``resume``, a last.pt; pass ``resume_config(...)``
    as ``cfg`` then). ``on_epoch_end(epoch, row)`` is called on every rank after each epoch with
    its results row; returning False stops the run there (as if interrupted)."""
    dist = _dist_from_env()
    device = select_device(cfg.device, dist.local_rank)
    own_group = dist.world_size > 1 and not torch.distributed.is_initialized()
    if own_group:
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        with _deterministic(cfg.deterministic, device):
            return _train(cfg, dist, device, resume, on_epoch_end)
    finally:
        if own_group:
            torch.distributed.destroy_process_group()


def _train(cfg: TrainConfig, dist: DistInfo, device: torch.device, resume: Path | None,
           on_epoch_end: Callable[[int, dict[str, float | None]], bool | None] | None,
           ) -> TrainResult:
    if dist.is_main:
        cfg.out.mkdir(parents=True, exist_ok=True)
    run = _setup(cfg, dist, device, resume)
    logger.info("training %d images (%d val) for epochs %d..%d, batch %d (x%d accumulate), "
                "imgsz %d, device %s, world %d", len(run.train_ds), len(run.val_ds),
                run.start_epoch + 1, cfg.epochs, cfg.batch, run.accumulate, cfg.imgsz, device,
                dist.world_size)
    stopped = False
    for epoch in range(run.start_epoch, cfg.epochs):
        tr = _train_epoch(run, epoch)
        stop = torch.zeros(1)
        if dist.is_main:
            stop[0] = float(_end_epoch(run, epoch, tr))
        else:
            run.history.append({"epoch": float(epoch + 1),
                                **{f"train_{k}": tr[k] for k in LOSS_KEYS}})
        if dist.world_size > 1:
            stop = stop.to(device)
            torch.distributed.broadcast(stop, 0)
        if on_epoch_end is not None and on_epoch_end(epoch + 1, run.history[-1]) is False:
            break
        if bool(stop.item()):
            stopped = True
            logger.info("early stop: %d validations without improvement", cfg.patience)
            break
    if dist.is_main and run.history:
        plot_results(run.history, cfg.out / "results.png")  # once: matplotlib costs ~1 s
    return TrainResult(cfg.out, cfg.out / "last.pt", cfg.out / "best.pt", tuple(run.history),
                       run.best_epoch, run.best_fitness, stopped, run.model)
