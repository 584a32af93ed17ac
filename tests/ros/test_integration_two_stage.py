"""End to end, mode two_stage: bags/sample images -> detector node with ``mode:=two_stage`` (the
bundled COCO 2-D weights ``models/coco_yolov5n.pt``, the sample's site calibration, nothing
trained for the site) -> PoseArray / JSON on a real rclpy graph, compared with the sample's
truth.csv, exactly like the one_stage test (tests/ros/test_integration_sample.py).

Thresholds: measured on these 30 frames with the shipped weights: recall 0.667 within 2 m (54
truth rows), median error 0.636 m with the ray correction (offline on all 60 frames: recall 0.83).
The floors leave room for float noise, not for a broken geometry: the uncorrected bottom-centre
puts most vehicles > 2 m off (bag_tool eval on the sample: recall 0.03).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from roadside_msgs_py import VehicleStateArray
from ros_helpers import RosHarness
from std_msgs.msg import String
from test_integration_sample import N_FRAMES, SAMPLE, _sample_paths, score_states

REPO = Path(__file__).resolve().parents[2]
COCO = REPO / "models" / "coco_yolov5n.pt"
MIN_RECALL = 0.6
MAX_MEDIAN_ERR_M = 0.8


def test_two_stage_on_the_sample_bag(ros: RosHarness) -> None:
    bag_path, truth_path = _sample_paths()
    if not COCO.is_file():
        pytest.fail(f"{COCO} is missing: the day-one 2-D weights ship with the repository")
    from roadside_perception.bag.reader import open_bag
    from roadside_perception.ros.detector_node import DetectorNode
    from roadside_perception.ros.typesupport import message_class

    node = ros.add_node(DetectorNode(context=ros.ctx, namespace="camera", parameter_overrides=[
        Parameter("mode", value="two_stage"),
        Parameter("calibration", value=str(SAMPLE / "calibration.yaml")),
        Parameter("qos_reliability", value="reliable"), Parameter("qos_depth", value=5)]))
    assert node.perception.mode == "two_stage"
    assert Path(node._info["model_path"]).name == "coco_yolov5n.pt"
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
        assert ros.spin_until(lambda n=i + 1: len(states) >= n, timeout_s=60), f"frame {i}"
    assert all(pa.header.frame_id == "intersection" for pa in poses)
    arrays = [VehicleStateArray.from_json(s.data) for s in states]
    m = score_states(arrays, node.calibration, truth_path)   # as the one-stage sample test
    n_truth = m["counts"]["tp"] + m["counts"]["fn"]
    assert n_truth > 0, "no visible truth vehicles in the first frames"
    print(f"two_stage sample: recall {m['recall']:.3f} ({n_truth} truth), median error "
          f"{m['position_error_m']['median']:.3f} m")
    assert m["recall"] >= MIN_RECALL, f"recall {m['recall']:.2f} < {MIN_RECALL} ({m['counts']})"
    assert m["position_error_m"]["median"] <= MAX_MEDIAN_ERR_M, m["position_error_m"]
    last = VehicleStateArray.from_json(states[-1].data)
    assert last.header.frame_id == "intersection" and last.vehicles
    assert all(v.width_m > 0 and v.length_m > 0 for v in last.vehicles)
    assert node.stats.snapshot().bad_frames == {}


def test_two_stage_without_a_calibration_exits_with_one_line(ros: RosHarness) -> None:
    from roadside_perception.errors import ConfigError
    from roadside_perception.ros.detector_node import DetectorNode

    with pytest.raises(ConfigError, match="no calibration was found beside the model"):
        DetectorNode(context=ros.ctx, namespace="cam2", parameter_overrides=[
            Parameter("mode", value="two_stage")])
    with pytest.raises(ConfigError, match="parameter 'mode'"):
        DetectorNode(context=ros.ctx, namespace="cam3", parameter_overrides=[
            Parameter("mode", value="three_stage")])
