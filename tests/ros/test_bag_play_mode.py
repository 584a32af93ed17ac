"""bag_tool play --mode: the sample bag played into a detector node of the chosen mode in the
player's process, on a real rclpy graph (the outputs are collected by another node).

Each mode plays the committed sample (bags/sample, 6 s at 10 Hz) at rate 1, so the detector
keeps the newest frame and skips what it cannot process in time (how many depends on the
machine's load: live behaviour). The check is therefore exact rather than a score: every state
array it published equals the mode's pipeline, loaded by the node's own loader, run offline on
the frames it took. The accuracy of each mode on the sample is gated by
test_integration_sample.py / test_integration_two_stage.py.
"""

from __future__ import annotations

import io
import logging
from pathlib import Path

import numpy as np
import pytest
from roadside_msgs_py import VehicleStateArray
from roadside_perception.cli.bag_tool import build_parser, run
from roadside_perception.errors import ConfigError
from roadside_perception.ros.bag_play import run_play
from roadside_perception.ros.play_detector import (
    COMPRESSED,
    RAW,
    PlayDetector,
    detector_placement,
    pick_image_topic,
)
from ros_helpers import BackgroundRun, RosHarness
from std_msgs.msg import String
from test_integration_sample import SAMPLE, _sample_paths, score_states


def test_detector_is_placed_in_the_image_topic_namespace() -> None:
    assert detector_placement("/camera/image_raw/compressed", COMPRESSED) == (
        "/camera", ["-r", "image_raw/compressed:=/camera/image_raw/compressed",
                    "-r", "image_raw:=~/unused/image_raw"])
    # another name: remapped onto the node's input, the namespace is the topic's parent
    assert detector_placement("/site/cam_north/frames", RAW) == (
        "/site/cam_north", ["-r", "image_raw:=/site/cam_north/frames",
                            "-r", "image_raw/compressed:=~/unused/image_raw/compressed"])
    assert detector_placement("/image_raw", RAW)[0] == "/"


def test_image_topic_choice() -> None:
    played = {"/cam/image_raw": ("/cam/image_raw", RAW),
              "/cam/image_raw/compressed": ("/renamed/compressed", COMPRESSED),
              "/cam/camera_info": ("/cam/camera_info", "sensor_msgs/msg/CameraInfo")}
    with pytest.raises(ConfigError, match="2 image topics.*--image-topic"):
        pick_image_topic(played)
    # by the bag's name or by the published (remapped) name
    assert pick_image_topic(played, "/cam/image_raw/compressed") == ("/renamed/compressed",
                                                                    COMPRESSED)
    assert pick_image_topic(played, "/renamed/compressed")[0] == "/renamed/compressed"
    with pytest.raises(ConfigError, match="CameraInfo; expected"):
        pick_image_topic(played, "/cam/camera_info")
    with pytest.raises(ConfigError, match="'/nope' is not among the played topics"):
        pick_image_topic(played, "/nope")
    with pytest.raises(ConfigError, match="needs an image topic"):
        pick_image_topic({"/note": ("/note", "std_msgs/msg/String")})


def test_detector_options_without_mode_are_refused(capsys) -> None:
    args = vars(build_parser().parse_args(["play", str(SAMPLE / "bag"), "--model", "m.pt"]))
    assert run(**args) == 1
    assert "--model configure the detector of --mode" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="play --mode 'three_stage'"):
        PlayDetector("three_stage", bag=SAMPLE / "bag")


@pytest.mark.slow   # a live replay: 6 s of bag per mode
@pytest.mark.parametrize(("mode", "clock_hz", "model"), [
    ("one_stage", None, "default.pt"), ("two_stage", 40.0, "coco_yolov5n.pt")])
def test_play_runs_the_detector_in_the_chosen_mode(ros: RosHarness, mode: str,
                                                   clock_hz: float | None, model: str) -> None:
    bag, truth = _sample_paths()
    states = ros.collect(String, "/camera/vehicle_states")
    out = io.StringIO()
    companion = PlayDetector(mode, bag=bag, use_sim_time=clock_hz is not None, out=out)
    player = BackgroundRun(run_play, bag, clock_hz=clock_hz, wait_for_subscribers_s=10,
                        companion=companion, progress=io.StringIO())
    try:
        assert ros.spin_until(player.done, timeout_s=300), "play did not finish"
        ros.spin_until(lambda: False, timeout_s=0.5)     # the last outputs in flight
    finally:
        player.stop()
    assert player.result == [0], out.getvalue()
    r = companion.report                 # the node is destroyed with the player
    assert r["node"] == "/camera/detector" and r["outputs"] == "/camera/vehicle_states"
    assert r["input"] == "/camera/image_raw/compressed"
    assert companion.node.perception.mode == mode and Path(r["model_path"]).name == model
    assert Path(r["calibration_path"]) == SAMPLE / "calibration.yaml"  # beside the bag
    assert r["use_sim_time"] is (clock_hz is not None)
    snap = r["stats"]
    assert snap.bad_frames == {}
    # with --clock the node's clock is bag time: no stamp/clock mismatch; without it, wall time
    assert (snap.stamp_clock_mismatch == 0) is (clock_hz is not None)
    summary = out.getvalue().splitlines()[-1]
    assert summary.startswith(f"play: detector received {snap.frames_received} frames, "
                              f"processed {snap.frames_processed}"), out.getvalue()
    arrays = [VehicleStateArray.from_json(s.data) for s in states]
    assert len(arrays) == snap.frames_processed >= 1, (len(arrays), snap)
    assert snap.frames_received == snap.frames_processed + snap.frames_dropped_stale
    from roadside_perception.bag.reader import open_bag
    from roadside_perception.image_decode import compressed_msg_to_bgr
    from roadside_perception.ros.conversions import stamp_to_ns
    from roadside_perception.ros.detector_node import load_perception
    from roadside_perception.ros.params import DetectorConfig

    reader = open_bag(bag)
    topic = next(t for t, i in reader.topics().items() if i.msgtype == COMPRESSED)
    images = {stamp_to_ns(m.msg.header.stamp): m.msg for m in reader.messages([topic])}
    assert [a.header.stamp_ns for a in arrays] == sorted(a.header.stamp_ns for a in arrays)
    assert {a.header.stamp_ns for a in arrays} <= set(images)  # the image stamps, unchanged
    # the live outputs are exactly the mode's pipeline (the node's own loader) run offline on
    # the frames the detector took, whatever it had to skip under the machine's load
    perception, calibration, _ = load_perception(
        DetectorConfig(mode=mode, calibration=str(SAMPLE / "calibration.yaml")), "check",
        logging.getLogger("test"))
    assert perception.mode == mode
    for a in arrays:
        ref = perception.process(a.header.stamp_ns, compressed_msg_to_bgr(  # as the node decodes
            images[a.header.stamp_ns], min_long_side_px=perception.jpeg_min_long_side_px))
        assert [v.track_id for v in a.vehicles] == [v.track_id for v in ref.vehicles]
        assert np.allclose([(v.x_m, v.y_m, v.yaw_rad, v.speed_mps) for v in a.vehicles],
                           [(v.x_m, v.y_m, v.yaw_rad, v.speed_mps) for v in ref.vehicles],
                           atol=1e-4), a.header.stamp_ns
        assert a.header.frame_id == "intersection" and a.site_id == calibration.site_id
    if len(arrays) > 3:         # the first frames are don't-care (tracks confirm after 3 hits)
        m = score_states(arrays, calibration, truth)
        print(f"play --mode {mode}: {len(arrays)} frames processed, recall "
              f"{m['recall']:.3f}, median {m['position_error_m']['median']} m")
