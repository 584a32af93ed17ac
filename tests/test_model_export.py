"""ONNX export (opset 17) of model + decode; onnxruntime agrees with torch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from roadside_perception.errors import ConfigError
from roadside_perception.model.export import export_onnx, ort_session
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
