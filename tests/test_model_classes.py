"""Road-user class output of the ground-plane head: config, decode, loss, labels, dataset,
detector post-processing, and an overfit check that the class logits learn."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from roadside_perception.detector import class_nms, to_ground
from roadside_perception.errors import ConfigError, DatasetError, ModelError
from roadside_perception.geometry import GridBounds
from roadside_perception.ground_truth.labels import (
    format_labels,
    read_label_classes,
    read_label_file,
)
from roadside_perception.model.data import GroundPlaneDataset, collate, load_manifest
from roadside_perception.model.heads import (
    GROUND_PLANE_ANCHORS_M,
    ROAD_USER_ANCHORS_M,
    HeadConfig,
)
from roadside_perception.model.loss import GroundPlaneLoss
from roadside_perception.model.train import seed_everything
from roadside_perception.model.yolo import YoloModel, yolov5_arch
from roadside_perception.road_users import HEAD_CLASSES, class_index
from test_train_data import write_fake_dataset

K = len(HEAD_CLASSES)


def class_model(num_classes: int = K) -> YoloModel:
    seed_everything(0)
    return YoloModel(yolov5_arch("n"), HeadConfig(num_classes=num_classes))


def test_head_config_classes() -> None:
    assert HeadConfig().num_classes == 0 and HeadConfig().no == 6
    assert "num_classes" not in HeadConfig().to_dict()  # vehicle-only checkpoints unchanged
    assert HeadConfig().resolved_anchors == GROUND_PLANE_ANCHORS_M
    cfg = HeadConfig(num_classes=K)
    assert cfg.no == 6 + K and cfg.resolved_anchors == ROAD_USER_ANCHORS_M
    assert HeadConfig.from_dict(cfg.to_dict()) == cfg
    for bad in (-1, True, 2.0):
        with pytest.raises(ModelError, match="num_classes"):
            HeadConfig(num_classes=bad)  # type: ignore[arg-type]
    with pytest.raises(ModelError, match="only for the ground-plane head"):
        HeadConfig(kind="detect2d", num_classes=3)


def test_decode_appends_class_probabilities() -> None:
    model = class_model().eval()
    with torch.no_grad():
        dec = model.decode(model(torch.rand(2, 3, 64, 64)))
    assert dec.shape[-1] == 6 + K
    torch.testing.assert_close(dec[..., 6:].sum(-1), torch.ones(dec.shape[:2]))
    plain = class_model(0).eval()
    with torch.no_grad():
        assert plain.decode(plain(torch.rand(1, 3, 64, 64))).shape[-1] == 6


def _targets(rows: list[tuple[int, float, float, float, float, float, int]]) -> torch.Tensor:
    return torch.tensor([[b, i, x, y, w, ln, psi, c] for i, (b, x, y, w, ln, psi, c)
                         in enumerate(rows)], dtype=torch.float32)


def test_loss_class_term() -> None:
    model = class_model()
    preds = model(torch.rand(1, 3, 64, 64))
    loss = GroundPlaneLoss(model)
    ped = (0, 0.3, 0.4, 0.03, 0.03, 0.5, class_index("pedestrian"))
    car = (0, 0.7, 0.6, 0.09, 0.22, 0.25, class_index("car"))
    total, parts = loss(preds, _targets([ped, car]))
    assert parts["cls"] > 0.5  # about ln(6) for fresh logits
    # unlabelled rows (class -1): no class loss, same box losses
    _, unl = loss(preds, _targets([(*ped[:6], -1), (*car[:6], -1)]))
    assert unl["cls"] == 0 and unl["box"] == pytest.approx(float(parts["box"]))
    # 7-column targets (the paper's) still work
    _, seven = loss(preds, _targets([ped, car])[:, :7])
    assert seven["cls"] == 0 and seven["box"] == pytest.approx(float(parts["box"]))
    with pytest.raises(ModelError, match="class index 6"):
        loss(preds, _targets([(*car[:6], 6)]))
    # a pedestrian is assigned at all only with the road-user anchors
    plain = class_model(0)
    _, p_parts = GroundPlaneLoss(plain)(plain(torch.rand(1, 3, 64, 64)), _targets([ped])[:, :7])
    assert p_parts["pos"] == 0
    assert parts["pos"] > 0


@pytest.mark.slow  # ~10-20 s of CPU
def test_overfit_class_logits_learn() -> None:
    """Two images with a car, a pedestrian and a cyclist each; after a short fit the most
    confident prediction near each object has the object's class, with probability > 0.6."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny model: more threads only contend on a shared machine
    try:
        first_cls, last_cls, found = _overfit()
    finally:
        torch.set_num_threads(threads)
    assert last_cls < first_cls / 10, (first_cls, last_cls)
    for name, predicted, p_max in found:
        assert predicted == name and p_max > 0.6, (name, predicted, p_max)


def _overfit() -> tuple[float, float, list[tuple[str, str, float]]]:
    """Fit; returns (first class loss, last class loss, per object (true class, predicted
    class of the most confident prediction near it, its probability))."""
    seed_everything(1)
    model = YoloModel(yolov5_arch("n"), HeadConfig(num_classes=K))
    gen = torch.Generator().manual_seed(0)
    images = torch.rand(2, 3, 64, 64, generator=gen) * 0.2
    objects = [(0, 0.25, 0.3, 0.09, 0.22, 0.3, "car"), (0, 0.7, 0.7, 0.03, 0.03, 0.6,
                                                               "pedestrian"),
               (1, 0.3, 0.75, 0.035, 0.09, 0.8, "bicycle"), (1, 0.75, 0.3, 0.09, 0.22, 0.1,
                                                               "car")]
    for b, x, y, _, _, _, _ in objects:  # a bright blob where each object is
        u, v = int(x * 64), int(y * 64)
        images[b, :, v - 3:v + 3, u - 3:u + 3] = 1.0
    targets = _targets([(b, x, y, w, ln, psi, class_index(c))
                        for b, x, y, w, ln, psi, c in objects])
    loss = GroundPlaneLoss(model)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    model.train()
    first = None
    for _ in range(150):
        opt.zero_grad()
        total, parts = loss(model(images), targets)
        first = float(parts["cls"]) if first is None else first
        total.backward()
        opt.step()
    with torch.no_grad():  # train-mode BN: 150 steps do not settle the running statistics
        dec = model.decode(model(images)).numpy()
    found = []
    for b, x, y, _, _, _, name in objects:
        near = np.hypot(dec[b, :, 1] - x, dec[b, :, 2] - y) < 0.05
        best = np.flatnonzero(near)[np.argmax(dec[b, near, 0])]
        probs = dec[b, best, 6:]
        found.append((name, HEAD_CLASSES[int(np.argmax(probs))], float(probs.max())))
    return float(first), float(parts["cls"]), found


def test_label_files_with_classes(tmp_path: Path) -> None:
    rows = np.array([[0.5, 0.5, 0.1, 0.2, 0.3], [0.2, 0.2, 0.03, 0.03, 0.7]])
    path = tmp_path / "a.txt"
    path.write_text(format_labels(np.array([1, 100]), rows, ["car", "pedestrian"]))
    ids, labels = read_label_file(path)
    assert ids.tolist() == [1, 100] and labels.shape == (2, 5)
    assert read_label_classes(path).tolist() == [0, 5]
    path.write_text(format_labels(np.array([1]), rows[:1]))  # vehicle-only format
    assert read_label_classes(path).tolist() == [-1]
    path.write_text("1 0.5 0.5 0.1 0.2 0.3 horse\n")
    with pytest.raises(DatasetError, match=r"a.txt:1: .*object_class"):
        read_label_file(path)
    path.write_text("1 0.5 0.5 0.1 0.2 0.3 unknown\n")
    with pytest.raises(DatasetError, match="not a class of the road-user head"):
        read_label_classes(path)


def test_dataset_with_classes_gives_eight_column_targets(tmp_path: Path) -> None:
    root = write_fake_dataset(tmp_path / "ds", n_train=2, n_val=0)
    label = root / "labels" / "s1_r1_000000.txt"
    first = label.read_text().splitlines()
    label.write_text("".join(line + (" pedestrian\n" if i == 0 else "\n")
                             for i, line in enumerate(first)))
    manifest = load_manifest(root)
    plain = GroundPlaneDataset(manifest, ["train"], 64)
    assert plain.labels(0).shape[1] == 6
    ds = GroundPlaneDataset(manifest, ["train"], 64, with_classes=True)
    _, targets, _ = collate([ds[0], ds[1]])
    assert targets.shape[1] == 8
    assert targets[0, 7] == class_index("pedestrian")
    assert (targets[1:, 7] == -1).all()
    json.loads((root / "manifest.json").read_text())  # untouched


_GRID = GridBounds(-10.0, 10.0, -10.0, 10.0)


def row(x: float, y: float, w: float, ln: float, p: float, cls: str) -> np.ndarray:
    """One raw head row on ``_GRID`` (20 m size normalisation, yaw 0.5): a road user of class
    ``cls`` at (x, y) with score ``p`` and a one-hot class probability."""
    xy = _GRID.normalize(np.array([[x, y]]))[0]
    return np.concatenate([[p, xy[0], xy[1], w / 20, ln / 20, 0.5], np.eye(K)[class_index(cls)]])


def test_detector_postprocess_names_classes_and_keeps_a_group() -> None:
    grid = _GRID
    pred = np.array([row(0.0, 0.0, 1.8, 4.5, 0.9, "car"),
                     row(0.5, 0.2, 0.5, 0.5, 0.8, "pedestrian"),   # inside the car: dropped
                     row(5.0, 5.0, 0.5, 0.5, 0.7, "pedestrian"),
                     row(5.5, 5.0, 0.5, 0.5, 0.6, "pedestrian"),   # 0.5 m beside: kept
                     row(5.6, 5.1, 0.5, 0.5, 0.3, "pedestrian")])  # 0.14 m: a duplicate
    boxes = to_ground(pred, grid, 20.0, 0.25)
    assert boxes.shape == (5, 8)
    keep = class_nms(boxes, 1.0)
    assert [HEAD_CLASSES[int(boxes[k, 6])].value for k in keep] == ["car", "pedestrian",
                                                                     "pedestrian"]
    assert boxes[keep, 0].tolist() == pytest.approx([0.0, 5.0, 5.5])


def test_cross_category_keeps_the_more_confident_of_a_vehicle_and_a_vru_inside_it() -> None:
    """A VRU centre inside a vehicle footprint is one road user seen twice: "vehicle" (default)
    always drops the VRU, "score" keeps whichever is more confident; elsewhere nothing moves."""
    grid = _GRID
    pred = np.array([row(0.0, 0.0, 1.8, 4.5, 0.4, "car"),          # a faint car ...
                     row(0.6, 0.3, 0.5, 0.5, 0.8, "pedestrian"),   # ... on a clear pedestrian
                     row(6.0, 0.0, 1.8, 4.5, 0.9, "car"),          # a clear car ...
                     row(6.5, 0.2, 0.5, 0.5, 0.5, "pedestrian"),   # ... and a faint one in it
                     row(6.0, 5.0, 0.5, 0.5, 0.3, "pedestrian"),   # alone: kept by both
                     row(0.0, 6.0, 1.8, 4.5, 0.35, "car")])        # alone: kept by both
    boxes = to_ground(pred, grid, 20.0, 0.25)

    def kept(rule: str) -> list[tuple[str, float, float]]:
        return [(HEAD_CLASSES[int(boxes[k, 6])].value, round(float(boxes[k, 0]), 1),
                 round(float(boxes[k, 1]), 1)) for k in class_nms(boxes, 1.0,
                                                                  cross_category=rule)]

    assert kept("vehicle") == [("car", 6.0, 0.0), ("car", 0.0, 0.0), ("car", 0.0, 6.0),
                               ("pedestrian", 6.0, 5.0)]
    assert kept("score") == [("car", 6.0, 0.0), ("pedestrian", 0.6, 0.3), ("car", 0.0, 6.0),
                             ("pedestrian", 6.0, 5.0)]
    with pytest.raises(ConfigError, match="cross_category 'x'"):
        class_nms(boxes, 1.0, cross_category="x")


def test_train_option_builds_the_class_head(tmp_path: Path) -> None:
    from roadside_perception.cli.train import build_parser, config_from_options
    from roadside_perception.model.train import build_model

    argv = ["--data", str(tmp_path), "--weights", "scratch", "--road-user-classes", "--out",
            str(tmp_path / "run")]
    args = vars(build_parser().parse_args(argv))
    cfg = config_from_options(**args)
    assert cfg.road_user_classes is True
    model, _ = build_model(cfg, 20.0)
    assert model.head.num_classes == K
    assert model.head.cfg.resolved_anchors == ROAD_USER_ANCHORS_M
    plain = ["--data", str(tmp_path), "--out", str(tmp_path)]
    default = config_from_options(**vars(build_parser().parse_args(plain)))
    assert default.road_user_classes is False  # the paper's head stays the default


def test_vehicle_head_is_transferred_per_anchor_into_the_class_head(tmp_path: Path) -> None:
    """Fine-tuning the vehicle-only model into the class head keeps what its box rows learned:
    an anchor with a near source anchor predicts exactly the source's raw [p, x, y, w, l, psi];
    the person anchor (0.7 x 0.7 m, outside the ratio test of every car anchor) gets the
    objectness prior (no copied vehicle objectness; the 0.7 x 1.8 m two-wheeler anchor passes
    the test against 1.8 x 4.2 m, so it keeps it, as the assignment would train it);
    class logits start uniform. A checkpoint of another size_norm_m is refused by name."""
    from roadside_perception.cli.train import build_parser, config_from_options
    from roadside_perception.errors import WeightsError
    from roadside_perception.model.train import build_model
    from roadside_perception.model.weights import save_checkpoint, transfer_ground_plane_head

    seed_everything(3)
    src = YoloModel(yolov5_arch("n"), HeadConfig(size_norm_m=20.0)).eval()
    with torch.no_grad():  # a "trained" head: every row distinct
        for conv in src.head.m:
            conv.weight.normal_(0, 0.05)
            conv.bias.normal_(0, 1.0)
    ckpt = save_checkpoint(tmp_path / "vehicles.pt", src, imgsz=64, grid=None)
    argv = ["--data", str(tmp_path), "--weights", str(ckpt), "--road-user-classes", "--out",
            str(tmp_path / "run")]
    cfg = config_from_options(**vars(build_parser().parse_args(argv)))
    model, what = build_model(cfg, 20.0)
    model.eval()
    assert "transferred per anchor" in what and "8 from the nearest anchor, 1 new" in what
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        out_s, out_t = src(x), model(x)
    src_anchors, dst_anchors = GROUND_PLANE_ANCHORS_M, ROAD_USER_ANCHORS_M
    prior_p3 = model.head._objectness_prior(model.head.strides[0])
    for i in range(3):
        for a, (aw, al) in enumerate(dst_anchors[i]):
            j = min(range(3), key=lambda j: abs(np.log(aw / src_anchors[i][j][0]))
                    + abs(np.log(al / src_anchors[i][j][1])))
            got, ref = out_t[i][0, a], out_s[i][0, j]
            if i == 0 and a == 0:  # person 0.7 x 0.7: no car objectness
                assert torch.allclose(got[..., 0], torch.full_like(got[..., 0], prior_p3))
                assert torch.allclose(got[..., 1:6], ref[..., 1:6], atol=1e-5)
            else:
                assert torch.allclose(got[..., :6], ref[..., :6], atol=1e-5)
            assert torch.count_nonzero(got[..., 6:]) == 0  # uniform class logits
    bad = YoloModel(yolov5_arch("n"), HeadConfig(num_classes=K, size_norm_m=25.0))
    with pytest.raises(WeightsError, match="vehicles.pt.*size_norm_m"):
        transfer_ground_plane_head(bad, src.state_dict(), src.head_cfg, source=str(ckpt))


def test_detector_vru_threshold_and_radius(tmp_path: Path) -> None:
    """``vru_conf_threshold`` keeps VRU detections down to its score (vehicles keep
    ``conf_threshold``); ``vru_nms_radius_m`` sets the VRUs' NMS radius."""
    from roadside_perception.detector import GroundPlaneDetector
    from roadside_perception.errors import ConfigError
    from roadside_perception.model.weights import save_checkpoint

    grid = GridBounds(-10.0, 10.0, -10.0, 10.0)
    ckpt = save_checkpoint(tmp_path / "cls.pt", class_model().eval(), imgsz=64,
                           grid={"x_min_m": -10.0, "x_max_m": 10.0, "y_min_m": -10.0,
                                 "y_max_m": 10.0})
    probs = np.eye(K)

    def row(x: float, y: float, p: float, cls: str, w: float = 0.5, ln: float = 0.5
            ) -> np.ndarray:
        xy = grid.normalize(np.array([[x, y]]))[0]
        return np.concatenate([[p, xy[0], xy[1], w / 20, ln / 20, 0.5],
                               probs[class_index(cls)]])

    pred = np.array([[row(-5.0, -5.0, 0.15, "car", 1.8, 4.5), row(5.0, 5.0, 0.15, "pedestrian"),
                      row(0.0, 0.0, 0.6, "pedestrian"), row(0.4, 0.0, 0.5, "pedestrian"),
                      row(3.0, 0.0, 0.05, "pedestrian")]])

    def kept(**kw: float) -> list[tuple[str, float]]:
        det = GroundPlaneDetector(ckpt, backend="torch", conf_threshold=0.25, **kw)
        return [(d.object_class, round(d.x_m, 1)) for d in det.postprocess(pred)[0]]

    assert kept() == [("pedestrian", 0.0), ("pedestrian", 0.4)]
    assert kept(vru_conf_threshold=0.1) == [("pedestrian", 0.0), ("pedestrian", 0.4),
                                            ("pedestrian", 5.0)]   # not the weak car
    assert kept(vru_nms_radius_m=0.5) == [("pedestrian", 0.0)]
    # vru_merge: the kept pedestrian at the score-weighted mean of what it suppressed
    det = GroundPlaneDetector(ckpt, backend="torch", vru_nms_radius_m=0.5, vru_merge=True)
    (d,) = det.postprocess(pred)[0]
    assert (d.x_m, d.y_m, d.score) == pytest.approx(((0.6 * 0.0 + 0.5 * 0.4) / 1.1, 0.0, 0.6))
    det = GroundPlaneDetector(ckpt, backend="torch", vru_merge=True)  # nothing suppressed
    assert [v for d in det.postprocess(pred)[0] for v in (d.x_m, d.y_m)] == \
        pytest.approx([0.0, 0.0, 0.4, 0.0])
    with pytest.raises(ConfigError, match="vru_conf_threshold"):
        GroundPlaneDetector(ckpt, backend="torch", vru_conf_threshold=1.5)
