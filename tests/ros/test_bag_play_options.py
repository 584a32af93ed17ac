"""bag_tool play options on a live graph: window, loop, remap, QoS overrides, clock, restamp,
pause/step from a terminal (a real pty), ~/pause, progress line, help text for every option."""

from __future__ import annotations

import io
import os
import pty
import threading
import time

import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from roadside_perception.bag.writer import COMPRESSED_IMAGE, STRING, BagWriter
from roadside_perception.bag.writer import compressed_image as bag_compressed_image
from roadside_perception.bag.writer import string as bag_string
from roadside_perception.cli.bag_tool import build_parser
from roadside_perception.errors import ConfigError
from roadside_perception.ros.bag_play import load_qos_overrides, run_play
from roadside_perception.ros.conversions import stamp_to_ns
from ros_helpers import BackgroundRun, RosHarness, bgr_frame, compressed_msg
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage
from std_msgs.msg import Bool, String

T0 = 1_700_000_000_000_000_000
PERIOD_NS = 250_000_000
IMAGES = "/cam/image_raw/compressed"
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)


def _make_bag(path, n: int = 5) -> None:
    with BagWriter(path) as bag:
        bag.add_topic(IMAGES, COMPRESSED_IMAGE)
        bag.add_topic("/note", STRING)
        for i in range(n):
            stamp = T0 + i * PERIOD_NS
            jpeg = bytes(compressed_msg(bgr_frame(i, 1, 0), 0).data)
            bag.write(IMAGES, stamp, bag_compressed_image(stamp, "roadside_camera", jpeg))
        bag.write("/note", T0, bag_string("hello"))


@pytest.fixture()
def start():
    """start(fn, *args, **kwargs) -> (thread, result); every run is stopped at teardown."""
    runs: list[BackgroundRun] = []

    def _start(fn, *args, **kwargs) -> tuple[threading.Thread, list[int]]:
        runs.append(BackgroundRun(fn, *args, **kwargs))
        return runs[-1].thread, runs[-1].result

    yield _start
    for run in runs:
        run.stop()


def _stamps(msgs) -> list[int]:
    return [stamp_to_ns(m.header.stamp) for m in msgs]


def test_start_offset_and_duration_select_a_window(ros: RosHarness, start, tmp_path) -> None:
    _make_bag(tmp_path / "bag")
    images = ros.collect(CompressedImage, IMAGES)
    thread, result = start(run_play, tmp_path / "bag", rate=4.0, topics=[IMAGES],
                            start_offset_s=0.3, duration_s=0.5, wait_for_subscribers_s=5)
    assert ros.spin_until(lambda: not thread.is_alive(), timeout_s=15)
    ros.spin_until(lambda: False, timeout_s=0.2)
    assert result == [0]
    assert _stamps(images) == [T0 + 2 * PERIOD_NS, T0 + 3 * PERIOD_NS]   # 0.5 s, 0.75 s


def test_loop_restarts_until_shutdown(ros: RosHarness, tmp_path) -> None:
    _make_bag(tmp_path / "bag", n=3)
    images = ros.collect(CompressedImage, IMAGES)
    run = BackgroundRun(run_play, tmp_path / "bag", rate=8.0, loop=True, topics=[IMAGES],
                        wait_for_subscribers_s=5)
    try:
        assert ros.spin_until(lambda: len(images) >= 7, timeout_s=20)
    finally:
        run.stop()
    assert run.result == [0]
    assert _stamps(images)[:7] == [T0, T0 + PERIOD_NS, T0 + 2 * PERIOD_NS] * 2 + [T0]


def test_remap_and_qos_overrides(ros: RosHarness, start, tmp_path) -> None:
    _make_bag(tmp_path / "bag", n=2)
    qos_yaml = tmp_path / "qos.yaml"
    qos_yaml.write_text(f"{IMAGES}:\n  reliability: best_effort\n  durability: transient_local\n"
                        "  history: keep_last\n  depth: 3\n  deadline: {sec: 2, nsec: 5}\n")
    images: list[CompressedImage] = []
    image_sub = ros.probe.create_subscription(CompressedImage, "/other/image", images.append,
                                              BEST_EFFORT)
    notes = ros.collect(String, "/note")
    thread, result = start(run_play, tmp_path / "bag", remap=[f"{IMAGES}:=/other/image"],
                            qos_profile_overrides_path=qos_yaml, start_paused=True,
                            wait_for_subscribers_s=5)
    assert ros.spin_until(lambda: ros.probe.get_publishers_info_by_topic("/other/image"))
    (info,) = ros.probe.get_publishers_info_by_topic("/other/image")
    assert info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert info.qos_profile.deadline.nanoseconds == 2_000_000_005
    assert not ros.probe.get_publishers_info_by_topic(IMAGES)       # published under TO only
    assert ros.spin_until(lambda: image_sub.get_publisher_count() > 0)
    # each publisher is discovered on its own: /other/image seen does not mean /note is
    assert ros.spin_until(lambda: ros.probe.get_publishers_info_by_topic("/note"))
    (note_pub,) = ros.probe.get_publishers_info_by_topic("/note")
    assert note_pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE   # default kept
    pause = ros.publisher(Bool, "/bag_play/pause")
    ros.wait_matched(pause)

    def resumed() -> bool:
        pause.publish(Bool(data=False))          # again until seen: discovery is asymmetric
        return not thread.is_alive()

    assert ros.spin_until(resumed, timeout_s=15)
    assert ros.spin_until(lambda: len(images) == 2, timeout_s=2)
    assert result == [0] and len(notes) == 1


def test_qos_overrides_errors_name_file_topic_and_key(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.yaml"
    for text, match in (("/t:\n  reliability: sometimes\n", "reliability: 'sometimes'"),
                        ("/t:\n  depht: 3\n", "depht: 3 is invalid .*unknown policy"),
                        ("/t:\n  deadline: 5\n", r"deadline: 5 is invalid .*\{sec: int"),
                        ("- /t\n", "expected a mapping of topic names")):
        bad.write_text(text)
        with pytest.raises(ConfigError, match=match):
            load_qos_overrides(bad)
    _make_bag(tmp_path / "bag", n=1)
    bad.write_text("/t:\n  durability: forever\n")
    assert run_play(tmp_path / "bag", qos_profile_overrides_path=bad) == 1
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "topic '/t'" in err and "durability" in err
    assert run_play(tmp_path / "bag", remap=["/a=/b"]) == 1
    assert run_play(tmp_path / "bag", start_offset_s=99.0) == 1
    assert run_play(tmp_path / "bag", clock_hz=0.0) == 1
    assert "past the end of the bag" in capsys.readouterr().err


def test_clock_publishes_bag_time_and_restamp_rewrites_headers(ros: RosHarness, start,
                                                               tmp_path) -> None:
    _make_bag(tmp_path / "bag", n=4)
    clocks = ros.collect(Clock, "/clock", BEST_EFFORT)
    images = ros.collect(CompressedImage, IMAGES)
    before = time.time_ns()
    thread, result = start(run_play, tmp_path / "bag", clock_hz=50.0, restamp=True,
                            topics=[IMAGES], wait_for_subscribers_s=5)
    assert ros.spin_until(lambda: not thread.is_alive() and len(images) == 4, timeout_s=15)
    assert result == [0]
    ticks = [stamp_to_ns(c.clock) for c in clocks]
    assert len(ticks) >= 20                           # 0.75 s at 50 Hz, plus one per message
    assert T0 <= min(ticks) and max(ticks) <= T0 + 4 * PERIOD_NS
    assert ticks == sorted(ticks)                     # never jumps back within one pass
    # --restamp with --clock: header stamps are the playback clock at publish time (bag time)
    stamps = _stamps(images)
    assert all(abs(s - T0 - i * PERIOD_NS) < 100_000_000 for i, s in enumerate(stamps))
    assert all(s != T0 + i * PERIOD_NS for i, s in enumerate(stamps))   # rewritten
    # without --clock: the system clock
    images.clear()
    thread, result = start(run_play, tmp_path / "bag", restamp=True, rate=4.0,
                            topics=[IMAGES], wait_for_subscribers_s=5)
    assert ros.spin_until(lambda: not thread.is_alive() and len(images) == 4, timeout_s=15)
    assert all(before < s <= time.time_ns() for s in _stamps(images))
    assert bytes(images[0].data) == bytes(compressed_msg(bgr_frame(0, 1, 0), 0).data)


def test_keyboard_step_and_resume_on_a_terminal(ros: RosHarness, start, tmp_path) -> None:
    _make_bag(tmp_path / "bag", n=4)
    images = ros.collect(CompressedImage, IMAGES)
    master, slave = pty.openpty()
    progress = _TtyText()
    try:
        thread, result = start(run_play, tmp_path / "bag", topics=[IMAGES], start_paused=True,
                                keyboard_fd=slave, progress=progress, wait_for_subscribers_s=5)
        ros.spin_until(lambda: False, timeout_s=1.0)
        assert images == []                                   # paused
        os.write(master, b"\x1b[C")                           # right arrow: next message
        assert ros.spin_until(lambda: len(images) == 1, timeout_s=5)
        ros.spin_until(lambda: False, timeout_s=0.6)
        assert len(images) == 1                               # still paused
        os.write(master, b"s")
        assert ros.spin_until(lambda: len(images) == 2, timeout_s=5)
        os.write(master, b"++ ")                              # faster, faster, resume
        assert ros.spin_until(lambda: not thread.is_alive() and len(images) == 4, timeout_s=15)
        assert result == [0]
    finally:
        os.close(master)
        os.close(slave)
    text = progress.getvalue()
    assert "\r[PAUSED] bag time" in text and "\r[RUNNING] bag time" in text
    assert "rate 1.21" in text                                # 1.1 ** 2
    assert "published 4" in text


class _TtyText(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_lines_when_not_a_terminal(ros: RosHarness, start, tmp_path, monkeypatch) -> None:
    import roadside_perception.ros.bag_play as bag_play

    monkeypatch.setattr(bag_play, "_PROGRESS_PERIOD_S", 0.2)
    _make_bag(tmp_path / "bag", n=5)
    ros.collect(CompressedImage, IMAGES)
    out = io.StringIO()
    thread, result = start(run_play, tmp_path / "bag", topics=[IMAGES], progress=out,
                            wait_for_subscribers_s=5)
    assert ros.spin_until(lambda: not thread.is_alive(), timeout_s=15)
    lines = out.getvalue().splitlines()
    assert len(lines) >= 2 and all(line.startswith("play: [RUNNING] bag time") for line in lines)
    assert "/1.0 s" in lines[-1] and "\r" not in out.getvalue()


def test_every_play_and_record_option_has_a_help_line() -> None:
    parser = build_parser()
    subs = next(a for a in parser._actions if a.dest == "command").choices
    for name in ("play", "record"):
        for action in subs[name]._actions:
            if action.dest != "help":
                assert action.help, f"bag_tool {name} {action.option_strings or action.dest}"
    play_opts = {o for a in subs["play"]._actions for o in a.option_strings}
    assert {"--clock", "--rate", "--loop", "--start-offset", "--duration", "--topics", "--remap",
            "--qos-profile-overrides-path", "--restamp", "--start-paused"} <= play_opts
    args = parser.parse_args(["play", "b", "--clock", "--rate", "2"])
    assert (args.clock, args.rate) == (40.0, 2.0)
    assert parser.parse_args(["play", "b", "--clock", "100"]).clock == 100.0
    assert parser.parse_args(["play", "b"]).clock is None
    with pytest.raises(SystemExit):
        parser.parse_args(["play", "b", "--rate", "0"])


def test_keyboard_fd_not_a_terminal_and_empty_window(tmp_path, capsys) -> None:
    _make_bag(tmp_path / "bag", n=3)
    read, write = os.pipe()
    try:
        assert run_play(tmp_path / "bag", keyboard_fd=read, wait_for_subscribers_s=0) == 1
        assert "is not a terminal" in capsys.readouterr().err
    finally:
        os.close(read)
        os.close(write)
    # /note has its only message at the start: a window after it has nothing; loop stops
    assert run_play(tmp_path / "bag", topics=["/note"], start_offset_s=0.1, loop=True,
                    wait_for_subscribers_s=0) == 0
    assert "no message of the played topics in the window" in capsys.readouterr().err
