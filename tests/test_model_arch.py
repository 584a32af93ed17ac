"""YoloModel from the architecture dict: official names, widths, depths, output shapes, heads."""

from __future__ import annotations

import copy

import pytest
import torch
from roadside_perception.errors import ModelError
from roadside_perception.model.heads import (
    GROUND_PLANE_ANCHORS_M,
    Detect2D,
    GroundPlaneHead,
    HeadConfig,
)
from roadside_perception.model.yolo import MULTIPLES, YoloModel, build_model, yolov5_arch

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def gp_n() -> YoloModel:
    torch.manual_seed(0)
    return build_model("n").eval()


def test_official_names_and_widths_of_yolov5n() -> None:
    sd = build_model("n", HeadConfig(kind="detect2d")).state_dict()
    assert len(sd) == 349  # the official yolov5n.pt state dict has 349 entries
    assert sd["model.0.conv.weight"].shape == (16, 3, 6, 6)
    assert sd["model.2.m.0.cv2.conv.weight"].shape == (16, 16, 3, 3)
    assert sd["model.9.cv2.conv.weight"].shape == (256, 512, 1, 1)  # SPPF
    assert sd["model.23.cv3.bn.running_var"].shape == (256,)
    assert sd["model.24.m.0.weight"].shape == (255, 64, 1, 1)
    assert sd["model.24.anchors"].shape == (3, 3, 2)
    assert "model.4.m.1.cv1.conv.weight" in sd and "model.4.m.2.cv1.conv.weight" not in sd


def test_depth_and_width_multiples_of_yolov5s() -> None:
    m = build_model("s", HeadConfig(kind="detect2d"))
    sd = m.state_dict()
    assert sd["model.0.conv.weight"].shape == (32, 3, 6, 6)
    assert "model.6.m.2.cv1.conv.weight" in sd and "model.6.m.3.cv1.conv.weight" not in sd
    n_params = sum(p.numel() for p in m.parameters())
    assert 7.0e6 < n_params < 7.4e6  # YOLOv5s: 7.2 M parameters


def test_batchnorm_settings_match_official() -> None:
    bn = build_model("n").model[0].bn
    assert bn.eps == pytest.approx(1e-3) and bn.momentum == pytest.approx(0.03)


def test_ground_plane_head_replaces_only_layer_24() -> None:
    gp = build_model("n").state_dict()
    d2 = build_model("n", HeadConfig(kind="detect2d")).state_dict()
    body = [k for k in d2 if not k.startswith("model.24.")]
    assert all(gp[k].shape == d2[k].shape for k in body)
    assert gp["model.24.m.2.weight"].shape == (18, 256, 1, 1)  # 3 anchors x 6 outputs
    assert not any(k.startswith("model.24.anchors") for k in gp)


def test_forward_shapes_at_64(gp_n: YoloModel) -> None:
    with torch.no_grad():
        out = gp_n(torch.rand(2, 3, 64, 96))
    assert [tuple(o.shape) for o in out] == [(2, 3, 8, 12, 6), (2, 3, 4, 6, 6), (2, 3, 2, 3, 6)]
    assert torch.equal(gp_n.stride, torch.tensor([8.0, 16.0, 32.0]))


@pytest.mark.parametrize("shape", [(1, 3, 60, 64), (1, 1, 64, 64), (3, 64, 64)])
def test_forward_rejects_bad_input(gp_n: YoloModel, shape: tuple[int, ...]) -> None:
    with pytest.raises(ModelError, match="multiples of 32"):
        gp_n(torch.zeros(shape))


def test_ground_plane_decode_formula_on_zero_logits() -> None:
    torch.manual_seed(0)
    head = build_model("n").head
    assert isinstance(head, GroundPlaneHead)
    preds = [torch.zeros(1, 3, n, n, 6) for n in (8, 4, 2)]
    preds[0][0, 1, 2, 5] = torch.tensor([2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    dec = head.decode(preds)
    assert dec.shape == (1, 3 * (64 + 16 + 4), 6)
    row = dec[0, 1 * 64 + 2 * 8 + 5]  # layer 0, anchor 1, row 2, column 5
    # σ(0) = 0.5: centre of the cell, size = anchor, ψ̂ = 0.5 (yaw 0)
    a_w, a_l = GROUND_PLANE_ANCHORS_M[0][1]
    expect = [torch.sigmoid(torch.tensor(2.0)).item(), 5.5 / 8, 2.5 / 8, a_w / 20, a_l / 20, 0.5]
    assert row.tolist() == pytest.approx(expect, abs=1e-6)


def test_ground_plane_decode_extremes() -> None:
    head = build_model("n").head
    preds = [torch.full((1, 3, n, n, 6), 30.0) for n in (8, 4, 2)]
    dec = head.decode(preds)
    cells = torch.tensor([8] * 192 + [4] * 48 + [2] * 12, dtype=torch.float32)
    x_hat = dec[0, :, 1]
    # σ -> 1: x̂ = (cx + 1.5) / nx; sizes 4 x anchor
    gx = torch.cat([torch.arange(n).repeat(3 * n) for n in (8, 4, 2)]).float()
    assert torch.allclose(x_hat, (gx + 1.5) / cells, atol=1e-6)
    assert torch.allclose(dec[0, :192, 3], torch.tensor(GROUND_PLANE_ANCHORS_M[0])[:, 0]
                          .repeat_interleave(64) * 4 / 20, atol=1e-6)


def test_head_bias_prior() -> None:
    head = build_model("n").head
    b = head.m[0].bias.view(3, 6)
    assert torch.allclose(b[:, 0], torch.full((3,), torch.log(torch.tensor(8 / 80**2)).item()))
    assert torch.count_nonzero(b[:, 1:]) == 0
    d2 = build_model("n", HeadConfig(kind="detect2d", nc=3)).head
    assert isinstance(d2, Detect2D)
    assert d2.m[2].bias.view(3, 8)[0, 5].item() == pytest.approx(
        torch.log(torch.tensor(0.6 / 2.01)).item(), rel=1e-5)


def test_head_config_round_trip_and_validation() -> None:
    cfg = HeadConfig(kind="ground_plane", size_norm_m=25.0)
    assert HeadConfig.from_dict(cfg.to_dict()) == cfg
    flat = HeadConfig(kind="detect2d", anchors=[[10, 13, 16, 30, 33, 23]] * 3)
    assert flat.resolved_anchors[0][1] == (16.0, 30.0)
    with pytest.raises(ModelError, match="kind"):
        HeadConfig(kind="obb")
    with pytest.raises(ModelError, match="size_norm_m"):
        HeadConfig(size_norm_m=0.0)
    with pytest.raises(ModelError, match="unknown keys"):
        HeadConfig.from_dict({"kind": "ground_plane", "colour": 1})


def test_arch_validation() -> None:
    arch = yolov5_arch("n")
    arch["backbone"][0] = [-1, 1, "Focus", [64, 3]]
    with pytest.raises(ModelError, match="'Focus' is not supported"):
        YoloModel(arch, HeadConfig())
    arch = yolov5_arch("n")
    arch["head"][2] = [[-1, 30], 1, "Concat", [1]]
    with pytest.raises(ModelError, match="later layer"):
        YoloModel(arch, HeadConfig())
    with pytest.raises(ModelError, match="size 'q'"):
        yolov5_arch("q")
    assert set(MULTIPLES) == {"n", "s", "m", "l", "x"}
    assert yolov5_arch("x")["width_multiple"] == 1.25


def test_arch_dict_with_yaml_none_string_builds() -> None:
    arch = copy.deepcopy(yolov5_arch("n"))
    arch["head"][1] = [-1, 1, "nn.Upsample", ["None", 2, "nearest"]]  # as stored in checkpoints
    m = YoloModel(arch, HeadConfig()).eval()
    with torch.no_grad():
        assert m(torch.rand(1, 3, 64, 64))[0].shape == (1, 3, 8, 8, 6)
