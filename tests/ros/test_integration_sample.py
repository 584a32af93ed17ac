"""End to end on the bundled sample: bags/sample images -> detector node (default model from
models/, default calibration beside it) -> PoseArray / JSON, compared with the sample's truth.csv.

Skips (with the reason) while models/ holds no model or bags/sample is absent. Frames are fed in
lock step (publish, wait for the output) so no frame is dropped and the check is deterministic;
only the first ``N_FRAMES`` frames are used to keep the test short on a CPU.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from roadside_msgs_py import VehicleStateArray
from roadside_perception.errors import ConfigError
from ros_helpers import RosHarness
from std_msgs.msg import String

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "bags" / "sample"
N_FRAMES = 30
GATE_M = 2.0            # as bag_tool eval's default match gate
MIN_RECALL = 0.8        # of visible truth vehicles matched within the gate (frames >= 3)
MAX_MEDIAN_ERR_M = 0.5  # median centre error of the matched ones (model card: ~0.3 m)
MIN_VISIBLE = 0.5       # truth rows with visible_fraction below are not required


def _sample_paths() -> tuple[Path, Path]:
    bag = SAMPLE / "bag" if (SAMPLE / "bag").is_dir() else SAMPLE
    truth = next((p for p in (SAMPLE / "truth.csv", SAMPLE.parent / "truth.csv") if p.is_file()),
                 None)
    if not bag.exists() or truth is None:
        pytest.skip(f"sample bag or truth.csv absent under {SAMPLE} (written by the synth tool)")
    return bag, truth


def _default_model() -> None:
    from roadside_perception.model_paths import resolve_calibration_path, resolve_model_path

    try:
        resolve_calibration_path("", resolve_model_path(""))
    except ConfigError as err:
        pytest.skip(f"no default model yet: {err}")


def _truth(path: Path, grid: object) -> dict[int, np.ndarray]:
    """Truth centres per stamp: in the FoV, visible enough and inside the model's grid."""
    rows: dict[int, list[tuple[float, float]]] = defaultdict(list)
    with path.open() as f:
        for r in csv.DictReader(f):
            x, y = float(r["x_m"]), float(r["y_m"])
            visible = float(r["visible_fraction"]) >= MIN_VISIBLE
            inside = grid.x_min_m <= x <= grid.x_max_m and grid.y_min_m <= y <= grid.y_max_m
            if r["in_fov"].lower() in ("1", "true") and visible and inside:
                rows[int(r["stamp_ns"])].append((float(r["x_m"]), float(r["y_m"])))
    return {k: np.asarray(v) for k, v in rows.items()}


def test_sample_bag_positions_match_truth(ros: RosHarness) -> None:
    bag_path, truth_path = _sample_paths()
    _default_model()
    from roadside_perception.bag.reader import open_bag
    from roadside_perception.ros.detector_node import DetectorNode
    from roadside_perception.ros.typesupport import message_class

    node = ros.add_node(DetectorNode(context=ros.ctx, namespace="camera", parameter_overrides=[
        Parameter("qos_reliability", value="reliable"), Parameter("qos_depth", value=5)]))
    poses = ros.collect(PoseArray, "/camera/vehicles")
    states = ros.collect(String, "/camera/vehicle_states")
    bag = open_bag(bag_path)
    topic = next(t for t, i in bag.topics().items() if i.msgtype.endswith("CompressedImage"))
    pub = ros.publisher(message_class(bag.topics()[topic].msgtype), "/camera/image_raw/compressed")
    ros.wait_matched(pub)
    for i, m in enumerate(bag.messages([topic], raw=True)):
        if i == N_FRAMES:
            break
        pub.publish(bytes(m.msg))
        assert ros.spin_until(lambda n=i + 1: len(poses) >= n, timeout_s=30), f"frame {i}"
    truth = _truth(truth_path, node.calibration.grid)
    errors, required = [], 0
    for k, pa in enumerate(poses):
        stamp = pa.header.stamp.sec * 10**9 + pa.header.stamp.nanosec
        assert pa.header.frame_id == "intersection"
        gt = truth.get(stamp, np.zeros((0, 2)))
        if k < 3 or len(gt) == 0:                 # tracks need a few frames to confirm
            continue
        xy = np.asarray([(p.position.x, p.position.y) for p in pa.poses]).reshape(-1, 2)
        required += len(gt)
        if len(xy):
            d = np.linalg.norm(gt[:, None] - xy[None], axis=-1).min(axis=1)
            errors += list(d[d <= GATE_M])
    assert required > 0, "no visible truth vehicles in the first frames"
    recall = len(errors) / required
    assert recall >= MIN_RECALL, f"recall {recall:.2f} < {MIN_RECALL} ({required} truth rows)"
    assert float(np.median(errors)) <= MAX_MEDIAN_ERR_M, f"median error {np.median(errors):.2f} m"
    last = VehicleStateArray.from_json(states[-1].data)
    assert last.header.frame_id == "intersection"
    assert node.stats.snapshot().bad_frames == {}
