"""BagWriter: both storages round-trip through rosbags' own reader; errors at the boundary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from roadside_perception.bag.reader import open_bag
from roadside_perception.bag.writer import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    STRING,
    BagWriter,
    camera_info,
    compressed_image,
    header,
    string,
    typestore,
)
from roadside_perception.errors import BagError
from rosbags.highlevel import AnyReader

T0 = 1_700_000_000_000_000_000


def _read_all(path: Path) -> list[tuple[str, int, object]]:
    with AnyReader([path], default_typestore=typestore()) as reader:
        return [(c.topic, t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages()]


def _pose_array(stamp_ns: int, x: float, y: float, yaw: float) -> object:
    t = typestore().types
    q = t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(yaw / 2)),
                                          w=float(np.cos(yaw / 2)))
    pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                       orientation=q)
    return t["geometry_msgs/msg/PoseArray"](header=header(stamp_ns, "intersection"),
                                            poses=[pose])


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip(tmp_path: Path, storage: str) -> None:
    path = tmp_path / "bag"
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    with BagWriter(path, storage=storage) as bag:
        bag.add_topic("/img", COMPRESSED_IMAGE)
        bag.add_topic("/info", CAMERA_INFO)
        for i in range(3):
            stamp = 1_700_000_000_123_456_789 + i * 100_000_000
            bag.write("/img", stamp, compressed_image(stamp, "roadside_camera", bytes([i, 1, 2])))
        bag.write("/info", 5, camera_info(5, "roadside_camera", 640, 480, K, [0.1, 0, 0, 0, 0],
                                          "plumb_bob"))
        bag.write("/s", 6, string("hello"))
        bag.write("/p", 7, _pose_array(7, 1.0, 2.0, np.pi / 2))  # any typestore message
    assert bag.counts == {"/img": 3, "/info": 1, "/s": 1, "/p": 1}
    assert not (tmp_path / ".bag.partial").exists()
    msgs = _read_all(path)
    imgs = [m for m in msgs if m[0] == "/img"]
    assert [m[1] for m in imgs] == [1_700_000_000_123_456_789 + i * 100_000_000 for i in range(3)]
    first = imgs[0][2]
    assert first.header.stamp.sec == 1_700_000_000 and first.header.stamp.nanosec == 123_456_789
    assert bytes(first.data) == bytes([0, 1, 2]) and first.format == "jpeg"
    info = next(m[2] for m in msgs if m[0] == "/info")
    np.testing.assert_allclose(info.k.reshape(3, 3), K)
    assert info.p[3] == 0 and info.width == 640
    assert next(m[2] for m in msgs if m[0] == "/s").data == "hello"
    pose = next(m[2] for m in msgs if m[0] == "/p").poses[0]
    assert pose.orientation.z == pytest.approx(np.sqrt(0.5))


def test_existing_path_refused_then_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "bag"
    with BagWriter(path) as bag:
        bag.write("/s", 1, string("old"))
    with pytest.raises(BagError, match="exists; pass overwrite=True"):
        BagWriter(path)
    with BagWriter(path, overwrite=True) as bag:
        bag.write("/s", 2, string("new"))
    assert [m[2].data for m in _read_all(path)] == ["new"]


def test_wrong_type_and_unknown_storage(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="storage 'rosbag1' unknown"):
        BagWriter(tmp_path / "x", storage="rosbag1")
    with BagWriter(tmp_path / "b") as bag:
        bag.add_topic("/img", COMPRESSED_IMAGE)
        with pytest.raises(BagError, match="std_msgs/msg/String' written to topic '/img'"):
            bag.write("/img", 1, string("x"))
        with pytest.raises(BagError, match="'foo_msgs/msg/Bar' for topic '/f'"):
            bag.add_topic("/f", "foo_msgs/msg/Bar")


# -- splitting and compression (bag_tool record -b / -d / --compression) ----------------------

def _write_strings(path: Path, n: int, **kwargs) -> BagWriter:
    with BagWriter(path, **kwargs) as bag:
        bag.add_topic("/a", STRING)
        bag.add_topic("/b", STRING)
        for i in range(n):
            bag.write("/a" if i % 3 else "/b", T0 + i * 100_000_000, string("x" * 400))
    return bag


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_split_by_size_reads_back_as_one_bag(tmp_path: Path, storage: str) -> None:
    bag = _write_strings(tmp_path / "b", 60, storage=storage, max_bag_size_bytes=4_400)
    suffix = ".mcap" if storage == "mcap" else ".db3"
    assert bag.files == [f"b_{k}{suffix}" for k in range(len(bag.files))]
    assert len(bag.files) == 6                     # 10 records of 409 + 31 bytes reach 4400
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == sorted([*bag.files,
                                                                         "metadata.yaml"])
    meta = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    assert info["relative_file_paths"] == bag.files and info["message_count"] == 60
    assert [f["message_count"] for f in info["files"]] == [10] * 6
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in info["topics_with_message_count"]} == {"/a": 40, "/b": 20}
    assert info["duration"]["nanoseconds"] == 59 * 100_000_000
    reader = open_bag(tmp_path / "b")
    assert len(reader.files) == 6
    topics = reader.topics()
    assert (topics["/a"].count, topics["/b"].count) == (40, 20)
    assert reader.time_range_ns() == (T0, T0 + 59 * 100_000_000)
    stamps = [m.stamp_ns for m in reader.messages()]
    assert stamps == [T0 + i * 100_000_000 for i in range(60)]


def test_split_by_duration_and_zstd_chunks(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    bag = _write_strings(tmp_path / "b", 50, max_bag_duration_s=1.0, compression="zstd")
    assert len(bag.files) == 5                     # 10 messages (0.0 .. 0.9 s) per file
    for name in bag.files:
        with open(tmp_path / "b" / name, "rb") as f:
            summary = make_reader(f).get_summary()
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert sum(1 for _ in open_bag(tmp_path / "b").messages()) == 50
    plain = _write_strings(tmp_path / "p", 50)
    assert plain.files == []                       # not split: one file, the usual name
    assert (tmp_path / "p" / "p.mcap").exists()
    zsize = sum((tmp_path / "b" / n).stat().st_size for n in bag.files)
    assert zsize < (tmp_path / "p" / "p.mcap").stat().st_size / 2


def test_sqlite3_zstd_is_message_compression_split_too(tmp_path: Path) -> None:
    bag = _write_strings(tmp_path / "s", 30, storage="sqlite3", compression="zstd",
                         max_bag_size_bytes=4_400)
    assert len(bag.files) == 3
    info = yaml.safe_load((tmp_path / "s" / "metadata.yaml").read_text())
    info = info["rosbag2_bagfile_information"]
    assert (info["compression_mode"], info["compression_format"]) == ("message", "zstd")
    messages = list(open_bag(tmp_path / "s").messages())
    assert len(messages) == 30 and messages[0].msg.data == "x" * 400
    import sqlite3

    for db in (tmp_path / "s").glob("*.db3"):         # stored blobs: zstd of 409 CDR bytes
        with sqlite3.connect(db) as conn:
            (longest,) = conn.execute("SELECT max(length(data)) FROM messages").fetchone()
        assert longest < 100


def test_split_and_compression_arguments_checked(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="compression 'lz5' unknown"):
        BagWriter(tmp_path / "x", compression="lz5")
    with pytest.raises(BagError, match="max bag size 0 bytes"):
        BagWriter(tmp_path / "x", max_bag_size_bytes=0)
    with pytest.raises(BagError, match="max bag duration -1"):
        BagWriter(tmp_path / "x", max_bag_duration_s=-1)
    empty = _write_strings(tmp_path / "e", 0, max_bag_size_bytes=10)
    assert empty.files == ["e_0.mcap"]
    assert open_bag(tmp_path / "e").topics()["/a"].count == 0
