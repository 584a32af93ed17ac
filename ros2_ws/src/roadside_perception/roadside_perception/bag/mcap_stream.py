"""Sequential, damage-tolerant MCAP record reading (mcap library records; no summary needed).

The reader walks the data section record by record from the start of the file, so it works on
files without a footer or summary (a recorder that was killed, a copy cut short).

Damage does not end the walk:

- a chunk that fails to decompress (zstd/lz4: a :class:`~rp.errors.BagError` naming file, chunk
  and offset), fails its CRC, or holds an unreadable record is dropped as a whole (its messages
  are counted from the MessageIndex records that follow it) and the walk goes on with the next
  record;
- a record that is unsound (unknown opcode, a length running past the end of the file, a body
  that does not parse) makes the reader *resynchronise*: it scans forward for the next byte
  position that starts a well-formed chunk (opcode, length, compression name and records length
  all consistent) and resumes there.

Each damaged region is one :class:`Damage` in :attr:`McapStream.damage`. The walk ends at the
footer (``end.clean``) or at the end of the file (truncated: records inside an *uncompressed*
chunk cut short are still returned up to the last complete one).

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
from mcap.records import Channel, Message, Schema, Statistics

from ..errors import BagError

MAGIC = b"\x89MCAP0\r\n"
_CHUNK_HEAD = struct.Struct("<QQQI")  # message_start_time, message_end_time, size, crc
_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)
_COMPRESSIONS = (b"", b"lz4", b"zstd")
#: a chunk declaring more uncompressed bytes than this is treated as damaged
MAX_CHUNK_BYTES = 1 << 30
_SCAN_BLOCK = 4 << 20
_RECORD_ERRORS = (McapError, struct.error, UnicodeDecodeError, ValueError, KeyError,
                  IndexError, OverflowError, MemoryError)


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


class Damage(NamedTuple):
    """A damaged region that was skipped: where, why, the messages in it (None: unknown) and
    where reading resumed (None: nothing sound after it)."""

    byte_offset: int
    reason: str
    messages_lost: int | None
    resumed_at: int | None


class McapStream:
    """Iterate the messages of one MCAP file; ``end`` and ``damage`` are set while iterating."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.end: StreamEnd | None = None
        self.damage: list[Damage] = []
        self.statistics: Statistics | None = None
        self.unknown_channel_records = 0
        self._chunk_no = 0
        self._chunk_len: int | None = None
        self._kept = self._indexed = 0
        self._counting: int | None = None     # index into damage whose lost count grows

    def messages(self) -> Iterator[RawMessage]:
        size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                self.end = StreamEnd(False, 0, "not an MCAP file (bad magic)")
                return
            self._preload_summary(f, size)
            f.seek(len(MAGIC))
            yield from self._walk(f, size)

    def _preload_summary(self, f: BinaryIO, size: int) -> None:
        """Schemas and channels from the summary section, if the footer is sound: a damaged
        chunk that held the only copy of a channel record then loses only its own messages."""
        tail = 9 + 20 + len(MAGIC)
        if size < len(MAGIC) + tail:
            return
        f.seek(size - tail)
        foot = f.read(tail)
        if foot[-len(MAGIC):] != MAGIC or foot[0] != Opcode.FOOTER:
            return
        (summary_start,) = struct.unpack_from("<Q", foot, 9)
        if not len(MAGIC) <= summary_start < size - tail:
            return
        f.seek(summary_start)
        while f.tell() < size - tail:
            head = f.read(9)
            if len(head) < 9:
                return
            opcode, length = struct.unpack("<BQ", head)
            if f.tell() + length > size - tail:
                return
            body = f.read(length)
            if opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                try:
                    self._record(opcode, body)
                except _RECORD_ERRORS:
                    return
        self._counting = None

    # -- the walk -------------------------------------------------------------------------
    def _walk(self, f: BinaryIO, size: int) -> Iterator[RawMessage]:
        while True:
            offset = f.tell()
            head = f.read(9)
            if len(head) < 9:
                self.end = StreamEnd(False, offset, "file ends without an MCAP footer "
                                     "(truncated)" if not head else "truncated record header")
                return
            opcode, length = struct.unpack("<BQ", head)
            if opcode not in _KNOWN_OPCODES or opcode == 0:
                self._resync(f, size, offset, f"unknown record opcode 0x{opcode:02x}")
                if self.end is not None:
                    return
                continue
            if offset + 9 + length > size:
                if opcode == Opcode.CHUNK:      # the last chunk, cut short
                    body = f.read(size - offset - 9)
                    yield from self._chunk(body, length, offset)
                    if self.end is None:
                        self.end = StreamEnd(False, offset, f"chunk cut short: {len(body)} of "
                                             f"{length} bytes")
                    return
                self._resync(f, size, offset, f"record (opcode 0x{opcode:02x}) of {length} "
                             f"bytes runs past the end of the file ({size} bytes)")
                if self.end is not None:
                    return
                continue
            body = f.read(length)
            if opcode == Opcode.CHUNK:
                self._counting = None
                n_damage = len(self.damage)
                yield from self._chunk(body, length, offset)
                if len(self.damage) > n_damage or self._chunk_len not in (None, length):
                    self._after_bad_chunk(f, size, offset, length)
                    if self.end is not None:
                        return
                continue
            if opcode == Opcode.FOOTER:
                self.end = StreamEnd(True, f.tell(), "footer")
                return
            try:
                msg = self._record(opcode, body)
            except _RECORD_ERRORS as err:
                self._resync(f, size, offset, f"unreadable record (opcode 0x{opcode:02x}): "
                             f"{err!r}")
                if self.end is not None:
                    return
                continue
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
        elif opcode == Opcode.MESSAGE_INDEX:
            if self._counting is not None and len(body) >= 6:
                (records_len,) = struct.unpack_from("<I", body, 2)
                self._indexed += records_len // 16
                d = self.damage[self._counting]
                self.damage[self._counting] = d._replace(
                    messages_lost=max(0, self._indexed - self._kept))
            return None
        elif opcode == Opcode.STATISTICS:
            self.statistics = Statistics.read(stream)
        if opcode != Opcode.MESSAGE_INDEX:
            self._counting = None
        return None

    def _damaged(self, offset: int, reason: str, resumed_at: int | None, kept: int) -> None:
        """A damaged chunk; the MessageIndex records after it say how many messages it held
        (``kept`` of them were read)."""
        self.damage.append(Damage(offset, reason, None, resumed_at))
        self._counting = len(self.damage) - 1
        self._kept, self._indexed = kept, 0

    # -- chunks ---------------------------------------------------------------------------
    def _chunk(self, body: bytes, length: int, offset: int) -> Iterator[RawMessage]:
        """Messages of one chunk; a damaged chunk is recorded in ``damage`` and skipped
        (the records before an unreadable one in an uncompressed chunk are kept)."""
        self._chunk_no += 1
        where = f"{self.path}: chunk {self._chunk_no} at byte {offset}"
        complete = len(body) >= length
        end = offset + 9 + length if complete else None
        try:
            _, _, usize, crc = _CHUNK_HEAD.unpack_from(body, 0)
            (clen,) = struct.unpack_from("<I", body, _CHUNK_HEAD.size)
            pos = _CHUNK_HEAD.size + 4
            compression = body[pos:pos + clen].decode()
            pos += clen
            (rlen,) = struct.unpack_from("<Q", body, pos)
            pos += 8
            self._chunk_len = pos + rlen
        except (struct.error, UnicodeDecodeError):
            self._chunk_len = None
            if complete:
                self._damaged(offset, f"{where}: chunk header unreadable", end, 0)
            else:
                self.end = StreamEnd(False, offset, f"{where}: chunk header cut short")
            return
        records = body[pos:pos + rlen]
        if complete and len(records) != rlen:
            self._damaged(offset, f"{where}: records length {rlen} exceeds the chunk", end, 0)
            return
        if not complete and compression:
            self.end = StreamEnd(False, offset, f"{where}: compressed ({compression!r}) chunk "
                                 f"cut short: {len(body)} of {length} bytes")
            return
        if compression:
            try:
                records = _decompress(records, compression, usize, where)
            except BagError as err:
                self._damaged(offset, str(err), end, 0)
                return
        if complete and crc and zlib.crc32(records) != crc:
            self._damaged(offset, f"{where}: chunk fails its CRC", end, 0)
            return
        yield from self._chunk_records(records, offset + 9 + pos, offset, where, end)

    def _chunk_records(self, records: bytes, data_start: int, offset: int, where: str,
                       end: int | None) -> list[RawMessage]:
        msgs: list[RawMessage] = []
        pos = 0
        while pos + 9 <= len(records):
            opcode, length = struct.unpack_from("<BQ", records, pos)
            start = pos + 9
            if start + length > len(records):
                break
            try:
                msg = self._record(opcode, records[start:start + length])
            except _RECORD_ERRORS as err:
                reason = f"{where}: unreadable record at byte {data_start + pos}: {err!r}"
                if end is None:
                    self.end = StreamEnd(False, data_start + pos, reason)
                else:
                    self._damaged(offset, reason, end, len(msgs))
                return msgs
            pos = start + length
            if msg is not None:
                msgs.append(msg)
        if end is None:
            self.end = StreamEnd(False, data_start + pos, f"{where}: chunk cut short "
                                 f"(file truncated)")
        elif pos != len(records):
            self._damaged(offset, f"{where}: chunk records do not fill the chunk (corrupt)",
                          end, len(msgs))
        return msgs

    # -- resynchronisation ----------------------------------------------------------------
    def _after_bad_chunk(self, f: BinaryIO, size: int, offset: int, length: int) -> None:
        """Where to go on after a damaged chunk: its declared end if a sound record starts
        there (the damage was inside), else the end its header implies, else a scan."""
        for cand in (offset + 9 + length,
                     None if self._chunk_len is None else offset + 9 + self._chunk_len):
            if cand is not None and _sound_record_at(f, cand, size):
                f.seek(cand)
                return
        found = _find_chunk(f, offset + 1, size)
        if found is None:
            self.end = StreamEnd(False, offset, f"{self.path}: nothing sound after the damaged "
                                 f"chunk at byte {offset}")
            return
        d = self.damage[-1] if self.damage and self.damage[-1].byte_offset == offset else None
        if d is None:
            self.damage.append(Damage(offset, f"{self.path}: chunk {self._chunk_no} at byte "
                                      f"{offset}: length field inconsistent", 0, found))
        else:
            self.damage[-1] = d._replace(resumed_at=found)
        self._counting = None
        f.seek(found)


    def _resync(self, f: BinaryIO, size: int, offset: int, reason: str) -> None:
        """Seek to the next well-formed chunk after ``offset``; ``end`` if there is none."""
        found = _find_chunk(f, offset + 1, size)
        where = f"{self.path}: byte {offset}"
        if found is None:
            self.damage.append(Damage(offset, f"{where}: {reason}; no intact chunk after it",
                                      None, None))
            self.end = StreamEnd(False, offset, f"{reason}; no intact chunk after it")
            return
        self.damage.append(Damage(offset, f"{where}: {reason}; skipped {found - offset} bytes "
                                  f"to the next chunk at byte {found}", None, found))
        self._counting = None
        f.seek(found)


def _find_chunk(f: BinaryIO, start: int, size: int) -> int | None:
    """Offset of the first byte >= start where a consistent chunk record begins."""
    pos = start
    while pos < size:
        f.seek(pos)
        block = f.read(_SCAN_BLOCK + 128)
        if not block:
            return None
        i = block.find(b"\x06")
        while 0 <= i < min(len(block), _SCAN_BLOCK):
            if _chunk_at(block, i, pos + i, size):
                return pos + i
            i = block.find(b"\x06", i + 1)
        pos += _SCAN_BLOCK
    return None


def _sound_record_at(f: BinaryIO, pos: int, size: int) -> bool:
    """Whether a record that may follow a chunk (chunk, message index, data end, footer)
    starts at ``pos`` and is self-consistent."""
    if pos == size:
        return True              # the file ends right after it (no footer: truncated later)
    if pos + 9 > size:
        return False
    f.seek(pos)
    head = f.read(9 + 64)
    opcode, length = struct.unpack_from("<BQ", head, 0)
    if pos + 9 + length > size:
        return False
    if opcode == Opcode.CHUNK:
        return _chunk_at(head, 0, pos, size)
    if opcode == Opcode.MESSAGE_INDEX:
        if len(head) < 15:
            return False
        (records_len,) = struct.unpack_from("<I", head, 11)
        return length == 6 + records_len and records_len % 16 == 0
    if opcode == Opcode.DATA_END:
        return length == 4
    if opcode == Opcode.FOOTER:
        return length == 20
    return False


def _chunk_at(block: bytes, i: int, file_pos: int, size: int) -> bool:
    try:
        (length,) = struct.unpack_from("<Q", block, i + 1)
        (clen,) = struct.unpack_from("<I", block, i + 9 + _CHUNK_HEAD.size)
        if clen > 8 or file_pos + 9 + length > size:
            return False
        name_at = i + 9 + _CHUNK_HEAD.size + 4
        if bytes(block[name_at:name_at + clen]) not in _COMPRESSIONS:
            return False
        (rlen,) = struct.unpack_from("<Q", block, name_at + clen)
    except struct.error:
        return False
    return length == _CHUNK_HEAD.size + 4 + clen + 8 + rlen


def _decompress(data: bytes, compression: str, usize: int, where: str) -> bytes:
    """Decompress chunk records; BagError naming the chunk on any failure."""
    if compression not in ("lz4", "zstd"):
        raise BagError(f"{where}: unsupported chunk compression {compression!r}; expected '',"
                       " 'lz4' or 'zstd'")
    if usize > MAX_CHUNK_BYTES:
        raise BagError(f"{where}: chunk declares {usize} uncompressed bytes (limit "
                       f"{MAX_CHUNK_BYTES}); damaged header")
    try:
        if compression == "lz4":
            import lz4.frame  # type: ignore[import-untyped]

            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=usize + 1)
        else:
            out = _zstd().ZstdDecompressor().decompress(data, max_length=usize + 1)
    except Exception as err:  # noqa: BLE001 - zstd/lz4 raise their own error types
        raise BagError(f"{where}: {compression} decompression failed "
                       f"({type(err).__name__}: {err})") from err
    if len(out) != usize:
        raise BagError(f"{where}: {compression} data decompressed to {len(out)}"
                       f"{'+' if len(out) > usize else ''} bytes; the chunk declares {usize}")
    return bytes(out)


def _zstd():  # type: ignore[no-untyped-def]
    try:
        from compression import zstd  # type: ignore[import-not-found]
    except ImportError:
        from backports import zstd  # type: ignore[import-not-found,no-redef]
    return zstd


def decompress_message(data: bytes, compression: str, where: str) -> bytes:
    """One message of a rosbag2 ``compression_mode: MESSAGE`` bag (a whole zstd/lz4 frame)."""
    try:
        if compression == "zstd":
            return bytes(_zstd().decompress(data))
        if compression == "lz4":
            import lz4.frame

            return bytes(lz4.frame.decompress(data))
    except Exception as err:  # noqa: BLE001
        raise BagError(f"{where}: {compression} message decompression failed "
                       f"({type(err).__name__}: {err})") from err
    raise BagError(f"{where}: unsupported message compression {compression!r}; expected "
                   "'zstd' or 'lz4'")
