"""Detector node on a real in-process rclpy graph, with a fake Perception injected.

publisher -> node -> subscribers: PoseArray / JSON / MarkerArray / debug image carry the
image's stamp and the configured frame; bad frames are counted per reason and skipped; stale
frames are dropped (newest wins); /diagnostics reports it all.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from roadside_msgs_py import VehicleStateArray
from roadside_perception.errors import ConfigError
from roadside_perception.ros.conversions import make_header, stamp_to_ns
from roadside_perception.ros.detector_node import DetectorNode
from roadside_perception.ros.diagnostics import values_of
from ros_helpers import FakePerception, RosHarness, bgr_frame, compressed_msg, image_msg
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

RELIABLE_INPUT = [Parameter("qos_reliability", value="reliable"),
                  Parameter("qos_depth", value=10)]


def make_node(ros: RosHarness, perception: FakePerception, *params: Parameter,
              namespace: str = "cam0") -> DetectorNode:
    node = DetectorNode(perception=perception, context=ros.ctx, namespace=namespace,
                        parameter_overrides=list(params))
    return ros.add_node(node)


class Outputs:
    def __init__(self, ros: RosHarness, ns: str = "/cam0") -> None:
        self.poses = ros.collect(PoseArray, f"{ns}/vehicles")
        self.json = ros.collect(String, f"{ns}/vehicle_states")
        self.markers = ros.collect(MarkerArray, f"{ns}/vehicle_markers")


def test_raw_image_to_all_outputs_with_image_stamp(ros: RosHarness, fake_perception) -> None:
    node = make_node(ros, fake_perception, *RELIABLE_INPUT, Parameter("frame_id", value="site_F"))
    out = Outputs(ros)
    pub = ros.publisher(Image, "/cam0/image_raw")
    ros.wait_matched(pub)
    stamp_ns = 1_700_000_000_123_456_789
    pub.publish(image_msg(bgr_frame(7, 2, 40), stamp_ns, encoding="rgb8", pad=4))
    assert ros.spin_until(lambda: out.poses and out.json and out.markers)
    poses = out.poses[0]
    assert (stamp_to_ns(poses.header.stamp), poses.header.frame_id) == (stamp_ns, "site_F")
    assert [(p.position.x, p.position.y) for p in poses.poses] == [(8.0, 40.0), (9.0, 40.0)]
    assert math.isclose(poses.poses[0].orientation.z, math.sin(0.25))
    states = VehicleStateArray.from_json(out.json[0].data)
    assert states.header.stamp_ns == stamp_ns and len(states.vehicles) == 2
    markers = out.markers[0].markers
    assert {m.header.frame_id for m in markers} == {"site_F"}
    assert {stamp_to_ns(m.header.stamp) for m in markers} == {stamp_ns}
    kinds = sorted((m.ns, m.type) for m in markers)
    assert kinds == sorted([("footprint", Marker.LINE_STRIP), ("id", Marker.TEXT_VIEW_FACING),
                            ("velocity", Marker.ARROW)] * 2)
    assert fake_perception.calls == [(stamp_ns, (24, 32, 3))]
    # the worker counts a frame right after publishing it: wait rather than race it
    assert ros.spin_until(lambda: node.stats.snapshot(report=False).frames_processed == 1)


def test_compressed_jpeg_input_and_cube_markers(ros: RosHarness, fake_perception) -> None:
    make_node(ros, fake_perception, *RELIABLE_INPUT, Parameter("marker_style", value="cube"))
    out = Outputs(ros)
    pub = ros.publisher(CompressedImage, "/cam0/image_raw/compressed")
    ros.wait_matched(pub)
    frame = bgr_frame(50, 1, 60)
    frame[:] = frame[0, 0]
    pub.publish(compressed_msg(frame, 42))
    assert ros.spin_until(lambda: out.poses and out.markers)
    assert stamp_to_ns(out.poses[0].header.stamp) == 42
    assert abs(out.poses[0].poses[0].position.x - 51.0) <= 3      # JPEG: blue ~ 50
    cubes = [m for m in out.markers[0].markers if m.type == Marker.CUBE]
    assert len(cubes) == 1 and (cubes[0].scale.x, cubes[0].scale.y) == (4.5, 1.8)


def test_deleteall_only_when_a_track_vanishes(ros: RosHarness, fake_perception) -> None:
    node = make_node(ros, fake_perception, *RELIABLE_INPUT)
    out = Outputs(ros)
    pub = ros.publisher(Image, "/cam0/image_raw")
    ros.wait_matched(pub)
    for i, n in enumerate([2, 1, 1, 3]):          # 2 tracks, 1, 1, 3
        pub.publish(image_msg(bgr_frame(0, n, 0), 100 + i))
        assert ros.spin_until(lambda n=i + 1: len(out.markers) >= n), f"frame {i}"
    deleteall = [any(m.action == Marker.DELETEALL for m in a.markers) for a in out.markers]
    assert deleteall == [False, True, False, False]
    assert out.markers[1].markers[0].action == Marker.DELETEALL      # first, then re-adds
    assert ros.spin_until(lambda: node.stats.snapshot(report=False).frames_processed == 4)


def test_warm_up_before_subscribing_publishes_nothing(ros: RosHarness) -> None:
    """The node warms perception up once at start (its own output messages built from the
    result, never published); the first real frame then goes out as usual, without a DELETEALL
    for the warm-up's vehicles (the markers are built with a spare builder)."""

    class Warming(FakePerception):
        def __init__(self) -> None:
            super().__init__()
            self.warm_ups: list[tuple[int, int]] = []

        def warm_up(self, image_shape: tuple[int, int]) -> VehicleStateArray:
            self.warm_ups.append(tuple(image_shape))
            return self.process(7, np.full((*image_shape, 3), 192, np.uint8))  # ids 1-3

    perception = Warming()
    out = Outputs(ros)
    node = make_node(ros, perception, *RELIABLE_INPUT)
    assert perception.warm_ups == [(480, 640)]     # no calibration injected: the default size
    assert perception.calls == [(7, (480, 640, 3))]
    pub = ros.publisher(Image, "/cam0/image_raw")
    ros.wait_matched(pub)
    ros.spin_until(lambda: False, timeout_s=0.3)
    assert not (out.poses or out.json or out.markers)
    pub.publish(image_msg(bgr_frame(0, 1, 0), 100))     # one vehicle, id 1
    assert ros.spin_until(lambda: out.poses and out.markers)
    assert [stamp_to_ns(m.header.stamp) for m in out.poses] == [100]
    assert not any(m.action == Marker.DELETEALL for m in out.markers[0].markers)
    assert ros.spin_until(lambda: node.stats.snapshot(report=False).frames_processed == 1)


def test_bad_frames_counted_per_reason_and_node_keeps_publishing(ros: RosHarness,
                                                                 fake_perception) -> None:
    node = make_node(ros, fake_perception, *RELIABLE_INPUT,
                     Parameter("diagnostics_period_s", value=0.2))
    out = Outputs(ros)
    diags = ros.collect(DiagnosticArray, "/diagnostics")
    raw = ros.publisher(Image, "/cam0/image_raw")
    comp = ros.publisher(CompressedImage, "/cam0/image_raw/compressed")
    ros.wait_matched(raw)
    ros.wait_matched(comp)
    good = image_msg(bgr_frame(3, 1, 4), 10)
    bad_step = image_msg(bgr_frame(3, 1, 4), 11)
    bad_step.step = 10
    bad_length = image_msg(bgr_frame(3, 1, 4), 12)
    bad_length.data = bytes(bad_length.data)[:-1]
    unknown = image_msg(bgr_frame(3, 1, 4), 13)
    unknown.encoding = "bayer_rggb8"
    jpeg = bytes(compressed_msg(bgr_frame(3, 1, 4), 14).data)
    corrupt = CompressedImage(header=make_header(14, "c"), format="jpeg", data=jpeg[:-100])
    cases = [(raw, Image(header=make_header(9, "c"), encoding="bgr8"), "zero_size"),
             (raw, bad_step, "bad_step"), (raw, bad_length, "data_length"),
             (raw, unknown, "unknown_encoding"), (comp, corrupt, "corrupt_compressed")]
    for pub, msg, reason in cases:
        pub.publish(msg)
        assert ros.spin_until(lambda r=reason: node.stats.snapshot().bad_frames.get(r) == 1), (
            f"{reason} not counted: {node.stats.snapshot().bad_frames}")
    assert out.poses == []
    raw.publish(good)
    assert ros.spin_until(lambda: len(out.poses) == 1)
    assert stamp_to_ns(out.poses[0].header.stamp) == 10

    def reported() -> dict[str, str]:
        return values_of(diags[-1].status[0]) if diags else {}

    assert ros.spin_until(lambda: reported().get("frames_processed") == "1")
    values = reported()
    for _, _, reason in cases:
        assert values[f"bad_frames.{reason}"] == "1"
    assert values["bad_frames"] == "5" and values["model_loaded"] == "true"


def test_stale_frames_are_dropped_newest_wins(ros: RosHarness) -> None:
    slow = FakePerception(delay_s=0.15)
    node = make_node(ros, slow, *RELIABLE_INPUT)
    out = Outputs(ros)
    pub = ros.publisher(Image, "/cam0/image_raw")
    ros.wait_matched(pub)
    for i in range(12):
        pub.publish(image_msg(bgr_frame(i, 1, 0), 1000 + i))
        ros.executor.spin_once(timeout_sec=0.01)
    last_stamp = 1011
    assert ros.spin_until(lambda: out.poses and
                          stamp_to_ns(out.poses[-1].header.stamp) == last_stamp, timeout_s=5.0)
    # the worker counts a frame right after publishing it: wait for the counts to settle
    ros.spin_until(lambda: (lambda t: t.frames_processed + t.frames_dropped_stale == 12)(
        node.stats.snapshot(report=False)))
    s = node.stats.snapshot()
    assert s.frames_received == 12
    assert s.frames_dropped_stale >= 5, s
    assert s.frames_processed + s.frames_dropped_stale == 12
    stamps = [stamp_to_ns(p.header.stamp) for p in out.poses]
    assert stamps == sorted(stamps) and len(stamps) == s.frames_processed


def test_debug_image_published_with_camera_header(ros: RosHarness, fake_perception) -> None:
    make_node(ros, fake_perception, *RELIABLE_INPUT,
              Parameter("publish_debug_image", value=True))
    debug = ros.collect(Image, "/cam0/debug_image")
    pub = ros.publisher(Image, "/cam0/image_raw")
    ros.wait_matched(pub)
    assert ros.spin_until(lambda: ros.probe.count_publishers("/cam0/debug_image") == 1)
    pub.publish(image_msg(bgr_frame(1, 1, 1), 77, frame_id="cam_optical"))
    assert ros.spin_until(lambda: debug)
    msg = debug[0]
    assert (msg.width, msg.height, msg.encoding) == (32, 24, "bgr8")
    assert (stamp_to_ns(msg.header.stamp), msg.header.frame_id) == (77, "cam_optical")


@pytest.mark.parametrize(("params", "shape"), [
    ((), (12, 16, 3)),                                                    # reduced: 1/2
    ((Parameter("reduced_decode", value=False),), (24, 32, 3)),            # switched off
    ((Parameter("publish_debug_image", value=True),), (24, 32, 3)),        # overlay: full
])
def test_jpeg_decoded_at_the_perceptions_scale(ros: RosHarness, params: tuple[Parameter, ...],
                                               shape: tuple[int, int, int]) -> None:
    """A perception with ``jpeg_min_long_side_px`` (one_stage: the model's imgsz) gets JPEG
    frames decoded at libjpeg's reduced scale (rp.image_decode.jpeg_scale_factor), unless the
    node decodes at full size for its debug overlay or ``reduced_decode`` is false."""
    perception = FakePerception()
    perception.jpeg_min_long_side_px = 16  # 32 x 24 frames -> 1/2
    make_node(ros, perception, *RELIABLE_INPUT, *params)
    out = Outputs(ros)
    pub = ros.publisher(CompressedImage, "/cam0/image_raw/compressed")
    ros.wait_matched(pub)
    pub.publish(compressed_msg(bgr_frame(50, 1, 60), 42))
    assert ros.spin_until(lambda: out.poses)
    assert perception.calls == [(42, shape)]


def test_two_cameras_in_two_namespaces(ros: RosHarness) -> None:
    a, b = FakePerception(), FakePerception()
    make_node(ros, a, *RELIABLE_INPUT, namespace="north")
    make_node(ros, b, *RELIABLE_INPUT, namespace="south")
    north, south = Outputs(ros, "/north"), Outputs(ros, "/south")
    pub = ros.publisher(Image, "/south/image_raw")
    ros.wait_matched(pub)
    pub.publish(image_msg(bgr_frame(1, 1, 1), 5))
    assert ros.spin_until(lambda: south.poses)
    ros.spin_until(lambda: False, timeout_s=0.2)
    assert north.poses == [] and a.calls == [] and len(b.calls) == 1


@pytest.mark.parametrize(("param", "match"), [
    (Parameter("qos_reliability", value="sometimes"), r"'qos_reliability' = 'sometimes'"),
    (Parameter("qos_depth", value=0), r"'qos_depth' = 0 is invalid; expected an integer >= 1"),
    (Parameter("conf_threshold", value=1.5), r"'conf_threshold' = 1.5"),
    (Parameter("conf_threshold", value="high"), r"'conf_threshold' = 'high' has type str"),
    (Parameter("marker_style", value="blob"), r"'marker_style' = 'blob'"),
    (Parameter("expected_size", value="640x480"), r"'expected_size' = '640x480'"),
    (Parameter("max_image_pixels", value=0), r"'max_image_pixels' = 0"),
    (Parameter("flow_prior_save_period_s", value=-1.0), r"'flow_prior_save_period_s' = -1.0"),
])
def test_invalid_parameters_raise_config_error(ros: RosHarness, fake_perception,
                                               param: Parameter, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        DetectorNode(perception=fake_perception, context=ros.ctx, parameter_overrides=[param])


def test_integer_accepted_for_float_parameter(ros: RosHarness, fake_perception) -> None:
    node = make_node(ros, fake_perception, Parameter("conf_threshold", value=1))
    assert node.config.conf_threshold == 1.0 and isinstance(node.config.conf_threshold, float)


def _handled(node: DetectorNode) -> int:
    """Frames the worker is done with (processed or rejected)."""
    s = node.stats.snapshot(report=False)
    return s.frames_processed + s.bad_frames_total


def _run_node(*ros_args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "roadside_perception.ros.detector_node", "--ros-args",
           *ros_args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)


def test_missing_model_exits_nonzero_with_clear_message(tmp_path) -> None:
    missing = tmp_path / "nope.pt"
    proc = _run_node("-p", f"model_path:={missing}")
    assert proc.returncode == 1, proc.stderr
    assert f"parameter 'model_path' = '{missing}': no such file" in proc.stderr


def test_missing_calibration_exits_nonzero(tmp_path) -> None:
    model = tmp_path / "m.pt"
    model.write_bytes(b"not used")
    proc = _run_node("-p", f"model_path:={model}")
    assert proc.returncode == 1, proc.stderr
    assert "no calibration was found beside the model" in proc.stderr
    assert "m.calibration.yaml" in proc.stderr


def test_bad_parameter_exits_nonzero() -> None:
    proc = _run_node("-p", "qos_depth:=0")
    assert proc.returncode == 1
    assert "'qos_depth' = 0 is invalid" in proc.stderr


def test_repeated_stamp_dropped_and_time_jump_back_resets(ros: RosHarness,
                                                          fake_perception) -> None:
    node = make_node(ros, fake_perception, *RELIABLE_INPUT)
    out = Outputs(ros)
    pub = ros.publisher(Image, "/cam0/image_raw")
    ros.wait_matched(pub)
    for i, stamp in enumerate([500, 500, 400]):        # repeat, then a bag loop
        pub.publish(image_msg(bgr_frame(1, 1, 1), stamp))
        assert ros.spin_until(lambda n=i + 1: _handled(node) == n)
    assert ros.spin_until(lambda: len(out.poses) == 2)
    assert [stamp_to_ns(p.header.stamp) for p in out.poses] == [500, 400]
    assert node.stats.snapshot().bad_frames == {"repeated_stamp": 1}
    assert fake_perception.resets == 1


class _Flaky(FakePerception):
    """Raises a non-project exception (a bug) on chosen stamps, else behaves."""

    def __init__(self, fail_on: set[int]) -> None:
        super().__init__()
        self.fail_on = fail_on

    def process(self, stamp_ns: int, image_bgr):
        if stamp_ns in self.fail_on:
            raise ZeroDivisionError("simulated bug in perception")
        return super().process(stamp_ns, image_bgr)


def _site_calibration(tmp_path):
    import yaml
    from roadside_perception.calibration import load_calibration
    from ros_helpers import calibration_doc

    path = tmp_path / "site.yaml"
    path.write_text(yaml.safe_dump(calibration_doc()))
    return load_calibration(path)


def test_hostile_frames_never_stop_the_node(ros: RosHarness, tmp_path) -> None:
    """Bomb headers, a wrong-size frame and a perception bug: each is counted by reason and the
    good frame published after it is still answered; /diagnostics is ERROR after the bug."""
    from roadside_perception.fuzzing import jpeg_header_bomb, png_header_bomb

    perception = _Flaky(fail_on={31})
    node = DetectorNode(perception=perception, calibration=_site_calibration(tmp_path),
                        context=ros.ctx, namespace="cam0",
                        parameter_overrides=[*RELIABLE_INPUT,
                                             Parameter("diagnostics_period_s", value=0.2)])
    ros.add_node(node)
    out = Outputs(ros)
    diags = ros.collect(DiagnosticArray, "/diagnostics")
    comp = ros.publisher(CompressedImage, "/cam0/image_raw/compressed")
    raw = ros.publisher(Image, "/cam0/image_raw")
    ros.wait_matched(comp)
    ros.wait_matched(raw)
    cases = [
        (comp, CompressedImage(header=make_header(11, "c"), format="png",
                               data=png_header_bomb(100_000, 100_000)), "too_large"),
        (comp, CompressedImage(header=make_header(21, "c"), format="jpeg",
                               data=jpeg_header_bomb(30_000, 30_000)), "too_large"),
        (comp, compressed_msg(bgr_frame(1, 1, 1), 41), "size_mismatch"),     # 32 x 24
        (raw, image_msg(bgr_frame(1, 1, 1), 51), "size_mismatch"),
        (comp, compressed_msg(bgr_frame(2, 1, 2, height=480, width=640), 31), "internal_error"),
    ]
    for i, (pub, msg, reason) in enumerate(cases):
        pub.publish(msg)
        assert ros.spin_until(lambda n=i + 1: _handled(node) == 2 * n - 1), (
            f"{reason} not handled: {node.stats.snapshot(report=False)}")
        assert node.stats.snapshot(report=False).bad_frames.get(reason)
        good_stamp = 1000 + i
        comp.publish(compressed_msg(bgr_frame(3, 1, 4, height=480, width=640), good_stamp))
        assert ros.spin_until(lambda s=good_stamp: out.poses and
                              stamp_to_ns(out.poses[-1].header.stamp) == s), (
            f"good frame after {reason} not answered")
    assert node.stats.snapshot(report=False).bad_frames == {"too_large": 2, "size_mismatch": 2,
                                                 "internal_error": 1}
    assert node._worker.is_alive()
    assert ros.spin_until(lambda: diags and values_of(diags[-1].status[0]).get(
        "bad_frames.internal_error") == "1")
    assert any(d.status[0].level == DiagnosticStatus.ERROR and "internal error"
               in d.status[0].message for d in diags), [d.status[0].message for d in diags]


def test_expected_size_any_admits_other_sizes(ros: RosHarness, fake_perception,
                                              tmp_path) -> None:
    node = DetectorNode(perception=fake_perception, calibration=_site_calibration(tmp_path),
                        context=ros.ctx, namespace="cam0",
                        parameter_overrides=[*RELIABLE_INPUT,
                                             Parameter("expected_size", value="any"),
                                             Parameter("max_image_pixels", value=32 * 24)])
    ros.add_node(node)
    out = Outputs(ros)
    comp = ros.publisher(CompressedImage, "/cam0/image_raw/compressed")
    ros.wait_matched(comp)
    comp.publish(compressed_msg(bgr_frame(1, 1, 1), 5))                    # 32 x 24: admitted
    assert ros.spin_until(lambda: out.poses)
    comp.publish(compressed_msg(bgr_frame(1, 1, 1, height=25), 6))         # one row too many
    assert ros.spin_until(lambda: node.stats.snapshot().bad_frames == {"too_large": 1})


class _PixelDetector:
    """Ground-plane detections from pixel (0, 0): one vehicle at x = blue m, y = red m."""

    def detect(self, images):
        from roadside_perception.detection import Detection

        out = []
        for im in images:
            b, _, r = (float(c) for c in im[0, 0])
            out.append([Detection(b, r, 1.8, 4.5, 0.0, 0.9)])
        return out


def test_smoothing_lag_publishes_delayed_smoothed_states(ros: RosHarness) -> None:
    """smoothing_lag_s: the real tracker + fixed-lag RTS on vehicle_states_smoothed."""
    from roadside_perception.pipeline import Perception
    from roadside_perception.tracking import Tracker

    perception = Perception(_PixelDetector(), Tracker(), "test-site", "cam0")
    node = make_node(ros, perception, *RELIABLE_INPUT,
                     Parameter("smoothing_lag_s", value=0.3))
    out = Outputs(ros)
    smoothed = ros.collect(String, "/cam0/vehicle_states_smoothed")
    pub = ros.publisher(Image, "/cam0/image_raw")
    ros.wait_matched(pub)
    t0, step = 1_700_000_000_000_000_000, 100_000_000
    for i in range(20):  # 10 m/s east: 1 m (one blue level) per 0.1 s frame
        pub.publish(image_msg(bgr_frame(10 + i, 1, 5), t0 + i * step))
        assert ros.spin_until(lambda n=i + 1: _handled(node) == n)
    assert ros.spin_until(lambda: len(out.json) == 20 and len(smoothed) >= 14, timeout_s=30.0)
    arrays = [VehicleStateArray.from_json(m.data) for m in smoothed]
    stamps = [a.header.stamp_ns for a in arrays]
    assert stamps == sorted(stamps) and stamps[-1] <= t0 + 19 * step - 300_000_000
    late = [v for a in arrays[-5:] for v in a.vehicles]
    assert late and all(abs(v.speed_mps - 10.0) < 1.0 for v in late)
    assert all(a.sensor_id == "cam0" for a in arrays)


def test_flow_prior_file_is_loaded_at_start_and_saved_at_shutdown(ros: RosHarness,
                                                                   tmp_path) -> None:
    """flow_prior_file: a restarted node starts with the flow the previous one saved (its
    newborn moves with the lane at once) and writes what it learned on top at shutdown."""
    from roadside_perception.pipeline import Perception
    from roadside_perception.tracking import Tracker
    from roadside_perception.tracking.flow import FlowPrior, load_flow, save_flow

    path = tmp_path / "site.flow.json"
    before = Tracker()
    assert before.flow is not None
    for _ in range(4):  # a lane driving east at 10 m/s, entering the view at x = 10 m
        before.flow.add(np.array([10.0, 5.0]), np.array([10.0, 0.0]))
    save_flow(before.flow, path)
    tracker = Tracker()
    perception = Perception(_PixelDetector(), tracker, "test-site", "cam0")
    node = DetectorNode(perception=perception, context=ros.ctx, namespace="cam0",
                        parameter_overrides=[*RELIABLE_INPUT,
                                             Parameter("flow_prior_file", value=str(path))])
    ros.executor.add_node(node)
    assert tracker.flow is not None and len(tracker.flow) == 4  # loaded before any frame
    out = Outputs(ros)
    pub = ros.publisher(Image, "/cam0/image_raw")
    ros.wait_matched(pub)
    t0, step = 1_700_000_000_000_000_000, 100_000_000
    for i in range(15):  # 10 m/s east from x = 10 m: 1.4 s, a second of it learned
        pub.publish(image_msg(bgr_frame(10 + i, 1, 5), t0 + i * step))
        assert ros.spin_until(lambda n=i + 1: _handled(node) == n)
    assert ros.spin_until(lambda: len(out.json) == 15)
    ros.executor.remove_node(node)
    node.destroy_node()
    saved = FlowPrior(3.0, 3, 50, 1.0, 0.5)
    load_flow(saved, path)
    assert len(saved) == 5  # the 4 loaded + the vehicle of this run
    mean, _ = saved.prior(np.array([10.0, 5.0]), 0.0)
    assert abs(mean[0] - 10.0) < 0.5 and abs(mean[1]) < 0.5
    assert [p.name for p in tmp_path.iterdir()] == ["site.flow.json"]


def test_a_flow_prior_file_it_cannot_use_is_a_warning_not_a_stop(ros: RosHarness,
                                                                 tmp_path) -> None:
    from roadside_perception.pipeline import Perception
    from roadside_perception.tracking import Tracker

    path = tmp_path / "broken.json"
    path.write_text("{not json")
    tracker = Tracker()
    node = make_node(ros, Perception(_PixelDetector(), tracker, "test-site", "cam0"),
                     *RELIABLE_INPUT, Parameter("flow_prior_file", value=str(path)))
    assert tracker.flow is not None and len(tracker.flow) == 0
    assert node.save_flow_prior()  # the unusable file is replaced by a valid one
    assert '"format": "roadside_perception/flow_prior"' in path.read_text()


def test_flow_prior_is_saved_periodically_while_running(ros: RosHarness, tmp_path) -> None:
    """flow_prior_save_period_s: the processing thread writes the file between frames, so a
    node that is killed keeps what it learned up to the last period."""
    from roadside_perception.pipeline import Perception
    from roadside_perception.tracking import Tracker
    from roadside_perception.tracking.flow import FlowPrior, load_flow

    path = tmp_path / "site.flow.json"
    node = make_node(ros, Perception(_PixelDetector(), Tracker(), "test-site", "cam0"),
                     *RELIABLE_INPUT, Parameter("flow_prior_file", value=str(path)),
                     Parameter("flow_prior_save_period_s", value=0.01))
    pub = ros.publisher(Image, "/cam0/image_raw")
    ros.wait_matched(pub)
    t0, step = 1_700_000_000_000_000_000, 100_000_000
    for i in range(15):
        pub.publish(image_msg(bgr_frame(10 + i, 1, 5), t0 + i * step))
        assert ros.spin_until(lambda n=i + 1: _handled(node) == n)
    saved = FlowPrior(3.0, 3, 50, 1.0, 0.5)

    def learned() -> bool:
        if not path.exists():
            return False
        load_flow(saved, path)
        return len(saved) == 1

    assert ros.spin_until(learned, timeout_s=10.0)  # the node still runs: not its shutdown
    # the saver keeps writing every 10 ms, so a temporary file may exist for an instant; one
    # that is never renamed or removed (a leaked write) stays and fails this
    assert ros.spin_until(lambda: not [p for p in tmp_path.iterdir() if p.suffix == ".tmp"],
                          timeout_s=5.0)
