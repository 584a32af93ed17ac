"""The node's own start-up path with real components: a tiny random-init checkpoint as the
model, the calibration found beside it, rp.pipeline.Perception + rp.tracking.Tracker.

Checks the plumbing (outputs, stamps, frame, diagnostics, debug overlay through the real
calibration), not accuracy: the weights are random.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from roadside_msgs_py import VehicleStateArray
from roadside_perception.geometry import GridBounds
from roadside_perception.model.weights import save_checkpoint
from roadside_perception.model.yolo import build_model
from roadside_perception.ros.detector_node import DetectorNode
from roadside_perception.ros.diagnostics import values_of
from ros_helpers import RosHarness, calibration_doc, compressed_msg
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String

GRID = GridBounds(-32.0, 32.0, -32.0, 32.0)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("models")
    torch.manual_seed(0)
    save_checkpoint(d / "default.pt", build_model("n").eval(), imgsz=64, grid=GRID)
    (d / "default.calibration.yaml").write_text(yaml.safe_dump(calibration_doc("tiny-site")))
    return d


def test_node_loads_model_and_calibration_beside_it(ros: RosHarness, model_dir: Path) -> None:
    node = ros.add_node(DetectorNode(context=ros.ctx, namespace="camera", parameter_overrides=[
        Parameter("model_path", value=str(model_dir / "default.pt")),
        Parameter("num_threads", value=1), Parameter("conf_threshold", value=0.0),
        Parameter("publish_debug_image", value=True), Parameter("qos_reliability",
                                                                value="reliable"),
        Parameter("diagnostics_period_s", value=0.2)]))
    assert node._info["calibration_path"] == str(model_dir / "default.calibration.yaml")
    poses = ros.collect(PoseArray, "/camera/vehicles")
    states = ros.collect(String, "/camera/vehicle_states")
    debug = ros.collect(Image, "/camera/debug_image")
    diags = ros.collect(DiagnosticArray, "/diagnostics")
    pub = ros.publisher(CompressedImage, "/camera/image_raw/compressed")
    ros.wait_matched(pub)
    assert ros.spin_until(lambda: ros.probe.count_publishers("/camera/debug_image") == 1)
    rng = np.random.default_rng(0)
    for i in range(3):
        frame = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
        pub.publish(compressed_msg(frame, 1_000_000_000 + i * 100_000_000))
        assert ros.spin_until(lambda n=i + 1: len(poses) >= n, timeout_s=20), f"frame {i}"
    assert [p.header.stamp.nanosec for p in poses] == [0, 100_000_000, 200_000_000]
    assert {p.header.frame_id for p in poses} == {"intersection"}
    assert ros.spin_until(lambda: len(states) == 3)
    for pose_array, state_msg in zip(poses, states, strict=True):
        parsed = VehicleStateArray.from_json(state_msg.data)
        assert (parsed.site_id, parsed.sensor_id) == ("tiny-site", "camera/detector")
        assert parsed.header.stamp_ns % 10**9 == pose_array.header.stamp.nanosec
        assert len(parsed.vehicles) == len(pose_array.poses)
    assert ros.spin_until(lambda: debug and diags)
    assert (debug[-1].width, debug[-1].height) == (640, 480)
    values = values_of(diags[-1].status[0])
    assert values["model_path"] == str(model_dir / "default.pt")
    assert values["calibration_loaded"] == "true"


def test_detectors_serves_several_cameras_in_one_process(ros: RosHarness, model_dir: Path,
                                                         tmp_path: Path) -> None:
    """`ros2 run roadside_perception detectors --namespaces a b` (composition): a real process,
    one node per namespace with its own parameters from a params file, each answering its own
    camera with the image's stamp and its own sensor id."""
    import os
    import subprocess
    import sys

    params = tmp_path / "cameras.yaml"
    params.write_text(yaml.safe_dump({
        f"/{ns}/detector": {"ros__parameters": {
            "model_path": str(model_dir / "default.pt"), "num_threads": 1,
            "conf_threshold": 0.0, "sensor_id": f"{ns}-cam"}} for ns in ("north", "south")}))
    poses = {ns: ros.collect(PoseArray, f"/{ns}/vehicles") for ns in ("north", "south")}
    states = {ns: ros.collect(String, f"/{ns}/vehicle_states") for ns in ("north", "south")}
    pubs = {ns: ros.publisher(CompressedImage, f"/{ns}/image_raw/compressed")
            for ns in ("north", "south")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "roadside_perception.ros.multi_detector", "--namespaces",
         "north", "south", "--ros-args", "--params-file", str(params)],
        env=os.environ.copy(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for pub in pubs.values():
            ros.wait_matched(pub, timeout_s=60)
        frame = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
        for k, (ns, pub) in enumerate(pubs.items()):
            pub.publish(compressed_msg(frame, 5_000_000_000 + k))
            assert ros.spin_until(lambda ns=ns: poses[ns] and states[ns], timeout_s=30), ns
        for k, ns in enumerate(("north", "south")):
            assert [p.header.stamp.nanosec for p in poses[ns]] == [k]
            assert VehicleStateArray.from_json(states[ns][0].data).sensor_id == f"{ns}-cam"
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out


@pytest.mark.parametrize("executor", ["events", "single_threaded"])
def test_detector_process_runs_on_either_executor(ros: RosHarness, model_dir: Path,
                                                  executor: str) -> None:
    """`ros2 run roadside_perception detector -p executor:=...`: a real process answers frames
    with their stamps and publishes /diagnostics (its timer), then stops cleanly on SIGTERM."""
    import os
    import subprocess
    import sys

    poses = ros.collect(PoseArray, "/cam/vehicles")
    diags = ros.collect(DiagnosticArray, "/diagnostics")
    pub = ros.publisher(CompressedImage, "/cam/image_raw/compressed")
    proc = subprocess.Popen(
        [sys.executable, "-m", "roadside_perception.ros.detector_node", "--ros-args",
         "-r", "__ns:=/cam", "-p", f"model_path:={model_dir / 'default.pt'}",
         "-p", "num_threads:=1", "-p", f"executor:={executor}",
         "-p", "diagnostics_period_s:=0.2"],
        env=os.environ.copy(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        ros.wait_matched(pub, timeout_s=60)
        frame = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
        for k in range(3):
            pub.publish(compressed_msg(frame, 7_000_000_000 + k * 100_000_000))
            assert ros.spin_until(lambda k=k: len(poses) == k + 1, timeout_s=30), k
        assert [p.header.stamp.nanosec for p in poses] == [0, 100_000_000, 200_000_000]
        assert ros.spin_until(lambda: any(s.name.startswith("/cam/") for d in diags
                                          for s in d.status), timeout_s=10)
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out


def test_detector_refuses_an_unknown_executor(model_dir: Path) -> None:
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "roadside_perception.ros.detector_node", "--ros-args",
         "-p", f"model_path:={model_dir / 'default.pt'}", "-p", "executor:=multi"],
        capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "parameter 'executor' = 'multi' is invalid; expected one of ['events', " \
           "'single_threaded']" in proc.stderr


def test_detectors_refuses_repeated_namespaces() -> None:
    from roadside_perception.ros.multi_detector import main

    assert main(["detectors", "--namespaces", "a", "a"]) == 1
