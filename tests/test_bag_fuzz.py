"""Damaged bags: MCAP chunk damage is skipped and reading resumes; a bounded mutation fuzz.

Bags are small (32 tiny JPEG frames) and rewritten with the mcap library (chunk CRCs, indexes,
statistics) so that damage can be located: every frame in a chunk wholly outside the damaged
byte range must be read. The fuzz runs seeded mutations (truncation, bit flips, garbage) of
zstd-chunked MCAP, uncompressed MCAP, sqlite3 and metadata.yaml through the reader, the frame
decoder and ``bag_tool info``: the only exception allowed is BagError, and damage is reported.
"""

from __future__ import annotations

import base64
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from roadside_perception.bag.messages import COMPRESSED_IMAGE, IMAGE, typestore
from roadside_perception.bag.reader import open_bag
from roadside_perception.bag.writer import BagWriter, compressed_image, string
from roadside_perception.cli.bag_tool import run
from roadside_perception.errors import BagError
from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic
from roadside_perception.fuzzing import intact_messages, mcap_chunks, mutate_file, rewrite_mcap

TOPIC = "/camera/image_raw/compressed"
N = 32
T0 = 1_700_000_000_000_000_000


def _jpeg(i: int) -> bytes:
    rng = np.random.default_rng(i)
    ok, buf = cv2.imencode(".jpg", rng.integers(0, 256, (24, 32, 3), dtype=np.uint8))
    assert ok
    return buf.tobytes()


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("fuzzbags")
    out: dict[str, Path] = {}
    for storage in ("mcap", "sqlite3"):
        with BagWriter(root / storage, storage=storage) as bag:
            bag.add_topic(TOPIC, COMPRESSED_IMAGE)
            bag.add_topic("/note", "std_msgs/msg/String")
            for i in range(N):
                stamp = T0 + i * 100_000_000
                bag.write(TOPIC, stamp, compressed_image(stamp, "cam", _jpeg(i)))
                if i % 8 == 0:
                    bag.write("/note", stamp, string(f"note {i}"))
        out[storage] = root / storage
    for comp in ("zstd", "none"):
        path = root / f"{comp}.mcap"
        rewrite_mcap(out["mcap"], path, compression=comp, chunk_size=4096)
        out[f"mcap_{comp}"] = path
    return out


def _frames(path: Path) -> tuple[set[tuple[str, int]], object]:
    """(topic, stamp) of every frame read and decoded, via the bag tool's frame source."""
    reader = open_bag(path)
    src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"))
    stamps: list[int] = []
    for batch, _ in src.images(8):
        stamps += batch
    return {(TOPIC, s) for s in stamps}, reader


def _flip(data: bytes, at: int) -> bytes:
    buf = bytearray(data)
    buf[at] ^= 0x10
    return bytes(buf)


@pytest.mark.parametrize("comp", ["zstd", "none"])
def test_damaged_chunk_is_skipped_and_reading_resumes(bags, tmp_path: Path, comp: str) -> None:
    src = bags[f"mcap_{comp}"]
    chunks = mcap_chunks(src)
    assert len(chunks) >= 8
    start, end, lost = chunks[3]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip(src.read_bytes(), (start + end) // 2))
    got, reader = _frames(bad)
    expected = {m for m in intact_messages(chunks, start, end) if m[0] == TOPIC}
    assert got == expected and len(got) == N - sum(t == TOPIC for t, _ in lost)
    [damage] = reader.damaged
    assert damage.byte_offset == start and damage.messages_lost == len(lost)
    assert str(bad) in damage.reason and "chunk 4 at byte" in damage.reason
    assert ("zstd decompression failed" in damage.reason or "CRC" in damage.reason
            if comp == "zstd" else "CRC" in damage.reason)


def test_garbage_over_a_chunk_header_resyncs_to_the_next_chunk(bags, tmp_path: Path) -> None:
    src = bags["mcap_none"]
    chunks = mcap_chunks(src)
    start = chunks[2][0]
    data = bytearray(src.read_bytes())
    data[start:start + 1024] = np.random.default_rng(7).bytes(1024)
    bad = tmp_path / "garbage.mcap"
    bad.write_bytes(bytes(data))
    got, reader = _frames(bad)
    expected = {m for m in intact_messages(chunks, start, start + 1024) if m[0] == TOPIC}
    assert expected <= got and len(expected) >= N - 4
    assert reader.damaged and all(d.resumed_at for d in reader.damaged)
    assert any("resumed at byte" in w for w in reader.warnings)


def test_per_message_zstd_compression(bags, tmp_path: Path) -> None:
    bag = tmp_path / "msgzstd"
    bag.mkdir()
    rewrite_mcap(bags["mcap"], bag / "msgzstd_0.mcap", compression="none",
                 message_compression="zstd")
    meta = (bags["mcap"] / "metadata.yaml").read_text()
    meta = meta.replace("compression_mode: ''", "compression_mode: MESSAGE")
    meta = meta.replace("compression_format: ''", "compression_format: zstd")
    meta = meta.replace("- mcap.mcap", "- msgzstd_0.mcap").replace("path: mcap.mcap",
                                                                  "path: msgzstd_0.mcap")
    (bag / "metadata.yaml").write_text(meta)
    assert open_bag(bag).metadata.compression_mode == "MESSAGE"
    got, reader = _frames(bag)
    want, _ = _frames(bags["mcap"])
    assert got == want and len(got) == N and reader.warnings == []


def _foxglove_mcap(path: Path) -> list[np.ndarray]:
    images = [np.random.default_rng(i).integers(0, 256, (6, 8, 3), dtype=np.uint8)
              for i in range(3)]
    with open(path, "wb") as f:
        w = McapWriter(f, compression=CompressionType.ZSTD)
        w.start()
        cs = w.register_schema("foxglove.CompressedImage", "jsonschema", b"{}")
        rs = w.register_schema("foxglove.RawImage", "jsonschema", b"{}")
        cc = w.register_channel("/cam/compressed", "json", cs)
        rc = w.register_channel("/cam/raw", "json", rs)
        for i, img in enumerate(images):
            ts = {"sec": 1700000000 + i, "nsec": 5}
            png = cv2.imencode(".png", img)[1].tobytes()
            w.add_message(cc, log_time=i, publish_time=i, data=json.dumps(
                {"timestamp": ts, "frame_id": "cam", "format": "png",
                 "data": base64.b64encode(png).decode()}).encode())
            w.add_message(rc, log_time=i, publish_time=i, data=json.dumps(
                {"timestamp": ts, "frame_id": "cam", "width": 8, "height": 6,
                 "encoding": "bgr8", "step": 24,
                 "data": base64.b64encode(img.tobytes()).decode()}).encode())
        w.add_message(cc, log_time=9, publish_time=9, data=b'{"timestamp": 3}')   # malformed
        w.finish()
    return images


def test_foxglove_json_images_read_as_sensor_msgs(tmp_path: Path) -> None:
    path = tmp_path / "foxglove.mcap"
    images = _foxglove_mcap(path)
    reader = open_bag(path)
    topics = reader.topics()
    assert topics["/cam/compressed"].msgtype == COMPRESSED_IMAGE
    assert topics["/cam/compressed"].stored_type == "foxglove.CompressedImage"
    assert topics["/cam/raw"].msgtype == IMAGE and topics["/cam/raw"].serialization_format == (
        "json")
    for topic in ("/cam/compressed", "/cam/raw"):
        src = FrameSource(reader, find_topic(reader, topic, IMAGE_TYPES, "image"))
        batches = list(src.images(8))
        stamps, decoded = batches[0]
        assert stamps == [(1700000000 + i) * 10**9 + 5 for i in range(3)]
        for got, want in zip(decoded, images, strict=True):
            np.testing.assert_array_equal(got, want)
    assert reader.skipped["/cam/compressed"] == {"undecodable foxglove.CompressedImage JSON": 1}
    raw = [m for m in reader.messages(["/cam/raw"], raw=True)]      # what `play` publishes
    msg = typestore().deserialize_cdr(raw[0].msg, raw[0].msgtype)
    assert raw[0].msgtype == IMAGE and (msg.width, msg.height, msg.encoding) == (8, 6, "bgr8")
    np.testing.assert_array_equal(msg.data.reshape(6, 8, 3), images[0])


# -- the bounded fuzz ---------------------------------------------------------------------

def _data_range(kind: str, path: Path) -> tuple[int, int]:
    if kind.startswith("mcap"):
        chunks = mcap_chunks(path)
        return chunks[0][0], chunks[-1][1]
    return 0, path.stat().st_size


@pytest.mark.parametrize("kind", ["mcap_zstd", "mcap_none", "sqlite3", "metadata"])
def test_bag_mutation_fuzz(bags, tmp_path: Path, kind: str, capsys) -> None:
    rng = np.random.default_rng(["mcap_zstd", "mcap_none", "sqlite3", "metadata"].index(kind))
    if kind == "metadata":
        src_dir, name = bags["sqlite3"], "metadata.yaml"
    elif kind == "sqlite3":
        src_dir, name = bags["sqlite3"], "sqlite3.db3"
    else:
        src_dir, name = None, bags[kind].name
    src_file = bags[kind] if src_dir is None else src_dir / name
    data = src_file.read_bytes()
    lo, hi = _data_range(kind, src_file) if kind != "metadata" else (0, len(data))
    chunks = mcap_chunks(src_file) if kind.startswith("mcap") else None
    reported = 0
    for i in range(25):
        mutated, how, damage_start, damage_end = mutate_file(data, rng, start=lo, end=hi)
        case = tmp_path / f"case{i}"
        if src_dir is not None:
            shutil.copytree(src_dir, case)
            (case / name).write_bytes(mutated)
            target = case
        else:
            case.mkdir()
            target = case / name
            target.write_bytes(mutated)
        assert run("info", bag=target) in (0, 1), how        # never an exception
        try:
            got, reader = _frames(target)
        except BagError:
            reported += 1
            continue
        if reader.warnings or reader.skipped or len(got) < N:
            reported += 1
        if chunks is not None:       # every frame of an undamaged chunk is read
            expected = {m for m in intact_messages(chunks, damage_start, damage_end)
                        if m[0] == TOPIC}
            assert expected <= got, (how, sorted(expected - got)[:3])
    capsys.readouterr()
    assert reported >= 10, f"only {reported} of 25 damaged {kind} bags were reported"


def test_non_cdr_image_topic_named_before_any_model_loads(tmp_path: Path) -> None:
    path = tmp_path / "wrong.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start()
        sid = w.register_schema(COMPRESSED_IMAGE, "ros2msg", b"")
        cid = w.register_channel(TOPIC, "wrong_format", sid)
        for i in range(3):
            w.add_message(cid, log_time=i, publish_time=i, data=b"\x00" * 16)
        w.finish()
    reader = open_bag(path)
    with pytest.raises(BagError, match=r"message encoding 'wrong_format'; expected 'cdr'"):
        find_topic(reader, None, IMAGE_TYPES, "image")


def test_foxglove_msgs_cdr_image_read_as_sensor_msgs(tmp_path: Path) -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    text = "builtin_interfaces/Time timestamp\nstring frame_id\nuint8[] data\nstring format\n"
    name = "foxglove_msgs/msg/CompressedImage"
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(text, name))
    cls = store.types[name]
    time_cls = store.types["builtin_interfaces/msg/Time"]
    png = cv2.imencode(".png", np.full((4, 5, 3), 7, np.uint8))[1]
    msg = cls(timestamp=time_cls(sec=12, nanosec=34), frame_id="cam", data=png, format="png")
    path = tmp_path / "fox_cdr.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start()
        sid = w.register_schema(name, "ros2msg", text.encode())
        cid = w.register_channel("/fox", "cdr", sid)
        w.add_message(cid, log_time=1, publish_time=1,
                      data=bytes(store.serialize_cdr(msg, name)))
        w.finish()
    reader = open_bag(path)
    assert reader.topics()["/fox"].msgtype == COMPRESSED_IMAGE
    [m] = list(reader.messages(["/fox"]))
    assert m.msgtype == COMPRESSED_IMAGE and m.msg.header.stamp.sec == 12
    assert m.msg.header.stamp.nanosec == 34 and m.msg.format == "png"
    src = FrameSource(reader, find_topic(reader, "/fox", IMAGE_TYPES, "image"))
    [(stamps, images)] = list(src.images(4))
    assert stamps == [12 * 10**9 + 34] and images[0].shape == (4, 5, 3)
