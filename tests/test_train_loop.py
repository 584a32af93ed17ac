"""rp.model.train: recipe pieces (groups, schedule, freezing, EMA, weights lookup), checkpoints,
exact resume and the overfit check (box loss falls > 10x on a dozen toy images)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import torch
from roadside_perception.errors import ConfigError, DatasetError, WeightsError
from roadside_perception.model.data import AugmentConfig
from roadside_perception.model.train import (
    ModelEMA,
    TrainConfig,
    apply_freeze,
    build_model,
    load_training_checkpoint,
    lr_factor,
    make_optimizer,
    param_groups,
    resolve_weights,
    resume_config,
    seed_everything,
    set_lr,
    set_train_mode,
    train,
)
from roadside_perception.model.weights import load_checkpoint
from test_train_data import write_fake_dataset


def tiny_config(data: Path, out: Path, **kw: object) -> TrainConfig:
    base = dict(data=data, out=out, weights="scratch", arch="n", epochs=2, batch=4,
                nominal_batch=4, imgsz=64, warmup_epochs=0, augment=AugmentConfig.off(),
                workers=0, device="cpu", log_every=1000)
    base.update(kw)
    return TrainConfig(**base)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def toy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_fake_dataset(tmp_path_factory.mktemp("toy") / "ds", n_train=8, n_val=4)


@pytest.fixture(scope="module")
def nano() -> torch.nn.Module:
    seed_everything(0)
    return build_model(tiny_config(Path("."), Path(".")), 20.0)[0]


def test_config_validation_and_round_trip(tmp_path: Path) -> None:
    cfg = tiny_config(tmp_path, tmp_path, loss_weights=[1, 2, 3])
    assert cfg.loss_weights == (1.0, 2.0, 3.0)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="imgsz = 100, expected a multiple of 32"):
        tiny_config(tmp_path, tmp_path, imgsz=100)
    with pytest.raises(ConfigError, match="arch = 'q'"):
        tiny_config(tmp_path, tmp_path, arch="q")
    with pytest.raises(ConfigError, match=r"unknown keys \['colour'\]"):
        TrainConfig.from_dict({**cfg.to_dict(), "colour": 1})


def test_paper_defaults() -> None:
    d = TrainConfig(data=Path("."))
    assert (d.lr0, d.momentum, d.weight_decay, d.batch, d.epochs, d.imgsz) == (
        0.01, 0.937, 5e-4, 32, 30, 640)
    assert d.nesterov and d.loss_weights == (5.0, 1.0, 10.0) and d.weights == "yolov5s.pt"


def test_param_groups_split_like_yolov5(nano: torch.nn.Module) -> None:
    groups = param_groups(nano)
    assert all(p.ndim == 4 for p in groups["decay"])  # conv kernels only
    bn = [m.weight for m in nano.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert {id(p) for p in bn} == {id(p) for p in groups["no_decay"]}
    biases = [p for n, p in nano.named_parameters() if n.endswith(".bias")]
    assert {id(p) for p in biases} == {id(p) for p in groups["bias"]}
    assert sum(map(len, groups.values())) == len(list(nano.parameters()))
    opt = make_optimizer(nano, tiny_config(Path("."), Path(".")), 5e-4)
    assert [g["weight_decay"] for g in opt.param_groups] == [5e-4, 0.0, 0.0]
    assert opt.defaults["nesterov"] and opt.defaults["momentum"] == 0.937


def test_warmup_and_linear_schedule(nano: torch.nn.Module) -> None:
    cfg = tiny_config(Path("."), Path("."), epochs=10, lr0=0.01, lrf=0.01)
    assert lr_factor(0, cfg) == 1.0 and math.isclose(lr_factor(10, cfg), 0.01)
    opt = make_optimizer(nano, cfg, 5e-4)
    set_lr(opt, cfg, epoch=0, ni=0, nw=100)
    lrs = {g["name"]: g["lr"] for g in opt.param_groups}
    assert lrs == {"decay": 0.0, "no_decay": 0.0, "bias": 0.1}
    assert all(g["momentum"] == 0.8 for g in opt.param_groups)
    set_lr(opt, cfg, epoch=0, ni=50, nw=100)
    assert math.isclose(opt.param_groups[2]["lr"], 0.055) and math.isclose(
        opt.param_groups[0]["lr"], 0.005)
    set_lr(opt, cfg, epoch=4, ni=500, nw=100)
    want = 0.01 * ((1 - 4 / 10) * 0.99 + 0.01)
    assert all(math.isclose(g["lr"], want) and g["momentum"] == 0.937 for g in opt.param_groups)


def test_freeze_paper_numbering(nano: torch.nn.Module) -> None:
    frozen = apply_freeze(nano, 3)  # paper layers 1-3 = model.model[0], [1], [2]
    assert frozen == [0, 1, 2]
    for i, layer in enumerate(nano.model):
        assert all(p.requires_grad == (i >= 3) for p in layer.parameters())
    ids = {id(p) for g in param_groups(nano).values() for p in g}
    assert not ids & {id(p) for p in nano.model[:3].parameters()}
    set_train_mode(nano, frozen, freeze_bn_stats=True)
    assert not nano.model[2].training and nano.model[3].training
    set_train_mode(nano, frozen, freeze_bn_stats=False)
    assert nano.model[0].training
    with pytest.raises(ConfigError, match="freeze = 25"):
        apply_freeze(nano, 25)
    apply_freeze(nano, 0)
    assert all(p.requires_grad for p in nano.parameters())


def test_ema_ramp(nano: torch.nn.Module) -> None:
    model = torch.nn.Linear(2, 1)
    ema = ModelEMA(model, decay=0.9999, tau=2000)
    with torch.no_grad():
        model.weight.add_(1.0)
    before = ema.ema.weight.clone()
    ema.update(model)
    d = 0.9999 * (1 - math.exp(-1 / 2000))
    torch.testing.assert_close(ema.ema.weight, d * before + (1 - d) * model.weight)
    assert not any(p.requires_grad for p in ema.ema.parameters())


def test_resolve_weights(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_weights("scratch") is None
    (tmp_path / "mine.pt").write_bytes(b"x")
    monkeypatch.setenv("RP_WEIGHTS_DIR", str(tmp_path))
    assert resolve_weights("mine.pt") == tmp_path / "mine.pt"
    with pytest.raises(WeightsError, match=r"'nothere.pt' not found .*" + str(tmp_path)):
        resolve_weights("nothere.pt")


def test_pretrained_backbone_head_random(shared_dir: Path, monkeypatch: pytest.MonkeyPatch
                                         ) -> None:
    monkeypatch.setenv("RP_WEIGHTS_DIR", str(shared_dir / "weights"))
    cfg = tiny_config(Path("."), Path("."), weights="yolov5n.pt", arch="x")
    model, how = build_model(cfg, 20.0)
    official = load_checkpoint(shared_dir / "weights" / "yolov5n.pt").state_dict
    own = model.state_dict()
    body = [k for k in own if not k.startswith("model.24.")]
    assert len(body) > 300 and "layers 0-23" in how
    assert all(torch.equal(own[k], official[k]) for k in body)
    assert model.model[24].m[0].out_channels == 18  # 3 anchors x 6, not the official 255
    assert model.arch["width_multiple"] == 0.25  # from the checkpoint, not --arch x


def test_checkpoint_contents_and_safe_loading(toy: Path, tmp_path: Path) -> None:
    res = train(tiny_config(toy, tmp_path / "run", epochs=1))
    assert (tmp_path / "run" / "results.csv").is_file()
    assert (tmp_path / "run" / "results.png").stat().st_size > 1000
    ckpt = load_training_checkpoint(res.last_path)
    assert {"format", "version", "arch", "head", "imgsz", "grid", "size_norm_m", "yaw_encoding",
            "train_config", "state_dict", "ema", "epoch", "metrics", "train_state"} <= set(ckpt)
    assert ckpt["epoch"] == 1 and ckpt["imgsz"] == 64 and ckpt["ema"] is True
    assert set(ckpt["train_state"]) >= {"model", "optimizer", "ema_updates", "history"}
    assert "train_state" not in torch.load(res.best_path, weights_only=True)
    # the model session's loader rebuilds the deployable (EMA) model from best.pt
    loaded = load_checkpoint(res.best_path)
    assert loaded.grid == ckpt["grid"] and loaded.head.size_norm_m == 20.0
    model = loaded.build_model()
    x = torch.rand(1, 3, 64, 64)
    ema_sd = ckpt["state_dict"]
    assert all(torch.equal(v, ema_sd[k]) for k, v in model.state_dict().items())
    assert model(x)[0].shape == (1, 3, 8, 8, 6)
    with pytest.raises(WeightsError, match="has no 'train_state'"):
        resume_config(res.best_path)


@pytest.mark.slow  # ~15 s: two training runs
def test_resume_reproduces_uninterrupted_run(toy: Path, tmp_path: Path) -> None:
    """3 epochs straight vs 1 epoch + resume: identical weights and loss history. Covers
    augmentation, warm-up across the epoch boundary, accumulation and EMA state."""
    kw = dict(epochs=3, batch=2, nominal_batch=4, warmup_epochs=1, warmup_min_iters=6,
              augment=AugmentConfig(), lr0=0.02)
    full = train(tiny_config(toy, tmp_path / "full", **kw))
    part = train(tiny_config(toy, tmp_path / "part", **kw), on_epoch_end=lambda e, r: e < 1)
    assert len(part.history) == 1
    cfg = resume_config(part.last_path, workers=2)  # worker count must not matter
    resumed = train(cfg, resume=part.last_path)
    assert [r["train_box"] for r in resumed.history] == [r["train_box"] for r in full.history]
    assert [r["val_total"] for r in resumed.history] == [r["val_total"] for r in full.history]
    a = load_training_checkpoint(full.last_path)
    b = load_training_checkpoint(resumed.last_path)
    for key in ("state_dict",):
        assert all(torch.equal(v, b[key][k]) for k, v in a[key].items())
    assert all(torch.equal(v, b["train_state"]["model"][k])
               for k, v in a["train_state"]["model"].items())


def test_frozen_layers_stay_fixed_bn_stats_follow_paper(toy: Path, tmp_path: Path) -> None:
    seed_everything(0)
    init = build_model(tiny_config(toy, tmp_path), 20.0)[0].state_dict()
    for freeze_bn_stats in (False, True):
        cfg = tiny_config(toy, tmp_path / str(freeze_bn_stats), epochs=1, freeze=2,
                          freeze_bn_stats=freeze_bn_stats, ema=False)
        final = train(cfg).model.state_dict()
        assert torch.equal(final["model.0.conv.weight"], init["model.0.conv.weight"])
        assert torch.equal(final["model.1.bn.weight"], init["model.1.bn.weight"])
        assert not torch.equal(final["model.2.cv1.conv.weight"], init["model.2.cv1.conv.weight"])
        same_stats = torch.equal(final["model.0.bn.running_mean"], init["model.0.bn.running_mean"])
        assert same_stats == freeze_bn_stats  # YOLOv5/paper: statistics keep adapting


@pytest.mark.slow  # ~30 s of CPU training
def test_overfit_box_loss_falls_tenfold(tmp_path: Path) -> None:
    """The issue's done-when: a dozen toy images, scratch nano, 64 px, CPU (~15-25 s)."""
    data = write_fake_dataset(tmp_path / "ds", n_train=12, n_val=2, seed=1)
    cfg = tiny_config(data, tmp_path / "run", epochs=30, lr0=0.03)
    history = train(cfg).history
    first, last = history[0]["train_box"], history[-1]["train_box"]
    assert first is not None and last is not None
    assert last < first / 10, [round(r["train_box"] or 0, 3) for r in history]


def test_missing_dataset_is_a_dataset_error(toy: Path, tmp_path: Path) -> None:
    cfg = dataclasses.replace(tiny_config(toy, tmp_path), data=tmp_path / "nope")
    with pytest.raises(DatasetError, match="nope.*no manifest.json"):
        train(cfg)
