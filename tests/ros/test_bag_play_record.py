"""bag play / record over a live graph: raw CDR in and out, recorded timing, stop conditions."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from rclpy.serialization import deserialize_message
from roadside_perception.bag.reader import open_bag
from roadside_perception.bag.writer import COMPRESSED_IMAGE, STRING, BagWriter
from roadside_perception.bag.writer import compressed_image as bag_compressed_image
from roadside_perception.bag.writer import string as bag_string
from roadside_perception.ros.bag_play import run_play
from roadside_perception.ros.bag_record import parse_topics, run_record
from ros_helpers import RosHarness, bgr_frame, compressed_msg
from sensor_msgs.msg import CompressedImage
from std_msgs.msg import String

T0 = 1_700_000_000_000_000_000
PERIOD_NS = 250_000_000


def _make_bag(path: Path, n: int = 5) -> list[bytes]:
    jpegs = [bytes(compressed_msg(bgr_frame(i, 1, 0), 0).data) for i in range(n)]
    with BagWriter(path) as bag:
        bag.add_topic("/cam/image_raw/compressed", COMPRESSED_IMAGE)
        bag.add_topic("/note", STRING)
        for i, data in enumerate(jpegs):
            stamp = T0 + i * PERIOD_NS
            bag.write("/cam/image_raw/compressed", stamp,
                      bag_compressed_image(stamp, "roadside_camera", data))
        bag.write("/note", T0, bag_string("hello"))
    return jpegs


def _in_thread(fn, *args, **kwargs) -> tuple[threading.Thread, list[int]]:
    result: list[int] = []
    t = threading.Thread(target=lambda: result.append(fn(*args, **kwargs)), daemon=True)
    t.start()
    return t, result


def test_play_publishes_bag_messages_with_recorded_timing(ros: RosHarness, tmp_path) -> None:
    jpegs = _make_bag(tmp_path / "bag")
    images = ros.collect(CompressedImage, "/cam/image_raw/compressed")
    arrivals: list[float] = []
    ros.probe.create_subscription(CompressedImage, "/cam/image_raw/compressed",
                                  lambda m: arrivals.append(time.monotonic()), 10)
    thread, result = _in_thread(run_play, tmp_path / "bag", rate=2.0,
                                topics=["/cam/image_raw/compressed"], wait_for_subscribers_s=5)
    assert ros.spin_until(lambda: len(images) == 5 and not thread.is_alive(), timeout_s=15)
    assert result == [0]
    assert [bytes(m.data) for m in images] == jpegs
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in images]
    assert stamps == [T0 + i * PERIOD_NS for i in range(5)]
    span = arrivals[-1] - arrivals[0]                  # 1 s of bag time at rate 2
    assert 0.35 <= span <= 2.0, span


def test_play_unknown_topic_returns_one(tmp_path, capsys) -> None:
    _make_bag(tmp_path / "bag", n=1)
    assert run_play(tmp_path / "bag", topics=["/missing"]) == 1
    assert "has no topic '/missing'" in capsys.readouterr().err
    assert run_play(tmp_path / "bag", rate=0.0) == 1


def test_record_writes_raw_cdr_that_reads_back(ros: RosHarness, tmp_path) -> None:
    out = tmp_path / "rec"
    pub_a = ros.publisher(String, "/rec/a")
    pub_b = ros.publisher(CompressedImage, "/rec/b")
    thread, result = _in_thread(run_record, ["/rec/a", "rec/b:sensor_msgs/msg/CompressedImage"],
                                out, duration_s=20, max_messages=6)
    sent_b = compressed_msg(bgr_frame(9, 1, 9), 123)
    deadline = time.monotonic() + 20
    while thread.is_alive() and time.monotonic() < deadline:
        pub_a.publish(String(data="x"))
        pub_b.publish(sent_b)
        ros.spin_until(lambda: False, timeout_s=0.05)
    thread.join(5)
    assert result == [0]
    bag = open_bag(out)
    infos = bag.topics()
    assert infos["/rec/a"].msgtype == "std_msgs/msg/String"
    assert infos["/rec/b"].msgtype == "sensor_msgs/msg/CompressedImage"
    assert sum(i.count for i in infos.values()) == 6
    raw_b = [m.msg for m in bag.messages(["/rec/b"], raw=True)]
    # CDR padding bytes are not specified, so compare what the bytes decode to
    assert deserialize_message(bytes(raw_b[0]), CompressedImage) == sent_b
    decoded = next(iter(bag.messages(["/rec/a"])))
    assert decoded.msg.data == "x"


def test_record_undiscoverable_topic_returns_one(tmp_path, capsys) -> None:
    assert run_record(["/nobody/publishes"], tmp_path / "r", discovery_timeout_s=0.3) == 1
    assert "not seen on the graph within 0.3 s" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_parse_topics() -> None:
    assert parse_topics(["a", "/b:std_msgs/msg/String"]) == {"/a": None,
                                                             "/b": "std_msgs/msg/String"}
