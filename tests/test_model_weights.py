"""Checkpoint loading: parity with the official yolov5n, a self-built official-layout file,
our own format, plain state dicts, and refusal of unsafe / truncated / mismatched files."""

from __future__ import annotations

import io
import os
import pickle
import sys
import types
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from roadside_perception.errors import WeightsError
from roadside_perception.model import blocks
from roadside_perception.model.heads import HeadConfig
from roadside_perception.model.weights import (
    load_checkpoint,
    load_into,
    load_pretrained,
    save_checkpoint,
)
from roadside_perception.model.yolo import YoloModel, build_model, yolov5_arch
from torch import nn

torch.set_num_threads(1)


def raw_outputs(model: YoloModel, x: torch.Tensor) -> list[np.ndarray]:
    """Head outputs back in the Detect conv layout (B, na*no, ny, nx)."""
    with torch.no_grad():
        out = model(x)
    return [o.permute(0, 1, 4, 2, 3).reshape(o.shape[0], -1, o.shape[2], o.shape[3]).numpy()
            for o in out]


# ------------------------------------------------------------------ official yolov5n parity
def test_parity_with_official_yolov5n(shared_dir: Path) -> None:
    ckpt = load_checkpoint(shared_dir / "weights" / "yolov5n.pt")
    ref = np.load(shared_dir / "weights" / "yolov5n_reference.npz")
    assert ckpt.kind == "official" and len(ckpt.state_dict) == 349
    assert ckpt.arch["width_multiple"] == 0.25 and ckpt.head == HeadConfig(kind="detect2d", nc=80)
    assert all(v.dtype in (torch.float32, torch.int64) for v in ckpt.state_dict.values())
    model = ckpt.build_model()
    raws = raw_outputs(model, torch.from_numpy(ref["input"]))
    for i, raw in enumerate(raws):
        assert raw.shape == ref[f"raw{i}"].shape
        assert np.abs(raw - ref[f"raw{i}"]).max() < 1e-4, f"raw{i}"
    np.testing.assert_allclose(model.head.anchors.numpy(), ref["anchors"])
    with torch.no_grad():
        dec = model.decode(model(torch.from_numpy(ref["input"]))).numpy()
    np.testing.assert_allclose(dec, ref["decoded"], rtol=1e-4, atol=1e-3)


def test_official_backbone_transfers_to_ground_plane_model(shared_dir: Path) -> None:
    model = build_model("n")
    keys = load_pretrained(model, shared_dir / "weights" / "yolov5n.pt")
    # 349 official entries minus model.24.{anchors, m.0-2.weight, m.0-2.bias}
    assert len(keys) == 349 - 7 and not any(k.startswith("model.24") for k in keys)
    official = load_checkpoint(shared_dir / "weights" / "yolov5n.pt").state_dict
    assert torch.equal(model.model[23].cv3.bn.running_var, official["model.23.cv3.bn.running_var"])
    assert model.model[24].m[0].weight.shape == (18, 64, 1, 1)


def test_official_refused_for_other_width(shared_dir: Path) -> None:
    with pytest.raises(WeightsError, match=r"model.0.conv.weight: file \(16, 3, 6, 6\) vs model "
                                           r"\(32, 3, 6, 6\)"):
        load_pretrained(build_model("s"), shared_dir / "weights" / "yolov5n.pt")


# --------------------------------------------------- a self-built official-layout checkpoint
@pytest.fixture()
def fake_yolov5_modules(monkeypatch: pytest.MonkeyPatch) -> dict[str, type]:
    """Classes named like YOLOv5's (``models.common.Conv`` ...), registered in sys.modules so
    that pickle emits GLOBAL opcodes for them, exactly as an official checkpoint does."""
    pkg, common, yolo = (types.ModuleType(n) for n in ("models", "models.common", "models.yolo"))
    classes: dict[str, type] = {}
    for name in ("Conv", "C3", "Bottleneck", "SPPF", "Concat"):
        cls = type(name, (getattr(blocks, name),), {"__module__": "models.common"})
        setattr(common, name, cls)
        classes[name] = cls
    for name in ("Model", "Detect"):
        cls = type(name, (nn.Module,), {"__module__": "models.yolo"})
        setattr(yolo, name, cls)
        classes[name] = cls
    for mod in (pkg, common, yolo):
        monkeypatch.setitem(sys.modules, mod.__name__, mod)
    return classes


def official_layout(model: YoloModel, classes: dict[str, type]) -> nn.Module:
    """A models.yolo.Model-shaped copy of a Detect2D YoloModel (half precision)."""
    body = [m for m in list(model.model)[:-1]]
    for layer in body:
        for sub in layer.modules():
            name = type(sub).__name__
            if name in classes and type(sub).__module__.startswith("roadside_perception"):
                sub.__class__ = classes[name]
    detect = classes["Detect"]()
    detect.m = model.head.m
    detect.register_buffer("anchors", model.head.anchors.clone())
    # early v6 layout: a derived anchor_grid buffer, which the loader must drop
    detect.register_buffer("anchor_grid", model.head.anchors.clone().view(3, 1, 3, 1, 1, 2))
    detect.stride = torch.tensor([8.0, 16.0, 32.0])
    detect.nc, detect.no, detect.nl, detect.na = 80, 85, 3, 3
    detect.grid = [torch.empty(0)] * 3
    official = classes["Model"]()
    official.model = nn.Sequential(*body, detect)
    official.yaml = {**model.arch, "ch": 3}
    official.names = [f"class{i}" for i in range(80)]
    return official.half()


def randomise_bn(model: nn.Module, seed: int = 0) -> None:
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)


def test_self_built_official_checkpoint_loads(tmp_path: Path,
                                              fake_yolov5_modules: dict[str, type]) -> None:
    torch.manual_seed(0)
    model = build_model("n", HeadConfig(kind="detect2d")).eval()
    randomise_bn(model)
    expected_sd = {k: v.half().float() for k, v in model.state_dict().items()}
    path = tmp_path / "yolov5n_fake.pt"
    official = official_layout(model, fake_yolov5_modules)
    ckpt = {"epoch": -1, "best_fitness": None, "model": official, "ema": None, "updates": None,
            "optimizer": None, "wandb_id": None, "date": "2024"}
    torch.save(ckpt, path)
    assert b"models.common" in zipfile.ZipFile(path).read(
        [n for n in zipfile.ZipFile(path).namelist() if n.endswith("data.pkl")][0])

    loaded = load_checkpoint(path)
    assert loaded.kind == "official" and loaded.epoch == -1
    assert set(loaded.state_dict) == set(expected_sd)
    for k, v in expected_sd.items():
        assert torch.equal(loaded.state_dict[k], v), k
    ref = build_model("n", HeadConfig(kind="detect2d")).eval()
    ref.load_state_dict(expected_sd)
    x = torch.rand(1, 3, 64, 64, generator=torch.Generator().manual_seed(1))
    for a, b in zip(raw_outputs(loaded.build_model(), x), raw_outputs(ref, x), strict=True):
        assert np.abs(a - b).max() < 1e-5


# --------------------------------------------------------------------------- our own format
def test_own_checkpoint_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = build_model("n", HeadConfig(size_norm_m=25.0)).eval()
    randomise_bn(model, 3)
    grid = {"x_min_m": -32.0, "x_max_m": 32.0, "y_min_m": -30.0, "y_max_m": 34.0}
    path = save_checkpoint(tmp_path / "best.pt", model, imgsz=320, grid=grid,
                           train_config={"epochs": 3}, epoch=2, metrics={"val_box": 0.5})
    ck = load_checkpoint(path)
    assert (ck.kind, ck.imgsz, ck.grid, ck.epoch) == ("roadside", 320, grid, 2)
    assert ck.size_norm_m == 25.0
    assert ck.train_config == {"epochs": 3} and ck.metrics == {"val_box": 0.5}
    assert ck.head == model.head_cfg and ck.arch == yolov5_arch("n")
    x = torch.rand(1, 3, 64, 64)
    for a, b in zip(raw_outputs(ck.build_model(), x), raw_outputs(model, x), strict=True):
        np.testing.assert_array_equal(a, b)


def test_plain_state_dict(tmp_path: Path) -> None:
    model = build_model("n")
    torch.save(model.state_dict(), tmp_path / "sd.pt")
    ck = load_checkpoint(tmp_path / "sd.pt")
    assert ck.kind == "state_dict" and ck.arch is None
    other = build_model("n")
    assert len(load_into(other, ck.state_dict, source="sd.pt")) == len(model.state_dict())
    assert torch.equal(other.model[3].conv.weight, model.model[3].conv.weight)
    with pytest.raises(WeightsError, match="without arch/head"):
        ck.build_model()


def test_checkpoint_for_other_head_refused(tmp_path: Path) -> None:
    path = save_checkpoint(tmp_path / "gp.pt", build_model("n"), imgsz=64, grid=None)
    sd = load_checkpoint(path).state_dict
    with pytest.raises(WeightsError, match=r"gp.pt: checkpoint does not fit the model \(model "
                                           r"head 'detect2d'\).*model.24.m.0.weight: file \(18"):
        load_into(build_model("n", HeadConfig(kind="detect2d")), sd, source=str(path))


# ------------------------------------------------------------------------------- refusals
class _Evil:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return os.system, (f"touch {self.marker}",)


def _zip_with_pickle(path: Path, data: bytes) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("archive/data.pkl", data)
        z.writestr("archive/version", b"3\n")
    return path


def test_bare_pickle_not_executed(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    path.write_bytes(pickle.dumps({"model": _Evil(marker)}, protocol=2))
    with pytest.raises(WeightsError, match="evil.pt: not a torch zip checkpoint"):
        load_checkpoint(path)
    assert not marker.exists()


def test_zip_pickle_with_os_system_not_executed(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = _zip_with_pickle(tmp_path / "evil.pt", pickle.dumps({"x": _Evil(marker)}, protocol=2))
    with pytest.raises(WeightsError, match="evil.pt: refused by torch.load"):
        load_checkpoint(path)
    assert not marker.exists()


def test_official_looking_pickle_with_os_system_not_executed(
        tmp_path: Path, fake_yolov5_modules: dict[str, type]) -> None:
    marker = tmp_path / "pwned"
    payload = {"model": fake_yolov5_modules["Model"](), "ema": _Evil(marker)}
    buf = io.BytesIO()
    pickle.Pickler(buf, protocol=2).dump(payload)
    path = _zip_with_pickle(tmp_path / "evil.pt", buf.getvalue())
    with pytest.raises(WeightsError, match=r"evil.pt: refused pickled global posix.system"):
        load_checkpoint(path)
    assert not marker.exists()


@pytest.mark.parametrize("fraction", [0.5, 0.98])
def test_truncated_file_refused(tmp_path: Path, fraction: float) -> None:
    good = save_checkpoint(tmp_path / "good.pt", build_model("n"), imgsz=64, grid=None)
    data = good.read_bytes()
    bad = tmp_path / "cut.pt"
    bad.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(WeightsError, match="cut.pt"):
        load_checkpoint(bad)


def test_truncated_official_refused(tmp_path: Path, shared_dir: Path) -> None:
    data = (shared_dir / "weights" / "yolov5n.pt").read_bytes()
    bad = tmp_path / "cut.pt"
    bad.write_bytes(data[: len(data) - 20000])
    with pytest.raises(WeightsError, match="cut.pt"):
        load_checkpoint(bad)


def test_missing_and_non_checkpoint_files(tmp_path: Path) -> None:
    with pytest.raises(WeightsError, match="not found"):
        load_checkpoint(tmp_path / "nope.pt")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(WeightsError, match="holds 'list'"):
        load_checkpoint(tmp_path / "list.pt")
