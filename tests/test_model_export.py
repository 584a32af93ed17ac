"""ONNX export (opset 17) of model + decode; onnxruntime agrees with torch."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from roadside_perception.errors import ConfigError
from roadside_perception.model import export as export_mod
from roadside_perception.model.export import (
    cache_candidates,
    cached_onnx,
    export_onnx,
    ort_session,
)
from roadside_perception.model.heads import HeadConfig
from roadside_perception.model.yolo import YoloModel, build_model

torch.set_num_threads(1)


def calibrated(head: HeadConfig) -> YoloModel:
    """A random model whose BN statistics come from random images (features do not vanish)."""
    torch.manual_seed(0)
    model = build_model("n", head)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.momentum = 1.0
    with torch.no_grad():
        model(torch.rand(4, 3, 64, 64, generator=torch.Generator().manual_seed(0)))
    return model.eval()


@pytest.mark.parametrize("kind", ["ground_plane", "detect2d"])
def test_onnx_matches_torch(tmp_path: Path, kind: str) -> None:
    model = calibrated(HeadConfig(kind=kind, nc=3))
    path = tmp_path / "m.onnx"
    data = export_onnx(model, 64, path)
    assert path.read_bytes() == data
    proto = onnx.load_from_string(data)
    assert proto.opset_import[0].version == 17
    assert [i.name for i in proto.graph.input] == ["images"]
    x = torch.rand(3, 3, 64, 64, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        ref = model.decode(model(x)).numpy()
    out = ort_session(path, num_threads=1).run(None, {"images": x.numpy()})[0]
    assert out.shape == ref.shape == (3, 252, 6 if kind == "ground_plane" else 8)
    # normalised outputs (ground plane) / pixels (2-D): float32 accumulation over 24 layers
    np.testing.assert_allclose(out, ref, rtol=1e-3, atol=1e-4)
    assert model.training is False  # export leaves the caller's model alone


def test_export_rejects_bad_imgsz() -> None:
    with pytest.raises(ConfigError, match="imgsz: 50"):
        export_onnx(build_model("n"), 50)


# ------------------------------------------------------------------------------ the cache
@pytest.fixture()
def ckpt_file(tmp_path: Path) -> Path:
    from roadside_perception.model.weights import save_checkpoint

    return save_checkpoint(tmp_path / "site" / "m.pt", calibrated(HeadConfig()), imgsz=64,
                           grid={"x_min_m": -32, "x_max_m": 32, "y_min_m": -32, "y_max_m": 32})


def counting_export(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    real = export_mod.export_onnx

    def export(model: YoloModel, imgsz: int, *a: object, **k: object) -> bytes:
        calls.append(imgsz)
        return real(model, imgsz, *a, **k)

    monkeypatch.setattr(export_mod, "export_onnx", export)
    return calls


def test_cache_beside_checkpoint_reused_and_keyed_by_content(
        ckpt_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    calls = counting_export(monkeypatch)
    built: list[int] = []

    def build() -> YoloModel:
        built.append(1)
        return calibrated(HeadConfig())

    x = {"images": np.random.default_rng(0).random((1, 3, 64, 64), dtype=np.float32)}
    s1, src1 = cached_onnx(ckpt_file, build, 64, num_threads=1)
    onnx_files = sorted(ckpt_file.parent.glob("m.*.onnx"))
    assert len(onnx_files) == 1 and src1 == f"exported:{onnx_files[0]}"
    assert calls == [64] and built == [1]
    s2, src2 = cached_onnx(ckpt_file, build, 64, num_threads=1)  # second start: from the cache
    assert src2 == f"cache:{onnx_files[0]}" and calls == [64] and built == [1]
    np.testing.assert_array_equal(s1.run(None, x)[0], s2.run(None, x)[0])
    # another input size or other checkpoint bytes: another key, never the stale graph
    cached_onnx(ckpt_file, build, 96, num_threads=1)
    assert calls == [64, 96] and len(list(ckpt_file.parent.glob("m.*.onnx"))) == 2
    ckpt_file.write_bytes(ckpt_file.read_bytes() + b"\0")
    assert cache_candidates(ckpt_file, 64)[0] != onnx_files[0]
    assert not (tmp_path / "xdg").exists()  # the checkpoint directory was writable


def test_cache_falls_back_to_xdg_when_checkpoint_dir_read_only(
        ckpt_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if os.geteuid() == 0:  # root ignores directory permissions: make the write fail instead
        real = export_mod.write_bytes

        def write(path: Path, data: bytes) -> None:
            if path.parent == ckpt_file.parent:
                raise PermissionError(13, "Permission denied", str(path.parent))
            real(path, data)

        monkeypatch.setattr(export_mod, "write_bytes", write)
    site = ckpt_file.parent
    site.chmod(0o555)
    try:
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
        _, src = cached_onnx(ckpt_file, calibrated(HeadConfig()), 64, num_threads=1)
        cached = list((tmp_path / "xdg" / "roadside_perception" / "onnx").glob("m.*.onnx"))
        assert len(cached) == 1 and src == f"exported:{cached[0]}"
        assert not list(site.glob("*.onnx"))
        calls = counting_export(monkeypatch)
        _, src = cached_onnx(ckpt_file, calibrated(HeadConfig()), 64, num_threads=1)
        assert src == f"cache:{cached[0]}" and calls == []
        # neither writable: exported in memory, still a working session
        monkeypatch.setenv("XDG_CACHE_HOME", str(site / "nope"))
        monkeypatch.setattr(export_mod, "write_bytes", lambda p, d: (_ for _ in ()).throw(
            PermissionError(13, "Permission denied", str(p))))
        session, src = cached_onnx(ckpt_file, calibrated(HeadConfig()), 96, num_threads=1)
        assert src == "exported:memory" and calls == [96]
        assert session.run(None, {"images": np.zeros((1, 3, 96, 96), np.float32)})[0].ndim == 3
    finally:
        site.chmod(0o755)


def test_corrupt_cache_is_exported_again(ckpt_file: Path, tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    path = cache_candidates(ckpt_file, 64)[0]
    path.write_bytes(b"not an onnx model")  # e.g. a disk that filled up mid-write elsewhere
    calls = counting_export(monkeypatch)
    _, src = cached_onnx(ckpt_file, calibrated(HeadConfig()), 64, num_threads=1)
    assert src == f"exported:{path}" and calls == [64]
    assert onnx.load(str(path)).graph.input[0].name == "images"


def test_default_threads_are_the_available_cpus_capped(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    assert export_mod.default_threads() == 2
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(64)))
    assert export_mod.default_threads() == export_mod.MAX_DEFAULT_THREADS == 4
    session = ort_session(export_onnx(calibrated(HeadConfig()), 64))
    assert session.get_session_options().intra_op_num_threads == 4
    assert session.get_session_options().inter_op_num_threads == 1
