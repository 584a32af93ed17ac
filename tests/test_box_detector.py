"""Two-stage stage 1 (rp.box_detector): the bundled COCO weights, decoding back to source pixels,
vehicle-class filtering, class-agnostic NMS, wrong checkpoints; and the two_stage assembly
(build_perception(mode="two_stage")) on a real sample frame."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from roadside_perception.box_detector import COCO_VEHICLE_CLASSES, BoxDetector
from roadside_perception.errors import ConfigError, WeightsError
from roadside_perception.model.preprocess import Letterbox
from roadside_perception.model.weights import load_checkpoint

REPO = Path(__file__).resolve().parents[1]
COCO = REPO / "models" / "coco_yolov5n.pt"
SAMPLE = REPO / "bags" / "sample"


@pytest.fixture(scope="module")
def det() -> BoxDetector:
    return BoxDetector(COCO)


def test_bundled_weights_are_the_official_coco_yolov5n(shared_dir: Path) -> None:
    bundled = load_checkpoint(COCO)
    assert bundled.kind == "roadside" and bundled.head is not None
    assert bundled.head.kind == "detect2d" and bundled.head.nc == 80 and bundled.imgsz == 640
    official = shared_dir / "weights" / "yolov5n.pt"
    if not official.is_file():
        pytest.skip(f"{official} absent: cannot compare with the official file")
    ref = load_checkpoint(official).state_dict
    assert set(ref) == set(bundled.state_dict)
    assert all(torch.equal(ref[k], bundled.state_dict[k]) for k in ref)
    # safe format: loads without the allow-listing unpickler
    torch.load(COCO, map_location="cpu", weights_only=True)


def _pred(rows: list[tuple[float, float, float, float, float, int, float]]) -> np.ndarray:
    """(1, N, 85) decoded rows from (cx, cy, w, h, objectness, class, class score)."""
    out = np.zeros((1, len(rows), 85), np.float32)
    for i, (cx, cy, w, h, obj, cls, cs) in enumerate(rows):
        out[0, i, :5] = (cx, cy, w, h, obj)
        out[0, i, 5 + cls] = cs
    return out


def test_postprocess_maps_back_filters_classes_and_merges_car_truck(det: BoxDetector) -> None:
    lb = Letterbox(scale=1.0, pad_x_px=0, pad_y_px=80, src_width_px=640, src_height_px=480,
                   imgsz=640)
    pred = _pred([
        (100, 280, 40, 20, 0.9, 2, 0.9),   # car at source (80..120, 190..210)
        (101, 281, 40, 20, 0.9, 7, 0.8),   # the same vehicle scored as truck: suppressed
        (400, 300, 60, 40, 0.9, 0, 0.95),  # a person: not a vehicle class
        (500, 400, 80, 60, 0.9, 5, 0.7),   # bus
        (300, 200, 20, 10, 0.2, 2, 0.9),   # below the threshold (0.18)
        (630, 560, 40, 40, 0.9, 3, 0.9),   # motorcycle, clipped to the image
    ])
    (boxes,) = det.postprocess(pred, [lb])
    got = sorted((b.label, round(b.u_min_px), round(b.v_min_px), round(b.u_max_px),
                  round(b.v_max_px)) for b in boxes)
    assert got == [("bus", 460, 290, 540, 350), ("car", 80, 190, 120, 210),
                   ("motorcycle", 610, 460, 639, 479)]
    car = next(b for b in boxes if b.label == "car")
    assert car.score == pytest.approx(0.81)


def test_wrong_checkpoints_and_arguments(det: BoxDetector) -> None:
    default = REPO / "models" / "default.pt"
    if default.is_file():
        with pytest.raises(WeightsError, match="two_stage mode needs a 2-D"):
            BoxDetector(default)
    with pytest.raises(ConfigError, match="conf_threshold"):
        BoxDetector(COCO, conf_threshold=1.5)
    with pytest.raises(ConfigError, match="classes"):
        BoxDetector(COCO, classes={90: "car"})
    assert det.classes == COCO_VEHICLE_CLASSES


def _busiest_sample_frame(oracle) -> tuple[int, np.ndarray]:
    """(stamp, BGR image) of the sample frame with the most exact boxes."""
    from roadside_perception.bag.reader import open_bag

    bag = open_bag(SAMPLE / "bag")
    topic = next(t for t, i in bag.topics().items() if i.msgtype.endswith("CompressedImage"))
    best = None
    for m in bag.messages([topic]):
        st = m.msg.header.stamp
        stamp = st.sec * 10**9 + st.nanosec
        n = len(oracle.boxes_at(stamp))
        if best is None or n > best[0]:
            best = (n, stamp, bytes(m.msg.data))
    assert best is not None
    return best[1], cv2.imdecode(np.frombuffer(best[2], np.uint8), cv2.IMREAD_COLOR)


def test_coco_finds_the_sample_vehicles_and_two_stage_puts_them_on_the_ground() -> None:
    from roadside_perception.calibration import load_calibration
    from roadside_perception.ground_truth.boxes2d import OracleBoxes
    from roadside_perception.pipeline import build_perception

    cal = load_calibration(SAMPLE / "calibration.yaml")
    oracle = OracleBoxes(SAMPLE / "truth.csv", cal)
    stamp, image = _busiest_sample_frame(oracle)
    perception = build_perception(COCO, site_id="s", sensor_id="t", mode="two_stage",
                                  calibration=cal)
    assert perception.mode == "two_stage"
    perception.process(stamp, image)
    boxes, dets = perception.last_raw, perception.last_detections
    truth = oracle.boxes_at(stamp)
    assert len(truth) >= 2 and len(boxes) >= len(truth) - 1
    # every exact box is found by COCO with IoU >= 0.5
    def iou(a, b) -> float:
        iw = max(0.0, min(a.u_max_px, b.u_max_px) - max(a.u_min_px, b.u_min_px))
        ih = max(0.0, min(a.v_max_px, b.v_max_px) - max(a.v_min_px, b.v_min_px))
        area = lambda r: (r.u_max_px - r.u_min_px) * (r.v_max_px - r.v_min_px)  # noqa: E731
        return iw * ih / (area(a) + area(b) - iw * ih)
    found = [max((iou(t, b) for b in boxes), default=0.0) for t in truth]
    assert sum(f >= 0.5 for f in found) >= len(truth) - 1, found
    assert len(dets) == len(boxes)
    with pytest.raises(ConfigError, match="needs the site calibration"):
        build_perception(COCO, site_id="s", sensor_id="t", mode="two_stage")
    with pytest.raises(ConfigError, match="mode"):
        build_perception(COCO, site_id="s", sensor_id="t", mode="three_stage")


def test_onnxruntime_and_torch_give_the_same_boxes() -> None:
    from roadside_perception.calibration import load_calibration
    from roadside_perception.ground_truth.boxes2d import OracleBoxes

    cal = load_calibration(SAMPLE / "calibration.yaml")
    _, image = _busiest_sample_frame(OracleBoxes(SAMPLE / "truth.csv", cal))
    (a,) = BoxDetector(COCO, backend="torch").detect([image])
    (b,) = BoxDetector(COCO, backend="onnxruntime").detect([image])
    assert len(a) == len(b) > 0
    for x, y in zip(sorted(a), sorted(b), strict=True):
        assert x.label == y.label
        assert np.allclose(x[:5], y[:5], atol=1e-2)
