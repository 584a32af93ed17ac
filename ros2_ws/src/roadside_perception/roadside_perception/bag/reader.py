"""Read rosbag2 directories (MCAP or sqlite3 storage) and bare ``.mcap`` files; no rclpy.

``open_bag(path)`` accepts:

- a rosbag2 directory with ``metadata.yaml`` (storage ``mcap`` or ``sqlite3``);
- a directory holding ``*.mcap`` files but no ``metadata.yaml`` (a recorder that was killed);
- a bare ``.mcap`` file.

MCAP data is walked sequentially (:mod:`.mcap_stream`), so a truncated or damaged file is read
as far as it is sound and :attr:`BagReader.stopped_at` says where reading stopped (file, byte
offset, messages read, reason). sqlite3 storage is read with ``rosbags.rosbag2.Reader``.
Messages are deserialised with the rosbags ROS 2 Jazzy typestore; types not in it are
registered from the schema stored in the file. Messages whose declared encoding is not ``cdr``
or that fail to decode are skipped and counted in :attr:`BagReader.skipped` (topic -> reason ->
count). ``BagMessage.stamp_ns`` is the bag (log) time in integer nanoseconds.
"""

from __future__ import annotations

import logging
import sqlite3
from collections import Counter, defaultdict
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from ..errors import BagError
from .mcap_stream import McapStream
from .messages import typestore as jazzy_typestore

log = logging.getLogger(__name__)


class TopicInfo(NamedTuple):
    """One topic of a bag: type, message count and first/last bag stamps (ns)."""

    topic: str
    msgtype: str
    count: int
    first_stamp_ns: int | None
    last_stamp_ns: int | None
    serialization_format: str = "cdr"

    @property
    def duration_s(self) -> float:
        if self.first_stamp_ns is None or self.last_stamp_ns is None:
            return 0.0
        return (self.last_stamp_ns - self.first_stamp_ns) * 1e-9

    @property
    def rate_hz(self) -> float | None:
        """Mean message rate, ``(count - 1) / duration``; None with < 2 messages."""
        d = self.duration_s
        return (self.count - 1) / d if self.count > 1 and d > 0 else None


class BagMessage(NamedTuple):
    """One message: ``msg`` is a typestore dataclass, or the CDR bytes when read raw."""

    topic: str
    msgtype: str
    stamp_ns: int
    msg: Any


class StoppedAt(NamedTuple):
    """Where reading stopped before the end of a damaged file."""

    file: str
    byte_offset: int | None
    messages_read: int
    reason: str

    def describe(self) -> str:
        where = f"byte {self.byte_offset}" if self.byte_offset is not None else "unknown offset"
        return (f"{self.file}: stopped at {where} after {self.messages_read} messages "
                f"({self.reason})")


class _Raw(NamedTuple):
    topic: str
    msgtype: str
    encoding: str
    schema: tuple[str, str] | None  # (encoding, text)
    stamp_ns: int
    data: bytes | memoryview


class BagReader:
    """A bag opened by :func:`open_bag`; iterate with :meth:`messages`."""

    def __init__(self, path: Path, storage: str, files: list[Path]) -> None:
        self.path = path
        self.storage = storage
        self.files = files
        self.stopped_at: StoppedAt | None = None
        self._stop: StoppedAt | None = None
        self.skipped: dict[str, Counter[str]] = defaultdict(Counter)
        self._topics: dict[str, TopicInfo] | None = None
        self._typestore: Typestore = jazzy_typestore()
        self._own_store = False
        self._bad_types: dict[str, str] = {}

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    # -- topics --------------------------------------------------------------------------
    def topics(self) -> dict[str, TopicInfo]:
        """Topics with types, counts and stamps (one pass over the data, cached)."""
        if self._topics is None:
            types: dict[str, tuple[str, str]] = {}
            counts: Counter[str] = Counter()
            first: dict[str, int] = {}
            last: dict[str, int] = {}
            for raw in self._raw(None, declared=types):
                counts[raw.topic] += 1
                first[raw.topic] = min(first.get(raw.topic, raw.stamp_ns), raw.stamp_ns)
                last[raw.topic] = max(last.get(raw.topic, raw.stamp_ns), raw.stamp_ns)
            self._topics = {
                t: TopicInfo(t, mt, counts[t], first.get(t), last.get(t), enc)
                for t, (mt, enc) in sorted(types.items())}
        return self._topics

    def time_range_ns(self) -> tuple[int, int] | None:
        stamps = [(i.first_stamp_ns, i.last_stamp_ns) for i in self.topics().values()
                  if i.first_stamp_ns is not None and i.last_stamp_ns is not None]
        if not stamps:
            return None
        return min(s[0] for s in stamps), max(s[1] for s in stamps)

    def require_topic(self, topic: str, msgtypes: Iterable[str] | None = None) -> TopicInfo:
        """The topic's info; BagError listing the topics present if missing or of another type."""
        topics = self.topics()
        if topic not in topics:
            present = ", ".join(f"{t} [{i.msgtype}]" for t, i in topics.items()) or "none"
            raise BagError(f"bag {str(self.path)!r} has no topic {topic!r}; present: {present}")
        info = topics[topic]
        allowed = list(msgtypes or [])
        if allowed and info.msgtype not in allowed:
            raise BagError(f"topic {topic!r} in {str(self.path)!r} has type {info.msgtype!r}; "
                           f"expected one of {allowed}")
        return info

    # -- messages ------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None, *,
                 raw: bool = False) -> Iterator[BagMessage]:
        """Messages of ``topics`` (all when None) in file order; skips and counts bad ones."""
        wanted: set[str] | None = None
        if topics is not None:
            wanted = set(topics)
            for t in sorted(wanted):
                self.require_topic(t)
        for rec in self._raw(wanted):
            if rec.encoding != "cdr":
                self.skipped[rec.topic][f"encoding {rec.encoding!r} (expected 'cdr')"] += 1
                continue
            if raw:
                yield BagMessage(rec.topic, rec.msgtype, rec.stamp_ns, rec.data)
                continue
            msg = self._decode(rec)
            if msg is not None:
                yield BagMessage(rec.topic, rec.msgtype, rec.stamp_ns, msg)

    def _decode(self, rec: _Raw) -> Any | None:
        if rec.msgtype not in self._typestore.types and not self._register(rec):
            self.skipped[rec.topic][f"unknown type {rec.msgtype!r}: "
                                    f"{self._bad_types[rec.msgtype]}"] += 1
            return None
        try:
            return self._typestore.deserialize_cdr(rec.data, rec.msgtype)
        except Exception as err:  # noqa: BLE001 - rosbags raises assorted errors on bad CDR
            self.skipped[rec.topic][f"decode failed ({type(err).__name__})"] += 1
            log.debug("decode of %s at %d failed: %r", rec.topic, rec.stamp_ns, err)
            return None

    def _register(self, rec: _Raw) -> bool:
        if rec.msgtype in self._bad_types:
            return False
        if rec.schema is None:
            self._bad_types[rec.msgtype] = "no schema stored"
            return False
        encoding, text = rec.schema
        try:
            if encoding == "ros2idl":
                typs = get_types_from_idl(text)
            else:
                typs = get_types_from_msg(text, rec.msgtype)
            if not self._own_store:
                self._typestore = get_typestore(Stores.ROS2_JAZZY)
                self._own_store = True
            self._typestore.register(typs)
        except Exception as err:  # noqa: BLE001 - rosbags' parser raises several types
            self._bad_types[rec.msgtype] = f"schema ({encoding}) not parsed: {err}"
            return False
        return rec.msgtype in self._typestore.types

    # -- backends ------------------------------------------------------------------------
    def _raw(self, wanted: set[str] | None,
             declared: dict[str, tuple[str, str]] | None = None) -> Iterator[_Raw]:
        # stopped_at is only updated by a pass that reaches the end (an early break keeps it)
        self._stop = None
        read = 0
        source = self._raw_sqlite3 if self.storage == "sqlite3" else self._raw_mcap
        for rec in source(declared):
            read += 1
            if wanted is None or rec.topic in wanted:
                yield rec
        self.stopped_at = None if self._stop is None else self._stop._replace(messages_read=read)
        if self.stopped_at is not None:
            log.warning("%s", self.stopped_at.describe())

    def _raw_mcap(self, declared: dict[str, tuple[str, str]] | None) -> Iterator[_Raw]:
        for file in self.files:
            stream = McapStream(file)
            for m in stream.messages():
                schema = ((m.schema.encoding, m.schema.data.decode(errors="replace"))
                          if m.schema is not None else None)
                msgtype = m.schema.name if m.schema is not None else ""
                yield _Raw(m.channel.topic, msgtype, m.channel.message_encoding, schema,
                           m.log_time_ns, m.data)
            if declared is not None:
                for ch in stream.channels.values():
                    sch = stream.schemas.get(ch.schema_id)
                    declared.setdefault(ch.topic, (sch.name if sch else "",
                                                   ch.message_encoding))
            end = stream.end
            if end is not None and not end.clean:
                self._stop = StoppedAt(str(file), end.byte_offset, 0, end.reason)
                return

    def _raw_sqlite3(self, declared: dict[str, tuple[str, str]] | None) -> Iterator[_Raw]:
        try:
            with Reader(self.path) as reader:
                conns = {c.id: c for c in reader.connections}
                if declared is not None:
                    for c in conns.values():
                        declared.setdefault(c.topic, (c.msgtype, _fmt(c)))
                for conn, stamp, data in reader.messages():
                    schema = (("ros2idl" if conn.msgdef.format.name == "IDL" else "ros2msg",
                               conn.msgdef.data) if conn.msgdef.data else None)
                    yield _Raw(conn.topic, conn.msgtype, _fmt(conn), schema, stamp, data)
        except (ReaderError, sqlite3.DatabaseError) as err:
            self._stop = StoppedAt(str(self.path), None, 0, f"{type(err).__name__}: {err}")


def _fmt(conn: Any) -> str:
    return str(getattr(conn.ext, "serialization_format", "cdr"))


def open_bag(path: Path | str) -> BagReader:
    """Open a rosbag2 directory (mcap/sqlite3), a directory of ``.mcap`` files or a ``.mcap``."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"bag {str(p)!r} does not exist; expected a rosbag2 directory or .mcap")
    if p.is_file():
        if p.suffix != ".mcap":
            raise BagError(f"bag file {str(p)!r} is not a .mcap file; expected a rosbag2 "
                           "directory or a bare .mcap")
        return BagReader(p, "mcap", [p])
    meta = p / "metadata.yaml"
    if not meta.exists():
        mcaps = sorted(p.glob("*.mcap"))
        if mcaps:
            log.warning("%s has no metadata.yaml; reading its %d .mcap file(s)", p, len(mcaps))
            return BagReader(p, "mcap", mcaps)
        raise BagError(f"directory {str(p)!r} has no metadata.yaml and no .mcap files; "
                       "expected a rosbag2 directory")
    storage, files = _parse_metadata(meta)
    return BagReader(p, storage, [p / f for f in files])


def _parse_metadata(meta: Path) -> tuple[str, list[str]]:
    try:
        doc = yaml.safe_load(meta.read_text())
        info = doc["rosbag2_bagfile_information"]
        storage = str(info["storage_identifier"])
        files = [str(f) for f in info.get("relative_file_paths", [])]
    except (yaml.YAMLError, KeyError, TypeError, OSError) as err:
        raise BagError(f"{str(meta)!r}: unreadable rosbag2 metadata "
                       f"(key rosbag2_bagfile_information.storage_identifier): {err}") from err
    if storage not in ("mcap", "sqlite3"):
        raise BagError(f"{str(meta)!r}: storage_identifier {storage!r}; expected 'mcap' or "
                       "'sqlite3'")
    if info.get("compression_mode"):
        raise BagError(f"{str(meta)!r}: compression_mode {info['compression_mode']!r} "
                       "(file/message compression) is not supported; expected none")
    return storage, files
