"""BagWriter: both storages round-trip through rosbags' own reader; errors at the boundary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from roadside_perception.bag.writer import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    BagWriter,
    camera_info,
    compressed_image,
    pose_array,
    string,
    typestore,
)
from roadside_perception.errors import BagError
from rosbags.highlevel import AnyReader


def _read_all(path: Path) -> list[tuple[str, int, object]]:
    with AnyReader([path], default_typestore=typestore()) as reader:
        return [(c.topic, t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages()]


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
        bag.write("/p", 7, pose_array(7, "intersection", [(1.0, 2.0, np.pi / 2)]))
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
