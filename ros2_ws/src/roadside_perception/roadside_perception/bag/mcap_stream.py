"""Sequential, damage-tolerant MCAP record reading (mcap library records; no summary needed).

The reader walks the data section record by record from the start of the file, so it works on
files without a footer or summary (a recorder that was killed, a copy cut short). It stops at the
first record that is incomplete or unsound and reports the byte offset of that record. Records
inside an *uncompressed* chunk that was cut short are still returned up to the last complete one;
a compressed chunk that is cut short or fails its CRC is dropped as a whole.

Offsets are file byte offsets; times are the MCAP ``log_time`` in integer nanoseconds.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from io import BytesIO
from pathlib import Path
from typing import BinaryIO, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Message, Schema

MAGIC = b"\x89MCAP0\r\n"
_CHUNK_HEAD = struct.Struct("<QQQI")  # message_start_time, message_end_time, size, crc


class RawMessage(NamedTuple):
    """One message record with its channel and schema resolved."""

    channel: Channel
    schema: Schema | None
    log_time_ns: int
    data: bytes


class StreamEnd(NamedTuple):
    """How the walk ended: ``clean`` (footer reached) or where and why it stopped."""

    clean: bool
    byte_offset: int
    reason: str


class McapStream:
    """Iterate the messages of one MCAP file; ``end`` is set once iteration finishes."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.end: StreamEnd | None = None
        self.unknown_channel_records = 0
        self._inner_pos = 0

    def messages(self) -> Iterator[RawMessage]:
        size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                self.end = StreamEnd(False, 0, "not an MCAP file (bad magic)")
                return
            yield from self._walk(f, size)

    def _walk(self, f: BinaryIO, size: int) -> Iterator[RawMessage]:
        while True:
            offset = f.tell()
            head = f.read(9)
            if len(head) < 9:
                self.end = StreamEnd(False, offset, "file ends without an MCAP footer "
                                     "(truncated)" if not head else "truncated record header")
                return
            opcode, length = struct.unpack("<BQ", head)
            body = f.read(min(length, max(size - offset - 9, 0)))
            if opcode == Opcode.CHUNK:
                yield from self._chunk(body, length, offset)
                if self.end is not None:
                    return
                continue
            if len(body) < length:
                self.end = StreamEnd(False, offset, f"record (opcode 0x{opcode:02x}) cut short: "
                                     f"{len(body)} of {length} bytes")
                return
            if opcode == Opcode.FOOTER:
                self.end = StreamEnd(True, f.tell(), "footer")
                return
            try:
                msg = self._record(opcode, body)
            except (McapError, struct.error, UnicodeDecodeError, ValueError) as err:
                self.end = StreamEnd(False, offset, f"unreadable record (opcode 0x{opcode:02x}): "
                                     f"{err!r}")
                return
            if msg is not None:
                yield msg

    def _record(self, opcode: int, body: bytes) -> RawMessage | None:
        stream = ReadDataStream(BytesIO(body))
        if opcode == Opcode.SCHEMA:
            schema = Schema.read(stream)
            self.schemas[schema.id] = schema
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(stream)
            self.channels[channel.id] = channel
        elif opcode == Opcode.MESSAGE:
            rec = Message.read(stream, len(body))
            channel = self.channels.get(rec.channel_id)
            if channel is None:
                self.unknown_channel_records += 1
                return None
            return RawMessage(channel, self.schemas.get(channel.schema_id), rec.log_time,
                              bytes(rec.data))
        return None

    def _chunk(self, body: bytes, length: int, offset: int) -> Iterator[RawMessage]:
        """Messages of one chunk; sets ``end`` if the chunk is cut short or unsound."""
        try:
            _, _, usize, crc = _CHUNK_HEAD.unpack_from(body, 0)
            (clen,) = struct.unpack_from("<I", body, _CHUNK_HEAD.size)
            pos = _CHUNK_HEAD.size + 4
            compression = body[pos:pos + clen].decode()
            pos += clen
            (rlen,) = struct.unpack_from("<Q", body, pos)
            pos += 8
        except (struct.error, UnicodeDecodeError):
            self.end = StreamEnd(False, offset, "chunk header cut short")
            return
        records = body[pos:pos + rlen]
        complete = len(body) >= length and len(records) == rlen
        if complete and compression:
            try:
                records = _decompress(records, compression)
            except (ValueError, RuntimeError, OSError) as err:
                self.end = StreamEnd(False, offset, f"chunk at byte {offset} fails to "
                                     f"decompress ({compression!r}): {err}")
                return
        if complete and crc and zlib.crc32(records) != crc:
            self.end = StreamEnd(False, offset, f"chunk at byte {offset} fails its CRC")
            return
        if not complete and compression:
            self.end = StreamEnd(False, offset, f"compressed ({compression!r}) chunk cut short: "
                                 f"{len(body)} of {length} bytes")
            return
        data_start = offset + 9 + pos
        yield from self._chunk_records(records, data_start, usize if complete else None)
        if self.end is None and not complete:
            self.end = StreamEnd(False, data_start + self._inner_pos, "chunk cut short: "
                                 f"{len(body)} of {length} bytes")

    def _chunk_records(self, records: bytes, data_start: int,
                       usize: int | None) -> Iterator[RawMessage]:
        self._inner_pos = 0
        while self._inner_pos + 9 <= len(records):
            opcode, length = struct.unpack_from("<BQ", records, self._inner_pos)
            start = self._inner_pos + 9
            if start + length > len(records):
                break
            try:
                msg = self._record(opcode, records[start:start + length])
            except (McapError, struct.error, UnicodeDecodeError, ValueError) as err:
                self.end = StreamEnd(False, data_start + self._inner_pos,
                                     f"unreadable record in chunk: {err!r}")
                return
            self._inner_pos = start + length
            if msg is not None:
                yield msg
        if usize is not None and self._inner_pos != len(records):
            self.end = StreamEnd(False, data_start + self._inner_pos,
                                 "chunk records do not fill the chunk (corrupt)")


def _decompress(data: bytes, compression: str) -> bytes:
    if compression == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        return bytes(lz4.frame.decompress(data))
    if compression == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]
        except ImportError:
            from backports import zstd  # type: ignore[import-not-found,no-redef]
        return bytes(zstd.decompress(data))
    raise ValueError(f"unsupported chunk compression {compression!r}; expected '', lz4 or zstd")
