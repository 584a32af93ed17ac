"""End to end on the bundled sample: bags/sample images -> detector node (default model from
models/, default calibration beside it) -> PoseArray / JSON, scored against the sample's
truth.csv with the project's own evaluation (``rp.evaluation``: the renderer's visible truth
rule, Hungarian matching with one truth per detection, 2 m gate).

This checks the node path with the real model (frames in, states out, the bundled files found);
the model's accuracy is pinned by ``tests/test_accuracy_gate.py`` on the offline path, which
``test_live_vs_offline_eval`` proves equal to the node. Frames are fed in lock step (publish,
wait for the output) so no frame is dropped and the check is deterministic; only the first
``N_FRAMES`` frames are used to keep the test short on a CPU.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from roadside_msgs_py import VehicleStateArray
from roadside_perception.bag.reader import open_bag
from roadside_perception.evaluation.matching import Objects
from roadside_perception.evaluation.metrics import Frame, evaluate_frames, summarize
from roadside_perception.evaluation.offline import states_to_objects
from roadside_perception.evaluation.truth import exact_truth_frames
from roadside_perception.ros.detector_node import DetectorNode
from roadside_perception.ros.typesupport import message_class
from ros_helpers import RosHarness
from std_msgs.msg import String

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "bags" / "sample"
N_FRAMES = 30
GATE_M = 2.0            # as bag_tool eval's default match gate
MIN_RECALL = 0.8        # of the visible truth vehicles (frames >= 3), one truth per detection
MAX_MEDIAN_ERR_M = 0.5  # median centre error of the matches
MIN_PRECISION = 0.6


def _sample_paths() -> tuple[Path, Path]:
    """The committed sample's bag and truth.csv (missing = a broken checkout: a failure)."""
    assert (SAMPLE / "bag").is_dir() and (SAMPLE / "truth.csv").is_file(), (
        f"the committed sample run is missing under {SAMPLE}")
    return SAMPLE / "bag", SAMPLE / "truth.csv"


def score_states(arrays: list[VehicleStateArray], calibration: Any, truth_csv: Path
                 ) -> dict[str, Any]:
    """The node's states scored with the project's evaluation against the exact truth (the
    first 3 frames are don't-care: tracks need a few frames to confirm)."""
    stamps = [a.header.stamp_ns for a in arrays]
    truth = exact_truth_frames(truth_csv, stamps, calibration.grid)
    frames = [Frame(k, s, states_to_objects(a, calibration) if k >= 3 else Objects.empty(),
                    g if k >= 3 else Objects.empty())
              for k, (s, a, g) in enumerate(zip(stamps, arrays, truth, strict=True))]
    return summarize(evaluate_frames(frames, GATE_M), len(frames), GATE_M)


def test_sample_bag_positions_match_truth(ros: RosHarness) -> None:
    bag_path, truth_path = _sample_paths()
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
        assert ros.spin_until(lambda n=i + 1: len(states) >= n, timeout_s=30), f"frame {i}"
    assert all(pa.header.frame_id == "intersection" for pa in poses)
    arrays = [VehicleStateArray.from_json(s.data) for s in states]
    stamps = [a.header.stamp_ns for a in arrays]
    assert [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in poses] == stamps
    m = score_states(arrays, node.calibration, truth_path)
    n_truth = m["counts"]["tp"] + m["counts"]["fn"]
    assert n_truth > 50, f"only {n_truth} visible truth vehicles in the first frames"
    assert m["recall"] >= MIN_RECALL, f"recall {m['recall']:.2f} < {MIN_RECALL} ({m['counts']})"
    assert m["precision"] >= MIN_PRECISION, f"precision {m['precision']:.2f} ({m['counts']})"
    assert m["position_error_m"]["median"] <= MAX_MEDIAN_ERR_M, m["position_error_m"]
    assert arrays[-1].header.frame_id == "intersection"
    assert node.stats.snapshot().bad_frames == {}
