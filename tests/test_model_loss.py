"""Target assignment on hand-built targets; GroundPlaneLoss / Detect2DLoss behaviour."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from roadside_perception import geometry
from roadside_perception.errors import ConfigError, ModelError
from roadside_perception.model.heads import HeadConfig
from roadside_perception.model.loss import (
    Detect2DLoss,
    GroundPlaneLoss,
    LossConfig,
    bbox_ciou,
    wrap_angle_t,
)
from roadside_perception.model.targets import assign_layer
from roadside_perception.model.yolo import YoloModel, build_model

torch.set_num_threads(1)
GRIDS = (8, 4, 2)  # output grids of a 64 px input


@pytest.fixture(scope="module")
def model() -> YoloModel:
    torch.manual_seed(0)
    return build_model("n")


def cells(lt) -> set[tuple[int, int, int]]:  # (anchor, row, column)
    return set(zip(lt.a.tolist(), lt.gj.tolist(), lt.gi.tolist(), strict=True))


# ---------------------------------------------------------------------------- assignment
def test_centre_plus_two_nearest_neighbours() -> None:
    anchors = torch.tensor([[0.1, 0.25], [0.12, 1.2]])  # second fails the ratio test (l 4.8x)
    lt = assign_layer(torch.tensor([0.0]), torch.tensor([[0.3, 0.4]]),
                      torch.tensor([[0.09, 0.25]]), anchors, ny=8, nx=8)
    # g = (2.4, 3.2): centre (col 2, row 3), left neighbour (frac x 0.4 < 0.5), upper (0.2 < 0.5)
    assert cells(lt) == {(0, 3, 2), (0, 3, 1), (0, 2, 2)}
    by_cell = {(r, c): o for r, c, o in zip(lt.gj.tolist(), lt.gi.tolist(), lt.offset.tolist(),
                                            strict=True)}
    assert by_cell[(3, 2)] == pytest.approx([0.4, 0.2], abs=1e-6)
    assert by_cell[(3, 1)] == pytest.approx([1.4, 0.2], abs=1e-6)
    assert by_cell[(2, 2)] == pytest.approx([0.4, 1.2], abs=1e-6)


def test_right_and_down_neighbours_and_grid_edges() -> None:
    anchors = torch.tensor([[0.1, 0.25]])
    lt = assign_layer(torch.tensor([0.0]), torch.tensor([[0.45, 0.45]]),
                      torch.tensor([[0.1, 0.25]]), anchors, ny=4, nx=4)
    assert cells(lt) == {(0, 1, 1), (0, 1, 2), (0, 2, 1)}  # g = (1.8, 1.8)
    lt = assign_layer(torch.tensor([0.0, 0.0]), torch.tensor([[0.05, 0.95], [1.0, 0.0]]),
                      torch.tensor([[0.1, 0.25], [0.1, 0.25]]), anchors, ny=8, nx=8)
    # (0.4, 7.6) and (8.0, 0.0): no neighbour outside the grid; x̂ = 1 stays in the last column
    assert cells(lt) == {(0, 7, 0), (0, 0, 7)}
    assert ((lt.offset > -0.5) & (lt.offset < 1.5 + 1e-6)).all()


def test_outside_and_zero_size_targets_dropped() -> None:
    anchors = torch.tensor([[0.1, 0.25]])
    lt = assign_layer(torch.tensor([0.0, 1.0, 1.0]),
                      torch.tensor([[1.2, 0.5], [0.5, 0.5], [0.5, -0.1]]),
                      torch.tensor([[0.1, 0.25], [0.0, 0.25], [0.1, 0.25]]), anchors, 8, 8)
    assert lt.b.numel() == 0


def test_anchor_ratio_threshold() -> None:
    anchors = torch.tensor([[0.1, 0.25]])
    xy = torch.tensor([[0.55, 0.55]] * 2)
    sizes = torch.tensor([[0.1, 0.25 * 3.99], [0.1, 0.25 * 4.01]])
    lt = assign_layer(torch.tensor([0.0, 1.0]), xy, sizes, anchors, 8, 8, anchor_t=4.0)
    assert set(lt.t.tolist()) == {0} and set(lt.b.tolist()) == {0}


# --------------------------------------------------------------------------------- loss
def perfect_preds(model: YoloModel, targets: torch.Tensor, batch: int = 1) -> list[torch.Tensor]:
    """Logits that decode exactly to ``targets`` at every positive, objectness ±20."""
    anchors = model.head.anchors_hat()
    preds = []
    for i, n in enumerate(GRIDS):
        p = torch.zeros(batch, 3, n, n, 6)
        p[..., 0] = -20.0
        lt = assign_layer(targets[:, 0], targets[:, 2:4], targets[:, 4:6], anchors[i], n, n)
        t = targets[lt.t]
        s_xy = (lt.offset + 0.5) / 2
        s_wl = torch.sqrt(t[:, 4:6] / anchors[i][lt.a]) / 2
        s = torch.cat((s_xy, s_wl, t[:, 6:7]), 1)
        p[lt.b, lt.a, lt.gj, lt.gi] = torch.cat((torch.full((len(lt.t), 1), 20.0),
                                                 torch.logit(s)), 1)
        preds.append(p)
    return preds


TARGETS = torch.tensor([[0, 7, 0.31, 0.42, 0.09, 0.23, 0.30],
                        [1, 8, 0.70, 0.66, 0.12, 0.45, 0.95]])


@pytest.mark.parametrize("cfg", [LossConfig(), LossConfig(yaw_loss="wrapped", reduction="sum",
                                                          obj_target="quality")])
def test_perfect_predictions_give_zero_loss(model: YoloModel, cfg: LossConfig) -> None:
    total, parts = GroundPlaneLoss(model, cfg)(perfect_preds(model, TARGETS, 2), TARGETS)
    assert total.item() < 1e-5
    assert all(parts[k].item() < 1e-8 for k in ("pos", "size", "yaw", "box"))


def test_components_and_weights(model: YoloModel) -> None:
    preds = [p + 0.3 for p in perfect_preds(model, TARGETS, 2)]
    total, parts = GroundPlaneLoss(model)(preds, TARGETS)
    cfg = LossConfig()
    box = cfg.alpha * parts["pos"] + cfg.beta * parts["size"] + cfg.gamma * parts["yaw"]
    assert parts["box"].item() == pytest.approx(box.item(), rel=1e-6)
    assert total.item() == pytest.approx(2 * (parts["obj"] + parts["box"]).item(), rel=1e-6)
    assert min(parts[k].item() for k in ("pos", "size", "yaw", "obj")) > 0
    doubled, p2 = GroundPlaneLoss(model, LossConfig(gamma=20.0))(preds, TARGETS)
    assert p2["box"].item() == pytest.approx((parts["box"] + 10 * parts["yaw"]).item(), rel=1e-6)


def test_wrapped_yaw_has_no_jump_at_pi(model: YoloModel) -> None:
    tgt = TARGETS.clone()
    tgt[:, 6] = 0.995  # heading just below +π
    preds = perfect_preds(model, tgt, 2)
    for p in preds:  # predict ψ̂ = 0.005: heading just above −π, 3.6° away
        p[..., 5] = torch.logit(torch.tensor(0.005))
    _, paper = GroundPlaneLoss(model, LossConfig(yaw_loss="paper"))(preds, tgt)
    _, wrapped = GroundPlaneLoss(model, LossConfig(yaw_loss="wrapped"))(preds, tgt)
    assert paper["yaw"].item() == pytest.approx(3 * 0.99**2, rel=1e-3)  # 3 layers
    assert wrapped["yaw"].item() == pytest.approx(3 * 0.01**2, rel=1e-3)


def test_wrap_angle_t_matches_geometry() -> None:
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.uniform(-20, 20, 1000), [math.pi, -math.pi, 3 * math.pi, 0.0]])
    np.testing.assert_allclose(wrap_angle_t(torch.from_numpy(a)).numpy(), geometry.wrap_angle(a),
                               atol=1e-12)


def test_empty_targets_and_gradients(model: YoloModel) -> None:
    x = torch.rand(2, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    preds = model(x)
    total, parts = GroundPlaneLoss(model)(preds, torch.zeros(0, 7))
    assert parts["box"].item() == 0.0 and parts["obj"].item() > 0
    total.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    model.zero_grad()


def test_loss_decreases_with_sgd() -> None:
    torch.manual_seed(0)
    model = build_model("n")
    x = torch.rand(2, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    loss_fn = GroundPlaneLoss(model, LossConfig(yaw_loss="wrapped"))
    opt = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.01,
                          momentum=0.9)
    losses = []
    for _ in range(8):
        total, _ = loss_fn(model(x), TARGETS)
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < 0.7 * losses[0], losses


def test_bad_targets_and_config(model: YoloModel) -> None:
    preds = perfect_preds(model, TARGETS, 2)
    with pytest.raises(ModelError, match=r"shape \(2, 6\)"):
        GroundPlaneLoss(model)(preds, TARGETS[:, :6])
    with pytest.raises(ModelError, match="outside batch of 1"):
        GroundPlaneLoss(model)([p[:1] for p in preds], TARGETS)
    with pytest.raises(ConfigError, match="yaw_loss"):
        LossConfig(yaw_loss="sincos")
    with pytest.raises(ModelError, match="needs a GroundPlaneHead"):
        GroundPlaneLoss(build_model("n", HeadConfig(kind="detect2d")))
    assert LossConfig.from_dict(LossConfig(alpha=2.0).to_dict()) == LossConfig(alpha=2.0)


# ----------------------------------------------------------------------------- 2-D head
def test_ciou_identity_and_disjoint() -> None:
    b = torch.tensor([[1.0, 1.0, 2.0, 3.0]])
    assert bbox_ciou(b, b).item() == pytest.approx(1.0, abs=1e-6)
    far = torch.tensor([[10.0, 10.0, 2.0, 3.0]])
    assert bbox_ciou(b, far).item() < 0


def test_detect2d_loss_trains() -> None:
    torch.manual_seed(0)
    model = build_model("n", HeadConfig(kind="detect2d", nc=2))
    x = torch.rand(2, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    targets = torch.tensor([[0, 1, 0.5, 0.5, 0.4, 0.3], [1, 0, 0.3, 0.6, 0.2, 0.5]])
    loss_fn = Detect2DLoss(model)
    opt = torch.optim.SGD(model.parameters(), lr=0.01, momentum=0.9)
    losses = []
    for _ in range(8):
        total, parts = loss_fn(model(x), targets)
        assert set(parts) == {"box", "obj", "cls"} and parts["box"].item() > 0
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < losses[0], losses
