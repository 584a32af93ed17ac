"""open_bag: rosbag2 dirs (mcap, sqlite3), bare .mcap, truncated/corrupt files, bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from roadside_perception.bag.reader import open_bag
from roadside_perception.bag.writer import (
    COMPRESSED_IMAGE,
    STRING,
    BagWriter,
    compressed_image,
    string,
    typestore,
)
from roadside_perception.errors import BagError

N = 40
T0 = 1_700_000_000_000_000_000


def _write(path: Path, storage: str, payload: int = 50_000) -> list[bytes]:
    rng = np.random.default_rng(0)
    blobs = [rng.integers(0, 256, payload, dtype=np.uint8).tobytes() for _ in range(N)]
    with BagWriter(path, storage=storage) as bag:
        for i, blob in enumerate(blobs):
            stamp = T0 + i * 100_000_000
            bag.write("/camera/image_raw/compressed", stamp, compressed_image(stamp, "cam", blob))
        bag.write("/note", T0, string("start"))
    return blobs


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_rosbag2_dir_topics_and_messages(tmp_path: Path, storage: str) -> None:
    blobs = _write(tmp_path / "bag", storage)
    reader = open_bag(tmp_path / "bag")
    assert reader.storage == storage
    info = reader.topics()["/camera/image_raw/compressed"]
    assert (info.msgtype, info.count) == (COMPRESSED_IMAGE, N)
    assert info.first_stamp_ns == T0 and info.duration_s == pytest.approx((N - 1) * 0.1)
    assert info.rate_hz == pytest.approx(10.0)
    msgs = list(reader.messages(["/camera/image_raw/compressed"]))
    assert [bytes(m.msg.data) for m in msgs] == blobs
    assert reader.stopped_at is None and not reader.skipped


def test_bare_mcap_equals_directory(tmp_path: Path) -> None:
    _write(tmp_path / "bag", "mcap")
    bare = tmp_path / "copy.mcap"
    shutil.copy(tmp_path / "bag" / "bag.mcap", bare)
    a = [(m.topic, m.stamp_ns) for m in open_bag(tmp_path / "bag").messages()]
    b = [(m.topic, m.stamp_ns) for m in open_bag(bare).messages()]
    assert a == b and len(a) == N + 1


def test_truncated_mcap_reads_sound_prefix(tmp_path: Path) -> None:
    blobs = _write(tmp_path / "bag", "mcap")
    data = (tmp_path / "bag" / "bag.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    reader = open_bag(cut)
    msgs = [m for m in reader.messages() if m.topic == "/camera/image_raw/compressed"]
    # every message returned is intact and in order; about half of them survive
    assert [bytes(m.msg.data) for m in msgs] == blobs[: len(msgs)]
    assert N // 2 - 3 <= len(msgs) <= N // 2
    assert reader.stopped_at is not None
    assert 0 < reader.stopped_at.byte_offset <= len(data) // 2
    assert "cut short" in reader.stopped_at.reason
    assert "stopped at byte" in reader.stopped_at.describe()


def test_corrupt_chunk_crc_is_skipped_and_reading_resumes(tmp_path: Path) -> None:
    path = tmp_path / "crc.mcap"
    with open(path, "wb") as f:  # the mcap library writes chunk CRCs (rosbags writes 0)
        w = McapWriter(f, chunk_size=4096, compression=CompressionType.NONE)
        w.start()
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/s", "cdr", sid)
        for i in range(N):
            w.add_message(cid, log_time=i, publish_time=i,
                          data=typestore().serialize_cdr(string("x" * 1000), STRING).tobytes())
        w.finish()
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    reader = open_bag(path)
    count = sum(1 for _ in reader.messages())
    assert count == N - 4            # only the bad 4-message chunk is lost: reading resumes
    assert reader.stopped_at is None
    [damage] = reader.damaged
    assert "fails its CRC" in damage.reason and damage.messages_lost == 4
    assert damage.resumed_at > damage.byte_offset
    assert len(reader.warnings) == 1 and "4 message(s) lost" in reader.warnings[0]


def test_missing_topic_lists_present(tmp_path: Path) -> None:
    _write(tmp_path / "bag", "sqlite3")
    reader = open_bag(tmp_path / "bag")
    with pytest.raises(BagError, match=r"no topic '/image_raw'; present: "
                       r"/camera/image_raw/compressed \[sensor_msgs/msg/CompressedImage\], /note"):
        list(reader.messages(["/image_raw"]))
    with pytest.raises(BagError, match="has type 'std_msgs/msg/String'; expected one of"):
        reader.require_topic("/note", ["sensor_msgs/msg/Image"])


def test_undecodable_and_non_cdr_are_counted(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/img", COMPRESSED_IMAGE)
        bag.write("/img", 1, compressed_image(1, "cam", b"ok"))
        bag.write("/img", 2, b"\x00\x01\x00\x00\xff")  # not a CompressedImage
    reader = open_bag(tmp_path / "bag")
    assert [m.stamp_ns for m in reader.messages()] == [1]
    assert sum(reader.skipped["/img"].values()) == 1
    assert "decode failed" in next(iter(reader.skipped["/img"]))

    path = tmp_path / "json.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start()
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/j", "json", sid)
        w.add_message(cid, log_time=5, data=b'{"data": "x"}', publish_time=5)
        w.finish()
    reader = open_bag(path)
    assert list(reader.messages()) == []
    assert reader.skipped["/j"] == {"encoding 'json' (expected 'cdr')": 1}
    assert reader.topics()["/j"].serialization_format == "json"


def test_not_a_bag(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="does not exist"):
        open_bag(tmp_path / "nope")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(BagError, match="is not a .mcap file"):
        open_bag(tmp_path / "x.txt")
    (tmp_path / "fake.mcap").write_bytes(b"garbage!" * 4)
    reader = open_bag(tmp_path / "fake.mcap")
    assert list(reader.messages()) == []
    assert reader.stopped_at is not None and "bad magic" in reader.stopped_at.reason
