"""Hostile and damaged inputs for robustness tests and the fuzz benchmark (ROS-free).

- :func:`png_header_bomb` / :func:`jpeg_header_bomb`: tiny, well-formed headers declaring huge
  frames (decompression bombs: a few hundred bytes that would decode to gigabytes).
- :func:`mutate_image_bytes`: one random damage to an encoded frame (bit flips, truncation,
  spliced garbage, header size rewrites), seeded, for decoder fuzzing.
- :func:`mutate_file`: one random damage to a file (truncation, bit flips or garbage in a given
  byte range), seeded, for bag fuzzing.
- :func:`rewrite_mcap`: a bag's messages as an MCAP written by the mcap library (CRCs, indexes,
  small zstd/lz4/uncompressed chunks, or rosbag2-style per-message zstd);
  :func:`mcap_chunks` / :func:`intact_messages`: which messages lie outside a damaged range.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

__all__ = ["Mutation", "intact_messages", "jpeg_header_bomb", "jpeg_with_size", "mcap_chunks",
           "mutate_file", "mutate_image_bytes", "png_header_bomb", "rewrite_mcap"]

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def png_header_bomb(width: int = 100_000, height: int = 100_000) -> bytes:
    """A valid-looking RGB PNG (~110 bytes) whose IHDR declares ``width x height``."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\x00" * 64, 9)
    return (_PNG_MAGIC + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", idat)
            + _png_chunk(b"IEND", b""))


def jpeg_with_size(jpeg: bytes, width: int, height: int) -> bytes:
    """``jpeg`` with the width/height of its (first) SOF marker rewritten."""
    data = bytearray(jpeg)
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            raise ValueError(f"no JPEG marker at byte {i}")
        marker = data[i + 1]
        seg_len = struct.unpack(">H", bytes(data[i + 2:i + 4]))[0]
        if marker in (0xC0, 0xC1, 0xC2):
            data[i + 5:i + 9] = struct.pack(">HH", height, width)
            return bytes(data)
        i += 2 + seg_len
    raise ValueError("no SOF0/1/2 marker found")


def jpeg_header_bomb(width: int = 30_000, height: int = 30_000) -> bytes:
    """A ~600-byte baseline JPEG (an 8x8 grey image) whose SOF0 declares ``width x height``."""
    ok, enc = cv2.imencode(".jpg", np.full((8, 8, 3), 128, np.uint8))
    assert ok
    return jpeg_with_size(enc.tobytes(), width, height)


def mutate_image_bytes(data: bytes, rng: np.random.Generator) -> bytes:
    """One seeded random damage to an encoded image (see module doc)."""
    buf = bytearray(data)
    kind = int(rng.integers(0, 6))
    n = len(buf)
    if kind == 0 and n:                                   # bit flips anywhere
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(0, n))
            buf[i] ^= 1 << int(rng.integers(0, 8))
    elif kind == 1 and n:                                 # bit flips in the header
        for _ in range(int(rng.integers(1, 5))):
            i = int(rng.integers(0, min(n, 700)))
            buf[i] ^= 1 << int(rng.integers(0, 8))
    elif kind == 2:                                       # truncation
        buf = buf[:int(rng.integers(0, n + 1))]
    elif kind == 3:                                       # spliced garbage
        i = int(rng.integers(0, n + 1))
        buf[i:i + int(rng.integers(0, 64))] = rng.bytes(int(rng.integers(1, 256)))
    elif kind == 4 and n > 8:                             # random header size rewrite
        w, h = (int(v) for v in rng.integers(0, 65536, size=2))
        if buf.startswith(_PNG_MAGIC) and n >= 24:
            buf[16:24] = struct.pack(">II", w, h)
        else:
            try:
                buf = bytearray(jpeg_with_size(bytes(buf), w, h))
            except (ValueError, struct.error):
                buf[4:8] = struct.pack(">HH", h, w)
    else:                                                 # bytes duplicated / shuffled
        i = int(rng.integers(0, n + 1))
        j = int(rng.integers(i, n + 1))
        buf = buf[:i] + buf[i:j][::-1] + buf[i:]
    return bytes(buf)


class Mutation(NamedTuple):
    """A damaged copy: the bytes, what was done, and the byte range ``[start, end)`` it touched
    (truncation: from the cut to the original end)."""

    data: bytes
    description: str
    start: int
    end: int


def mutate_file(data: bytes, rng: np.random.Generator, *, start: int = 0,
                end: int | None = None) -> Mutation:
    """One seeded damage inside ``data[start:end]``: truncation, 1-3 bit flips or up to 1 KiB
    of garbage."""
    end = len(data) if end is None else end
    if end <= start:
        return Mutation(data, "unchanged (empty range)", 0, 0)
    kind = int(rng.integers(0, 3))
    buf = bytearray(data)
    if kind == 0:
        cut = int(rng.integers(start, end))
        return Mutation(bytes(buf[:cut]), f"truncated at {cut}", cut, len(data))
    if kind == 1:
        flips = sorted(int(i) for i in rng.integers(start, end, size=int(rng.integers(1, 4))))
        for i in flips:
            buf[i] ^= 1 << int(rng.integers(0, 8))
        return Mutation(bytes(buf), f"bits flipped at {flips}", flips[0], flips[-1] + 1)
    i = int(rng.integers(start, end))
    size = min(int(rng.integers(1, 1025)), len(buf) - i)
    buf[i:i + size] = rng.bytes(size)
    return Mutation(bytes(buf), f"{size} garbage bytes at {i}", i, i + size)


# -- bags -----------------------------------------------------------------------------------

def rewrite_mcap(src: Path | str, out_file: Path | str, *, compression: str = "zstd",
                 chunk_size: int = 64 * 1024, message_compression: str = "") -> int:
    """Rewrite the messages of bag ``src`` into one MCAP file with the mcap library (chunk CRCs,
    message indexes, statistics), ``compression`` ``zstd | lz4 | none`` per chunk, or each
    message compressed alone (``message_compression='zstd'``, rosbag2's MESSAGE mode).
    Returns the number of messages written."""
    from mcap.writer import CompressionType, Writer

    from .bag.mcap_stream import _zstd
    from .bag.messages import typestore
    from .bag.reader import open_bag

    reader = open_bag(src)
    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
             "none": CompressionType.NONE}
    ts = typestore()
    n = 0
    with open(out_file, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=kinds[compression])
        w.start(profile="ros2", library="roadside-perception fuzzing")
        channels: dict[str, int] = {}
        for info in reader.topics().values():
            text = ts.generate_msgdef(info.msgtype, ros_version=2)[0]
            sid = w.register_schema(info.msgtype, "ros2msg", text.encode())
            channels[info.topic] = w.register_channel(info.topic, "cdr", sid)
        for m in reader.messages(raw=True):
            data = bytes(m.msg)
            if message_compression == "zstd":
                data = _zstd().compress(data)
            w.add_message(channels[m.topic], log_time=m.stamp_ns, publish_time=m.stamp_ns,
                          data=data, sequence=n)
            n += 1
        w.finish()
    return n


def mcap_chunks(path: Path | str) -> list[tuple[int, int, list[tuple[str, int]]]]:
    """``(start, end, [(topic, log_time_ns), ...])`` per chunk of an intact MCAP file (the
    byte range of each chunk record and the messages in it), from the summary."""
    from mcap.reader import ReadDataStream, breakup_chunk, make_reader
    from mcap.records import Chunk, Message

    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None, f"{path} has no summary"
        topics = {cid: ch.topic for cid, ch in summary.channels.items()}
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            msgs = [(topics[r.channel_id], r.log_time) for r in breakup_chunk(chunk)
                    if isinstance(r, Message)]
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, msgs))
    return out


def intact_messages(chunks: list[tuple[int, int, list[tuple[str, int]]]], damage_start: int,
                    damage_end: int) -> set[tuple[str, int]]:
    """Messages of the chunks that lie wholly outside the damaged byte range."""
    return {m for start, end, msgs in chunks
            if end <= damage_start or start >= damage_end for m in msgs}
