"""The training loop: :func:`train` sets up a run (model, optimizer, EMA, loaders, DDP), trains
the epochs, validates on rank 0 and writes last/best checkpoints and results files."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from roadside_perception.errors import ConfigError, WeightsError
from roadside_perception.model.data import (
    Box2DDataset,
    EpochSampler,
    GroundPlaneDataset,
    load_manifest,
    make_loader,
)
from roadside_perception.model.train.build import build_loss, build_model
from roadside_perception.model.train.checkpoint import (
    _float_state,
    checkpoint_dict,
    load_training_checkpoint,
    save_checkpoint_file,
)
from roadside_perception.model.train.config import TrainConfig
from roadside_perception.model.train.optim import (
    ModelEMA,
    apply_freeze,
    make_optimizer,
    set_lr,
    set_train_mode,
)
from roadside_perception.model.train.results import LOSS_KEYS, plot_results, write_results_csv
from roadside_perception.model.train.runtime import (
    DistInfo,
    _deterministic,
    _dist_from_env,
    seed_everything,
    select_device,
)

logger = logging.getLogger(__name__)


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
    if cfg.head == "2d":
        train_ds = Box2DDataset(manifest, ["train"], cfg.imgsz, cfg.augment, cfg.seed,
                                cfg.max_train_images)
        val_ds = Box2DDataset(manifest, ["val"], cfg.imgsz, None, cfg.seed, cfg.max_val_images)
    else:
        train_ds = GroundPlaneDataset(manifest, ["train"], cfg.imgsz, cfg.augment, cfg.seed,
                                      cfg.max_train_images, with_classes=cfg.road_user_classes)
        val_ds = GroundPlaneDataset(manifest, ["val"], cfg.imgsz, None, cfg.seed,
                                    cfg.max_val_images, with_classes=cfg.road_user_classes)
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
    out = {k: float(items.get(k, 0.0)) for k in LOSS_KEYS if k != "total"}  # 2d: no pos/size/yaw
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
