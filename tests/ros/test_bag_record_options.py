"""bag_tool record options on a live graph: --all/--regex/--exclude (topics appearing later
included, hidden ones not), --storage, --compression zstd, --max-bag-size / --max-bag-duration
splitting; a split recording reads as one bag for `bag_tool info` and `bag_tool eval`."""

from __future__ import annotations

import csv
import json
import threading
import time
from pathlib import Path

import pytest
from roadside_msgs_py import Header, TrackStatus, VehicleState, VehicleStateArray
from roadside_perception.bag.reader import open_bag
from roadside_perception.bag.writer import STRING, BagWriter
from roadside_perception.bag.writer import string as bag_string
from roadside_perception.cli.bag_tool import run
from roadside_perception.ros.bag_record import run_record
from ros_helpers import BackgroundRun, RosHarness
from std_msgs.msg import String

SAMPLE = Path(__file__).resolve().parents[2] / "bags" / "sample"


@pytest.fixture()
def start():
    """start(fn, *args, **kwargs) -> (thread, result); every run is stopped at teardown."""
    runs: list[BackgroundRun] = []

    def _start(fn, *args, **kwargs) -> tuple[threading.Thread, list[int]]:
        runs.append(BackgroundRun(fn, *args, **kwargs))
        return runs[-1].thread, runs[-1].result

    yield _start
    for background in runs:
        background.stop()


def _publish_while(ros: RosHarness, thread: threading.Thread, pubs, period_s: float = 0.05,
                   timeout_s: float = 20.0, late=None) -> None:
    deadline = time.monotonic() + timeout_s
    start = time.monotonic()
    while thread.is_alive() and time.monotonic() < deadline:
        if late is not None and time.monotonic() - start > 1.0 and late not in pubs:
            pubs.append(late)
        for p in pubs:
            p.publish(String(data=p.topic_name))
        ros.spin_until(lambda: False, timeout_s=period_s)
    thread.join(5)


def test_all_regex_exclude_and_late_topics(ros: RosHarness, start, tmp_path) -> None:
    pubs = [ros.publisher(String, t) for t in ("/rec/a", "/rec/b", "/other/c", "/rec/_hid/d")]
    late = ros.publisher(String, "/rec/late")          # starts publishing after ~1 s
    thread, result = start(run_record, [], tmp_path / "all", duration_s=3.0, all_topics=True,
                            exclude=r"^/(rosout|parameter_events)$|^/other/")
    _publish_while(ros, thread, list(pubs), late=late)
    assert result == [0]
    topics = open_bag(tmp_path / "all").topics()
    assert set(topics) == {"/rec/a", "/rec/b", "/rec/late"}      # no hidden, no excluded
    assert all(i.count > 0 for i in topics.values())
    assert topics["/rec/late"].count < topics["/rec/a"].count
    thread, result = start(run_record, [], tmp_path / "re", duration_s=2.0, regex=r"b$|_hid",
                            include_hidden=True)
    _publish_while(ros, thread, list(pubs))
    assert result == [0]
    assert set(open_bag(tmp_path / "re").topics()) == {"/rec/b", "/rec/_hid/d"}


def test_sqlite3_zstd_storage_split_by_duration(ros: RosHarness, start, tmp_path) -> None:
    pub = ros.publisher(String, "/rec/a")
    thread, result = start(run_record, ["/rec/a"], tmp_path / "d", duration_s=2.5,
                           storage="sqlite3", compression="zstd", max_bag_duration_s=0.5)
    _publish_while(ros, thread, [pub])
    assert result == [0]
    bag = open_bag(tmp_path / "d")
    assert bag.storage == "sqlite3"
    assert len(bag.files) >= 3 and all(f.suffix == ".db3" for f in bag.files)
    stamps = [m.stamp_ns for m in bag.messages()]
    assert len(stamps) == bag.topics()["/rec/a"].count >= 20
    assert stamps == sorted(stamps)
    assert all(m.msg.data == "/rec/a" for m in bag.messages())      # per-message zstd undone


def test_record_option_errors(tmp_path, capsys) -> None:
    assert run_record([], tmp_path / "x") == 1
    assert "record needs topics, --all or --regex" in capsys.readouterr().err
    assert run_record([], tmp_path / "x", regex="([") == 1
    assert "--regex '([' is not a valid regular expression" in capsys.readouterr().err
    assert run_record(["/a:std_msgs/msg/String"], tmp_path / "x", compression="lz4") == 1
    assert "compression 'lz4' unknown" in capsys.readouterr().err
    assert run_record(["/a"], tmp_path / "x", exclude="^/a$") == 1
    assert "named and also excluded" in capsys.readouterr().err
    assert run_record(["/a"], tmp_path / "x", max_bag_size_bytes=0) == 1
    assert not (tmp_path / "x").exists()
    (tmp_path / "old").mkdir()
    assert run_record(["/a:std_msgs/msg/String"], tmp_path / "old", duration_s=0.2) == 1
    assert "exists; pass overwrite=True" in capsys.readouterr().err
    assert run_record(["/a:std_msgs/msg/String"], tmp_path / "old", duration_s=0.2,
                      overwrite=True) == 0
    assert open_bag(tmp_path / "old").topics()["/a"].count == 0


def _truth_states() -> list[tuple[int, str]]:
    """The sample run's exact states as the detector would publish them (vehicles in FoV)."""
    frames: dict[int, list[VehicleState]] = {}
    with (SAMPLE / "truth.csv").open() as f:
        for r in csv.DictReader(f):
            vehicles = frames.setdefault(int(r["stamp_ns"]), [])
            if r["in_fov"] == "1":
                vehicles.append(VehicleState(
                    track_id=int(r["vehicle_id"]), x_m=float(r["x_m"]), y_m=float(r["y_m"]),
                    yaw_rad=float(r["yaw_rad"]), width_m=float(r["width_m"]),
                    length_m=float(r["length_m"]), speed_mps=float(r["speed_mps"]),
                    vx_mps=float(r["vx_mps"]), vy_mps=float(r["vy_mps"]),
                    yaw_rate_rps=float(r["yaw_rate_rps"]), score=1.0, pos_std_m=0.1,
                    vel_std_mps=0.1, age=1, status=TrackStatus.CONFIRMED))
    return [(s, VehicleStateArray(header=Header(stamp_ns=s, frame_id="intersection"),
                                  site_id="synthetic-4way", sensor_id="cam",
                                  vehicles=tuple(v)).to_json())
            for s, v in sorted(frames.items())]


def test_split_by_size_and_zstd_recording_is_one_bag_for_info_and_eval(
        ros: RosHarness, start, tmp_path, capsys) -> None:
    states = _truth_states()
    pub = ros.publisher(String, "/camera/vehicle_states")
    rec = tmp_path / "rec"
    thread, result = start(run_record, ["/camera/vehicle_states"], rec, duration_s=30,
                            max_messages=len(states), max_bag_size_bytes=4_000,
                            compression="zstd")
    assert ros.spin_until(
        lambda: bool(ros.probe.get_subscriptions_info_by_topic("/camera/vehicle_states")))
    ros.wait_matched(pub)
    for _, text in states:
        pub.publish(String(data=text))
        ros.spin_until(lambda: False, timeout_s=0.01)
    thread.join(20)
    assert result == [0]
    assert "file(s))" in capsys.readouterr().out
    assert run("info", bag=rec, json=True) == 0
    info = json.loads(capsys.readouterr().out)
    assert len(info["files"]) >= 3                                 # several files ...
    assert info["messages"] == len(states)                         # ... one bag
    assert info["topics"]["/camera/vehicle_states"]["count"] == len(states)
    # the same messages in one unsplit file evaluate identically
    one = tmp_path / "one"
    with BagWriter(one) as bag:
        bag.add_topic("/camera/vehicle_states", STRING)
        for stamp, text in states:
            bag.write("/camera/vehicle_states", stamp, bag_string(text))
    offset = json.loads((SAMPLE / "run.json").read_text())["uav_t0_stamp_ns"]
    metrics = {}
    for name, path in (("split", rec), ("one", one)):
        assert run("eval", bag=path, out=tmp_path / f"eval_{name}", detections=True,
                   gt=SAMPLE / "uav_tracks.csv", calibration=SAMPLE / "calibration.yaml",
                   offset_ns=offset, no_figures=True) == 0
        metrics[name] = json.loads((tmp_path / f"eval_{name}" / "metrics.json").read_text())
    assert metrics["split"]["frames"] == len(states)
    assert metrics["split"]["recall"] > 0.9
    for key in ("frames", "counts", "precision", "recall", "position_error_m", "id_switches"):
        assert metrics["split"][key] == metrics["one"][key], key
