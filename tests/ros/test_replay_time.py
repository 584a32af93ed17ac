"""Replay with simulated time: bag_tool play --clock -> detector (use_sim_time) -> v2i_consumer.

A real rclpy graph: the player (own Context, like a separate process) publishes a bag whose
stamps are years old; the detector (fake Perception taking a known time per frame) and the
consumer run with ``use_sim_time``. The consumer's latency is then the node's processing time,
not years; ``--restamp`` against wall time gives the same; without either the latency is marked
not meaningful. One log line per tracker reset.
"""

from __future__ import annotations

import logging

from rclpy.parameter import Parameter
from roadside_perception.bag.writer import COMPRESSED_IMAGE, BagWriter
from roadside_perception.bag.writer import compressed_image as bag_compressed_image
from roadside_perception.ros.bag_play import run_play
from roadside_perception.ros.detector_node import DetectorNode
from roadside_perception.ros.v2i_consumer import V2IConsumer
from ros_helpers import BackgroundRun, FakePerception, RosHarness, bgr_frame, compressed_msg

T0 = 1_600_000_000_000_000_000          # September 2020: years before any test runs
PERIOD_NS = 100_000_000                 # 10 Hz
N_FRAMES = 16
DELAY_S = 0.04                          # the fake model's time per frame
SIM = Parameter("use_sim_time", value=True)
RELIABLE_INPUT = [Parameter("qos_reliability", value="reliable"),
                  Parameter("qos_depth", value=10)]


def _make_bag(path) -> None:
    with BagWriter(path) as bag:
        bag.add_topic("/rec/image_raw/compressed", COMPRESSED_IMAGE)
        for i in range(N_FRAMES):
            stamp = T0 + i * PERIOD_NS
            jpeg = bytes(compressed_msg(bgr_frame(i, 1, 0), 0).data)
            bag.write("/rec/image_raw/compressed", stamp,
                      bag_compressed_image(stamp, "roadside_camera", jpeg))


def _replay(ros: RosHarness, tmp_path, *, sim_time: bool, **play) -> tuple[DetectorNode,
                                                                             V2IConsumer]:
    _make_bag(tmp_path / "bag")
    sim = [SIM] if sim_time else []
    detector = ros.add_node(DetectorNode(perception=FakePerception(delay_s=DELAY_S),
                                         context=ros.ctx, namespace="cam0",
                                         parameter_overrides=[*RELIABLE_INPUT, *sim]))
    consumer = ros.add_node(V2IConsumer(context=ros.ctx, namespace="cam0",
                                        parameter_overrides=sim))
    player = BackgroundRun(run_play, tmp_path / "bag",
                           remap=["/rec/image_raw/compressed:=/cam0/image_raw/compressed"],
                           wait_for_subscribers_s=10, **play)
    try:
        assert ros.spin_until(lambda: player.done() and consumer.received >= N_FRAMES - 2,
                              timeout_s=30), (consumer.received, player.done())
    finally:
        player.stop()
    ros.spin_until(lambda: consumer.received == N_FRAMES, timeout_s=1.0)
    assert player.result == [0]
    return detector, consumer


def _assert_latency_is_processing_time(detector: DetectorNode, consumer: V2IConsumer) -> None:
    stats = detector.stats.snapshot()
    assert stats.frames_processed >= N_FRAMES - 2
    assert stats.stamp_clock_mismatch == 0
    assert consumer.clock_mismatched == 0, consumer.summary()
    median_ms, p95_ms = consumer.latency_summary()
    print(f"consumer: {consumer.summary()}; processing p95 {stats.processing_ms_p95:.1f} ms")
    # the fake model sleeps DELAY_S per frame: the latency is at least most of it and at most
    # the node's own processing time plus local transport and executor turns (a few ms; more
    # on a loaded machine), not years
    assert DELAY_S * 1e3 * 0.5 <= median_ms <= stats.processing_ms_p95 + 50.0, (
        median_ms, stats.processing_ms_p95)
    assert max(abs(v) for v in consumer.latencies_ms) < 2000.0, (p95_ms, consumer.latencies_ms)
    assert stats.stamp_age_ms_median <= stats.processing_ms_p95 + 50.0
    assert "not meaningful" not in consumer.summary()


def test_clock_replay_with_use_sim_time_gives_processing_latency(ros: RosHarness,
                                                                 tmp_path) -> None:
    detector, consumer = _replay(ros, tmp_path, sim_time=True, clock_hz=100.0)
    assert detector.get_clock().ros_time_is_active
    assert consumer.latest is not None
    assert consumer.latest.header.stamp_ns == T0 + (N_FRAMES - 1) * PERIOD_NS  # bag stamps kept
    _assert_latency_is_processing_time(detector, consumer)


def test_restamp_against_wall_time_gives_the_same(ros: RosHarness, tmp_path) -> None:
    detector, consumer = _replay(ros, tmp_path, sim_time=False, restamp=True)
    assert consumer.latest is not None and consumer.latest.header.stamp_ns > T0 + 10**18 // 10
    _assert_latency_is_processing_time(detector, consumer)


def test_wall_clock_replay_marks_latency_not_meaningful(ros: RosHarness, tmp_path) -> None:
    detector, consumer = _replay(ros, tmp_path, sim_time=False)
    assert consumer.received >= N_FRAMES - 2
    assert consumer.clock_mismatched == consumer.received
    assert consumer.latencies_ms == []
    summary = consumer.summary()
    assert "latency not meaningful" in summary and "use_sim_time False" in summary
    stats = detector.stats.snapshot()
    assert stats.stamp_clock_mismatch == stats.frames_processed
    assert stats.stamp_age_ms_median != stats.stamp_age_ms_median          # NaN: not reported


def test_loop_reset_logs_one_line_through_the_node_logger(ros: RosHarness, capfd) -> None:
    from roadside_perception.pipeline import Perception
    from roadside_perception.tracking import Tracker, TrackerConfig

    class OneCar:
        def detect(self, images):
            from roadside_perception.detection import Detection
            return [[Detection(x_m=1.0, y_m=2.0, width_m=1.8, length_m=4.5, yaw_rad=0.0,
                               score=0.9)] for _ in images]

    perception = Perception(OneCar(), Tracker(TrackerConfig(on_time_backwards="reset")),
                            site_id="s", sensor_id="c")
    capfd.readouterr()
    node = ros.add_node(DetectorNode(perception=perception, context=ros.ctx, namespace="cam1",
                                     node_name="detector_loop",
                                     parameter_overrides=RELIABLE_INPUT))
    frames = [(T0 + k * PERIOD_NS, bgr_frame(1, 1, 1)) for k in (0, 1, 2, 3, 0, 1)]
    for stamp, frame in frames:
        assert node.process_message("compressed", compressed_msg(frame, stamp))
    logging.getLogger("roadside_perception.tracking.tracker").warning("bridged %d", 7)
    err = capfd.readouterr().err
    assert err.count("went back") == 1, err
    assert "dropping 1 tracks" in err
    assert "time went backwards" not in err            # the tracker did not log it again
    assert err.count("bridged 7") == 1 and "detector_loop" in err
