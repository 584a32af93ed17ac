"""Pedestrians and cyclists with truth: the tracks file's class column, per-class scoring in
``bag_tool eval`` (vehicle figures unchanged), and the two-stage road-user boxes."""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import pytest
from roadside_msgs_py import Header, TrackStatus, VehicleState, VehicleStateArray
from roadside_perception.errors import GroundTruthError
from roadside_perception.evaluation.offline import EvalConfig, run_eval
from roadside_perception.evaluation.truth import exact_truth_frames, load_road_user_truth
from roadside_perception.geometry import wrap_angle
from roadside_perception.ground_lift import Box2D, GroundLifter, merge_riders
from roadside_perception.ground_truth.align import GroundTruthInterpolator
from roadside_perception.ground_truth.boxes2d import box_label, format_labels2d
from roadside_perception.ground_truth.tracks import load_uav_tracks, parse_column_map
from test_evaluation_offline import UAV_T0, _calibration, _write_bag

HEADER = "t_s,vehicle_id,x_m,y_m,yaw_rad,width_m,length_m,height_m"
WALK_MPS = 1.4


def _tracks(path: Path, with_vrus: bool) -> None:
    """The vehicles of test_evaluation_offline (1 East along y = 2, 2 South along x = 3) and,
    ``with_vrus``, a pedestrian (3) walking North along x = -6 and a cyclist (4) riding West
    along y = 10, with a class column."""
    head = HEADER + (",class" if with_vrus else "")
    lines = [head]
    for i in range(600):
        t = i / 60
        tail = ",car" if with_vrus else ""
        lines.append(f"{t:.6f},1,{-40 + 4 * t:.6f},2.0,0.0,1.8,4.5,1.5{tail}")
        lines.append(f"{t:.6f},2,3.0,{25 - 3 * t:.6f},{-math.pi / 2:.6f},2.0,5.0,1.6{tail}")
        if with_vrus:
            lines.append(f"{t:.6f},3,-6.0,{-5 + WALK_MPS * t:.6f},{math.pi / 2:.6f},0.5,0.3,"
                         "1.75,pedestrian")
            lines.append(f"{t:.6f},4,{15 - 4 * t:.6f},10.0,{math.pi:.6f},0.6,1.8,1.78,bicycle")
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture()
def runs(tmp_path: Path) -> dict[str, Path]:
    """Two run directories with the same bag: vehicles only / vehicles + pedestrian + cyclist."""
    out = {}
    for name, vrus in (("vehicles", False), ("road_users", True)):
        d = tmp_path / name / "s1_r5"
        d.mkdir(parents=True)
        _calibration(d / "calibration.yaml")
        _tracks(d / "uav_tracks.csv", vrus)
        (d / "run.json").write_text(f'{{"uav_t0_stamp_ns": {UAV_T0}}}')
        out[name] = d
    _write_bag(out["vehicles"] / "bag")
    shutil.copytree(out["vehicles"] / "bag", out["road_users"] / "bag")
    return out


class RoadUserPerception:
    """Predictions = the truth of ``run_dir`` (every track, smoothed), each class renamed by
    ``rename`` (a class -> the class reported; a missing class is not reported)."""

    def __init__(self, run_dir: Path, rename: dict[str, str]) -> None:
        t = load_road_user_truth(run_dir / "uav_tracks.csv")
        self.classes = {v: c or "car" for v, c in t.classes.items()}
        self.interp = GroundTruthInterpolator({**t.vehicles, **t.vrus}, UAV_T0)
        self.rename = rename

    def state(self, stamp_ns: int) -> VehicleStateArray:
        st = self.interp.states_at(stamp_ns)
        vs = []
        for k, v in enumerate(st.vehicle_id):
            cls = self.rename.get(self.classes[int(v)])
            if cls is None:
                continue
            vs.append(VehicleState(
                track_id=int(v) + 100, x_m=float(st.x_m[k]), y_m=float(st.y_m[k]),
                yaw_rad=float(wrap_angle(st.yaw_rad[k])), width_m=float(st.width_m[k]),
                length_m=float(st.length_m[k]), speed_mps=float(st.speed_mps[k]), vx_mps=0.0,
                vy_mps=0.0, yaw_rate_rps=0.0, score=0.9, pos_std_m=0.1, vel_std_mps=0.1, age=5,
                status=TrackStatus.CONFIRMED, object_class=cls))
        return VehicleStateArray(Header(stamp_ns, "intersection"), "test-site", "cam", tuple(vs))

    def process_batch(self, stamps: list[int], images: list[Any]) -> list[Any]:
        return [self.state(s) for s in stamps]


def _eval(run_dir: Path, out: Path, rename: dict[str, str]) -> dict[str, Any]:
    return run_eval(run_dir, out, perception=RoadUserPerception(run_dir, rename),
                    cfg=EvalConfig(figures=False))


VEHICLE_KEYS = ("frames", "counts", "precision", "recall", "position_error_m",
                "position_error_m_ungated", "yaw_error_deg", "speed_error_mps", "size_error_m",
                "id_switches", "per_vehicle", "near_fov_edge", "inside")
EXACT = {"car": "car", "pedestrian": "pedestrian", "bicycle": "bicycle"}


def test_tracks_class_column(tmp_path: Path, runs: dict[str, Path]) -> None:
    t = load_uav_tracks(runs["road_users"] / "uav_tracks.csv")
    assert t.classes == {1: "car", 2: "car", 3: "pedestrian", 4: "bicycle"}
    assert t.of_category("vru").ids == [3, 4] and t.of_category("vehicle").ids == [1, 2]
    plain = load_uav_tracks(runs["vehicles"] / "uav_tracks.csv")
    assert plain.classes == {1: None, 2: None} and plain.of_category("vehicle").ids == [1, 2]
    p = tmp_path / "bad.csv"
    p.write_text(HEADER + ",class\n0.0,1,0,0,0,1.8,4.5,1.5,car\n0.1,1,1,0,0,1.8,4.5,1.5,lorry\n")
    with pytest.raises(GroundTruthError, match=r"bad.csv:3: column 'class'.*'lorry'"):
        load_uav_tracks(p)
    p.write_text(HEADER + ",class\n0.0,1,0,0,0,1.8,4.5,1.5,car\n0.1,1,1,0,0,1.8,4.5,1.5,bus\n")
    with pytest.raises(GroundTruthError, match=r"bad.csv:3: vehicle '1' class 'bus' differs "
                                               r"from its class 'car' at line 2"):
        load_uav_tracks(p)
    assert parse_column_map("class=kind").object_class == "kind"
    assert parse_column_map("class=").object_class is None          # never read
    p.write_text("t_s,vehicle_id,x_m,y_m,yaw_rad,width_m,length_m,kind\n0,1,0,0,0,1,1,bicycle\n")
    assert load_uav_tracks(p).classes == {1: None}                  # 'class' column absent
    from roadside_perception.ground_truth.tracks import TrackFormat
    fmt = TrackFormat(columns=parse_column_map("class=kind"))
    assert load_uav_tracks(p, fmt).classes == {1: "bicycle"}


def test_vehicle_figures_are_unchanged_by_vru_truth(runs: dict[str, Path],
                                                    tmp_path: Path) -> None:
    """The same vehicle predictions score exactly the same against a run with and without
    pedestrian / cyclist truth; the VRUs get their own figures."""
    base = _eval(runs["vehicles"], tmp_path / "a", EXACT)
    m = _eval(runs["road_users"], tmp_path / "b", EXACT)
    for key in VEHICLE_KEYS:
        assert m[key] == base[key], key
    assert "road_users" not in base
    ru = m["road_users"]
    assert ru["gate_m"] == 1.0 and set(ru["classes"]) == {"pedestrian", "bicycle", "vru"}
    ped, bike, vru = (ru["classes"][k] for k in ("pedestrian", "bicycle", "vru"))
    assert ped["truth_tracks"] == 1 and bike["truth_tracks"] == 1 and vru["truth_tracks"] == 2
    assert ped["recall"] == 1.0 and ped["precision"] == 1.0 and ped["counts"]["tp"] > 30
    assert ped["speed_error_mps"]["median"] == pytest.approx(0.0, abs=1e-6)
    assert ped["position_error_m"]["max"] == pytest.approx(0.0, abs=1e-6)
    assert bike["recall"] == 1.0 and vru["counts"]["tp"] == ped["counts"]["tp"] + \
        bike["counts"]["tp"]
    assert ru["vehicle_false_positives"] == 0 == ru["vehicle_false_positives_on_vrus"]
    report = (tmp_path / "b" / "report.md").read_text()
    assert "## Pedestrians and cyclists" in report and "| pedestrian (1 tracks) | 1.000 |" \
        in report


def test_vrus_reported_as_cars_are_vehicle_false_positives(runs: dict[str, Path],
                                                           tmp_path: Path) -> None:
    """A vehicle-only model: pedestrian and cyclist become cars; the vehicle precision falls,
    every such false positive lies on a VRU, and the VRU recall is 0."""
    m = _eval(runs["road_users"], tmp_path / "b",
              {"car": "car", "pedestrian": "car", "bicycle": "car"})
    ru = m["road_users"]
    assert m["recall"] == 1.0 and m["precision"] < 0.8
    assert ru["vehicle_false_positives"] == m["counts"]["fp"] > 30
    assert ru["vehicle_false_positives_on_vrus"] == ru["vehicle_false_positives"]
    assert ru["classes"]["pedestrian"]["recall"] == 0.0
    assert ru["classes"]["pedestrian"]["precision"] is None        # no pedestrian predicted
    # a cyclist reported as a pedestrian: a VRU hit, a bicycle miss, a pedestrian FP
    m = _eval(runs["road_users"], tmp_path / "c", {**EXACT, "bicycle": "pedestrian"})
    c = m["road_users"]["classes"]
    assert c["vru"]["recall"] == 1.0 and c["bicycle"]["recall"] == 0.0
    assert c["pedestrian"]["precision"] < 1.0 and c["pedestrian"]["recall"] == 1.0


def test_exact_truth_leaves_vrus_out(tmp_path: Path) -> None:
    p = tmp_path / "truth.csv"
    cols = "frame,stamp_ns,vehicle_id,class,x_m,y_m,yaw_rad,width_m,length_m,height_m," \
           "speed_mps,vx_mps,vy_mps,yaw_rate_rps,in_fov,visible_fraction"
    p.write_text(cols + "\n0,5,1,sedan,1,2,0,1.8,4.5,1.5,3,3,0,0,1,1\n"
                 "0,5,200,pedestrian,4,2,0,0.5,0.3,1.75,1.2,1.2,0,0,1,1\n"
                 "0,5,150,bicycle,6,2,0,0.6,1.8,1.78,4,4,0,0,1,1\n")
    (obj,) = exact_truth_frames(p, [5])
    assert obj.ids.tolist() == [1]


def test_merge_riders_keeps_one_box_per_cyclist() -> None:
    bike = Box2D(100, 200, 140, 260, 0.6, "bicycle")
    rider = Box2D(105, 150, 135, 240, 0.9, "pedestrian")        # feet on the bike
    walker = Box2D(150, 190, 170, 258, 0.8, "pedestrian")       # beside it, feet on the ground
    behind = Box2D(110, 180, 130, 258, 0.7, "pedestrian")       # over the bike, feet at ground
    car = Box2D(300, 200, 400, 280, 0.9, "car")
    out = merge_riders([car, rider, bike, walker, behind])
    assert out == [car, bike._replace(score=0.9), walker, behind]
    assert merge_riders([walker, car]) == [walker, car]
    assert box_label("pedestrian", 0.3) == "pedestrian" and box_label("sedan", 4.5) == "car"
    assert box_label(None, 9.0) == "truck" and box_label("bicycle", 1.8) == "bicycle"
    text = format_labels2d([[0, 0, 10, 20], [5, 5, 9, 9]], [0.3, 4.5], 100, 100,
                           ["pedestrian", "car"])
    assert [ln.split()[0] for ln in text.splitlines()] == ["0", "2"]   # COCO person, car


def test_lifter_puts_vru_boxes_on_the_ground(runs: dict[str, Path]) -> None:
    from roadside_perception.calibration import load_calibration

    cal = load_calibration(runs["vehicles"] / "calibration.yaml")
    lifter = GroundLifter(cal)
    dets = lifter.lift(1, [Box2D(300, 200, 310, 240, 0.8, "pedestrian"),
                           Box2D(330, 200, 350, 240, 0.7, "bicycle"),
                           Box2D(360, 200, 400, 240, 0.6, "dog")])
    assert [(d.object_class, d.width_m, d.length_m) for d in dets] == \
        [("pedestrian", 0.5, 0.5), ("bicycle", 0.6, 1.8)]
    assert lifter.dropped["unknown_label"] == 1


# ------------------------------------------------------------------- evaluate_model per class
def _class_dataset(root: Path) -> list[list[tuple[float, float, float, float, float, str]]]:
    """Three test images, each with a car, a pedestrian and a cyclist (class tokens); the gray
    level of an image is its index. Returns the truth per image."""
    import json

    import cv2
    import numpy as np
    from roadside_perception.geometry import GridBounds
    from roadside_perception.ground_truth.labels import encode_labels, format_labels

    grid = GridBounds(-24.0, 40.0, -24.0, 40.0)
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    truth, entries = [], []
    for k in range(3):
        objs = [(-10.0 + k, 5.0, 1.8, 4.5, 0.0, "car"),
                (4.0, 10.0 + k, 0.5, 0.3, 1.5, "pedestrian"),
                (12.0, -3.0 - k, 0.6, 1.8, 3.0, "bicycle")]
        a = np.array([o[:5] for o in objs])
        lab = encode_labels(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], grid)
        name = f"s1_r5_{k:06d}"
        cv2.imwrite(str(root / "images" / f"{name}.jpg"), np.full((24, 32, 3), 40 * k + 20,
                                                                   np.uint8))
        (root / "labels" / f"{name}.txt").write_text(
            format_labels(np.array([1, 200, 150]), lab, [o[5] for o in objs]))
        entries.append({"file": f"images/{name}.jpg", "label": f"labels/{name}.txt",
                        "scenario": 1, "run": 5, "frame": k, "stamp_ns": k, "n_labels": 3,
                        "split": "test_in"})
        truth.append(objs)
    (root / "manifest.json").write_text(json.dumps(
        {"format": "roadside-gp-dataset", "version": 1, "calibration": {},
         "grid": grid.to_dict(), "size_norm_m": 20.0, "yaw_encoding": "paper",
         "images": entries, "splits": {}, "drops": {}}))
    return truth


class ClassDetector:
    """Each image's truth, every class renamed by ``rename`` (missing: not reported)."""

    def __init__(self, truth: list[list[Any]], rename: dict[str, str]) -> None:
        self.truth, self.rename = truth, rename

    def detect(self, images: list[Any], color: str = "bgr") -> list[list[Any]]:
        from roadside_perception.detection import Detection

        out = []
        for img in images:
            objs = self.truth[int(round((float(img.mean()) - 20) / 40))]
            out.append([Detection(x, y, w, ln, yaw, 0.9, object_class=self.rename[c])
                        for x, y, w, ln, yaw, c in objs if c in self.rename])
        return out


def test_evaluate_model_per_class(tmp_path: Path) -> None:
    from roadside_perception.evaluation.detection import evaluate_detections, format_markdown

    truth = _class_dataset(tmp_path / "ds")
    r = evaluate_detections(ClassDetector(truth, EXACT), tmp_path / "ds")
    assert r.overall.n_labels == 3 and r.overall.recall == 1.0 == r.overall.precision
    assert set(r.per_class) == {"pedestrian", "bicycle", "vru"}
    assert r.per_class["pedestrian"].recall == 1.0 and r.per_class["vru"].n_labels == 6
    assert r.per_class["bicycle"].position_error_m["max"] == pytest.approx(0.0, abs=1e-4)
    assert r.vehicle_detections_on_vrus == 0
    # a vehicle-only detector: the same vehicle recall, phantom cars on every VRU
    r = evaluate_detections(ClassDetector(truth, {c: "car" for c in EXACT}), tmp_path / "ds")
    assert r.overall.recall == 1.0 and r.overall.precision == pytest.approx(1 / 3)
    assert r.vehicle_detections_on_vrus == 6
    assert r.per_class["pedestrian"].recall == 0.0 and r.per_class["pedestrian"].precision \
        is None
    # vehicles only detected: the vehicle figures do not see the VRU labels
    r = evaluate_detections(ClassDetector(truth, {"car": "car"}), tmp_path / "ds")
    assert r.overall.recall == 1.0 == r.overall.precision
    text = format_markdown(r)
    assert "## Pedestrians and cyclists" in text and "| pedestrian | 3 | 3 |" in text
    assert r.to_dict()["per_class"]["vru"]["n_labels"] == 6
