"""Read rosbag2 directories (MCAP or sqlite3 storage) and bare ``.mcap`` files; no rclpy.

``open_bag(path)`` accepts:

- a rosbag2 directory with ``metadata.yaml`` (storage ``mcap`` or ``sqlite3``);
- a directory holding ``*.mcap`` files but no ``metadata.yaml`` (a recorder that was killed);
- a bare ``.mcap`` file.

- a directory holding ``*.db3`` files but no ``metadata.yaml``.

MCAP data is walked sequentially (:mod:`.mcap_stream`): a damaged chunk is skipped and reading
resumes at the next intact chunk (:attr:`BagReader.damaged`, with the messages lost where the
file's index says), a truncated file is read as far as it is sound and
:attr:`BagReader.stopped_at` says where reading stopped (file, byte offset, messages read,
reason). sqlite3 storage is read with plain SQL (:mod:`.sqlite_stream`): every row of the
``messages`` table, whatever the QoS metadata says. After a full pass the per-topic counts are
checked against ``metadata.yaml`` (and MCAP's statistics record). rosbag2's per-message
compression (``compression_mode: MESSAGE``, zstd or lz4) is undone message by message.

Messages are deserialised with the rosbags ROS 2 Jazzy typestore; types not in it are
registered from the schema stored in the file. Foxglove images (``foxglove.CompressedImage`` /
``RawImage`` in JSON, or ``foxglove_msgs`` CDR) are read as their ``sensor_msgs`` equivalents
(:mod:`.foxglove`). Messages in another encoding or that fail to decode are skipped and counted
in :attr:`BagReader.skipped` (topic -> reason -> count). ``BagMessage.stamp_ns`` is the bag
(log) time in integer nanoseconds.

Every problem found (damage, count mismatches, undecodable encodings) is one line in
:attr:`BagReader.warnings`, logged once (``logging`` WARNING) however many passes are made.
Every problem with ``metadata.yaml`` itself (undecodable bytes, missing keys, data files that are
missing or lie outside the bag directory) is a one-line :class:`BagError`.
"""

from __future__ import annotations

import logging
from collections import Counter, defaultdict
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from ..errors import BagError
from . import foxglove
from .mcap_stream import Damage, McapStream, decompress_message
from .messages import typestore as jazzy_typestore
from .sqlite_stream import Sqlite3Stream

log = logging.getLogger(__name__)


class TopicInfo(NamedTuple):
    """One topic of a bag: type, message count and first/last bag stamps (ns)."""

    topic: str
    msgtype: str
    count: int
    first_stamp_ns: int | None
    last_stamp_ns: int | None
    serialization_format: str = "cdr"
    stored_type: str = ""   # the type as stored when read as ``msgtype`` (Foxglove images)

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


class BagMetadata(NamedTuple):
    """What ``metadata.yaml`` says (see :func:`parse_metadata`)."""

    path: Path
    storage: str
    files: list[str]
    compression_mode: str
    compression_format: str
    topic_counts: dict[str, int]
    topic_formats: dict[str, str]


class _Raw(NamedTuple):
    topic: str
    msgtype: str
    encoding: str
    schema: tuple[str, str] | None  # (encoding, text)
    stamp_ns: int
    data: bytes | memoryview


_DECODABLE = ("cdr",)


class BagReader:
    """A bag opened by :func:`open_bag`; iterate with :meth:`messages`."""

    def __init__(self, path: Path, storage: str, files: list[Path],
                 metadata: BagMetadata | None = None) -> None:
        self.path = path
        self.storage = storage
        self.files = files
        self.metadata = metadata
        self.stopped_at: StoppedAt | None = None
        self.damaged: list[Damage] = []
        self.warnings: list[str] = []
        self.skipped: dict[str, Counter[str]] = defaultdict(Counter)
        self._stop: StoppedAt | None = None
        self._damage: list[Damage] = []
        self._expected: dict[str, int] = {}          # topic -> count from MCAP statistics
        self._topics: dict[str, TopicInfo] | None = None
        self._typestore: Typestore = jazzy_typestore()
        self._own_store = False
        self._bad_types: dict[str, str] = {}
        mode = metadata.compression_mode if metadata else ""
        self._message_compression = metadata.compression_format if mode == "MESSAGE" else ""

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def _warn(self, text: str) -> None:
        """Record and log a problem once, however many passes find it."""
        if text not in self.warnings:
            self.warnings.append(text)
            log.warning("%s", text)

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
            topics = {}
            for t, (mt, enc) in sorted(types.items()):
                shown, stored = _read_as(mt, enc), ""
                if shown != mt:
                    shown, stored = shown, mt
                topics[t] = TopicInfo(t, shown, counts[t], first.get(t), last.get(t), enc,
                                      stored)
            self._topics = topics
            self._check_counts(counts)
            for info in topics.values():
                if not _decodable(info.stored_type or info.msgtype, info.serialization_format):
                    self._warn(f"topic {info.topic!r} ({info.msgtype}): message encoding "
                               f"{info.serialization_format!r} cannot be decoded (expected "
                               f"'cdr', or 'json' for Foxglove images); its {info.count} "
                               "message(s) are skipped")
        return self._topics

    def _check_counts(self, counts: Counter[str]) -> None:
        told: set[str] = set()
        if self.metadata is not None:
            for topic, n in sorted(self.metadata.topic_counts.items()):
                if counts.get(topic, 0) != n:
                    told.add(topic)
                    self._warn(f"{str(self.metadata.path)!r}: topic {topic!r} has "
                               f"{counts.get(topic, 0)} message(s) in the data but metadata.yaml"
                               f" says {n}")
        for topic, n in sorted(self._expected.items()):   # bare .mcap: its own statistics
            if topic not in told and counts.get(topic, 0) < n:
                self._warn(f"{str(self.path)!r}: topic {topic!r}: {counts.get(topic, 0)} of "
                           f"{n} message(s) (MCAP statistics) could be read")

    def time_range_ns(self) -> tuple[int, int] | None:
        stamps = [(i.first_stamp_ns, i.last_stamp_ns) for i in self.topics().values()
                  if i.first_stamp_ns is not None and i.last_stamp_ns is not None]
        if not stamps:
            return None
        return min(s[0] for s in stamps), max(s[1] for s in stamps)

    def require_topic(self, topic: str, msgtypes: Iterable[str] | None = None) -> TopicInfo:
        """The topic's info; BagError listing the topics present if missing or of another type,
        or naming the encoding when its messages cannot be decoded."""
        topics = self.topics()
        if topic not in topics:
            present = ", ".join(f"{t} [{i.msgtype}]" for t, i in topics.items()) or "none"
            raise BagError(f"bag {str(self.path)!r} has no topic {topic!r}; present: {present}")
        info = topics[topic]
        allowed = list(msgtypes or [])
        if allowed and info.msgtype not in allowed:
            raise BagError(f"topic {topic!r} in {str(self.path)!r} has type {info.msgtype!r}; "
                           f"expected one of {allowed}")
        if allowed and not _decodable(info.stored_type or info.msgtype,
                                      info.serialization_format):
            raise BagError(f"topic {topic!r} in {str(self.path)!r} has message encoding "
                           f"{info.serialization_format!r}; expected 'cdr' (or 'json' for "
                           "Foxglove images): its messages cannot be decoded")
        return info

    # -- messages ------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None, *,
                 raw: bool = False) -> Iterator[BagMessage]:
        """Messages of ``topics`` (all when None) in file order; skips and counts bad ones.

        ``raw``: CDR bytes (Foxglove images re-serialised as their sensor_msgs type)."""
        wanted: set[str] | None = None
        if topics is not None:
            wanted = set(topics)
            for t in sorted(wanted):
                self.require_topic(t)
        for rec in self._raw(wanted):
            if self._message_compression:
                try:
                    rec = rec._replace(data=decompress_message(
                        bytes(rec.data), self._message_compression,
                        f"{self.path}: message on {rec.topic!r} at {rec.stamp_ns} ns"))
                except BagError as err:
                    self.skipped[rec.topic]["message decompression failed"] += 1
                    log.debug("%s", err)
                    continue
            target = _read_as(rec.msgtype, rec.encoding)
            if rec.encoding == "json" and target != rec.msgtype:
                try:
                    msg = foxglove.from_json(rec.msgtype, rec.data)
                except BagError as err:
                    self.skipped[rec.topic][f"undecodable {rec.msgtype} JSON"] += 1
                    log.debug("%s at %d: %s", rec.topic, rec.stamp_ns, err)
                    continue
            elif rec.encoding not in _DECODABLE:
                self.skipped[rec.topic][f"encoding {rec.encoding!r} (expected 'cdr')"] += 1
                continue
            elif raw and target == rec.msgtype:
                yield BagMessage(rec.topic, rec.msgtype, rec.stamp_ns, rec.data)
                continue
            else:
                msg = self._decode(rec)
                if msg is None:
                    continue
                if target != rec.msgtype:
                    try:
                        msg = foxglove.to_ros(rec.msgtype, msg)
                    except BagError as err:
                        self.skipped[rec.topic][f"undecodable {rec.msgtype}"] += 1
                        log.debug("%s at %d: %s", rec.topic, rec.stamp_ns, err)
                        continue
            if raw:
                msg = bytes(jazzy_typestore().serialize_cdr(msg, target))
            yield BagMessage(rec.topic, target, rec.stamp_ns, msg)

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
        if rec.msgtype not in self._typestore.types:
            self._bad_types[rec.msgtype] = f"schema ({encoding}) does not define it"
            return False
        return True

    # -- backends ------------------------------------------------------------------------
    def _raw(self, wanted: set[str] | None,
             declared: dict[str, tuple[str, str]] | None = None) -> Iterator[_Raw]:
        # stopped_at/damaged are only updated by a pass that reaches the end (a break keeps them)
        self._stop = None
        self._damage = []
        read = 0
        source = self._raw_sqlite3 if self.storage == "sqlite3" else self._raw_mcap
        formats = self.metadata.topic_formats if self.metadata is not None else {}
        for rec in source(declared):
            read += 1
            if wanted is None or rec.topic in wanted:
                said = formats.get(rec.topic)
                if said is not None and said != rec.encoding:
                    self._warn(f"topic {rec.topic!r}: metadata.yaml says serialization_format "
                               f"{said!r}, the data file {rec.encoding!r}; {said!r} (rosbag2's "
                               "view) is used")
                    rec = rec._replace(encoding=said)
                yield rec
        if declared is not None:
            for t, (mt, enc) in list(declared.items()):
                declared[t] = (mt, formats.get(t, enc))
        self.stopped_at = None if self._stop is None else self._stop._replace(messages_read=read)
        self.damaged = self._damage
        for d in self.damaged:
            lost = ("an unknown number of messages lost" if d.messages_lost is None
                    else f"{d.messages_lost} message(s) lost")
            resumed = ("" if d.resumed_at is None else f", reading resumed at byte "
                       f"{d.resumed_at}")
            self._warn(f"damaged data skipped: {d.reason} ({lost}{resumed})")
        if self.stopped_at is not None:
            self._warn(f"damaged bag: {self.stopped_at.describe()}")

    def _raw_mcap(self, declared: dict[str, tuple[str, str]] | None) -> Iterator[_Raw]:
        expected: Counter[str] = Counter()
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
            self._damage.extend(stream.damage)
            if stream.unknown_channel_records:
                self._warn(f"{str(file)!r}: {stream.unknown_channel_records} message(s) refer to"
                           " a channel whose definition was lost; skipped")
            if stream.statistics is not None:
                for cid, n in stream.statistics.channel_message_counts.items():
                    ch = stream.channels.get(cid)
                    if ch is not None:
                        expected[ch.topic] += n
            end = stream.end
            if end is not None and not end.clean:
                self._stop = StoppedAt(str(file), end.byte_offset, 0, end.reason)
                if file != self.files[-1]:
                    continue          # later files are read too
        self._expected = dict(expected)

    def _raw_sqlite3(self, declared: dict[str, tuple[str, str]] | None) -> Iterator[_Raw]:
        for file in self.files:
            stream = Sqlite3Stream(file)
            for m in stream.messages():
                schema = stream.definitions.get(m.topic.msgtype)
                yield _Raw(m.topic.name, m.topic.msgtype, m.topic.serialization_format,
                           schema, m.stamp_ns, m.data)
            if declared is not None:
                for t in stream.topics.values():
                    declared.setdefault(t.name, (t.msgtype, t.serialization_format))
            if stream.orphans:
                self._warn(f"{str(file)!r}: {stream.orphans} message row(s) reference no row of"
                           " the topics table; skipped")
            if stream.error is not None:
                self._stop = StoppedAt(str(file), None, 0, stream.error)


def _read_as(msgtype: str, encoding: str) -> str:
    """The type a stored (type, encoding) is read as (Foxglove images -> sensor_msgs)."""
    if encoding == "json" and msgtype in foxglove.JSON_TYPES:
        return foxglove.FOXGLOVE_IMAGE_TYPES[msgtype]
    if encoding == "cdr" and msgtype in foxglove.FOXGLOVE_IMAGE_TYPES:
        return foxglove.FOXGLOVE_IMAGE_TYPES[msgtype]
    return msgtype


def _decodable(stored_type: str, encoding: str) -> bool:
    return encoding in _DECODABLE or (encoding == "json" and stored_type in foxglove.JSON_TYPES)


def open_bag(path: Path | str) -> BagReader:
    """Open a rosbag2 directory (mcap/sqlite3), a directory of ``.mcap``/``.db3`` files or a
    ``.mcap``; BagError (one line) for anything that is not one or whose metadata is unusable."""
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
        for storage, pattern in (("mcap", "*.mcap"), ("sqlite3", "*.db3")):
            found = sorted(f for f in p.glob(pattern) if f.is_file())
            if found:
                log.warning("%s has no metadata.yaml; reading its %d %s file(s)", p, len(found),
                            pattern[1:])
                return BagReader(p, storage, found)
        raise BagError(f"directory {str(p)!r} has no metadata.yaml and no .mcap or .db3 "
                       "files; expected a rosbag2 directory")
    md = parse_metadata(meta)
    return BagReader(p, md.storage, [p / f for f in md.files], md)


def parse_metadata(meta: Path) -> BagMetadata:
    """``metadata.yaml`` -> :class:`BagMetadata`; BagError (one line) naming the problem."""
    where = str(meta)
    try:
        text = meta.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise BagError(f"{where!r}: not UTF-8 text (byte {err.start}: {err.reason}); expected "
                       "rosbag2 metadata YAML") from err
    except OSError as err:
        raise BagError(f"{where!r}: cannot be read ({err.strerror or err})") from err
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or type(err).__name__
        raise BagError(f"{where!r}: not valid YAML{at} ({problem})") from err
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{where!r}: no mapping 'rosbag2_bagfile_information'; expected rosbag2 "
                       "metadata")
    storage = info.get("storage_identifier")
    if storage not in ("mcap", "sqlite3"):
        raise BagError(f"{where!r}: storage_identifier {storage!r}; expected 'mcap' or "
                       "'sqlite3'")
    mode = str(info.get("compression_mode") or "").upper()
    fmt = str(info.get("compression_format") or "").lower()
    if mode not in ("", "NONE", "MESSAGE", "FILE"):
        raise BagError(f"{where!r}: compression_mode {mode!r}; expected '', 'MESSAGE' or 'FILE'")
    if mode == "FILE":
        raise BagError(f"{where!r}: compression_mode FILE ({fmt}) is not supported; decompress "
                       f"the data files first (e.g. 'zstd -d *.{fmt}') and set compression_mode "
                       "to ''")
    if mode == "MESSAGE" and fmt not in ("zstd", "lz4"):
        raise BagError(f"{where!r}: compression_format {fmt!r} with compression_mode MESSAGE; "
                       "expected 'zstd' or 'lz4'")
    files = info.get("relative_file_paths")
    if not isinstance(files, list) or not files or not all(isinstance(f, str) for f in files):
        raise BagError(f"{where!r}: relative_file_paths {files!r}; expected a non-empty list of"
                       " file names")
    root = meta.parent.resolve()
    for f in files:
        target = (meta.parent / f).resolve()
        if target == root or root not in target.parents:
            raise BagError(f"{where!r}: relative_file_paths entry {f!r} leaves the bag "
                           "directory; expected a file inside it")
        if not target.is_file():
            raise BagError(f"{where!r}: data file {f!r} is missing"
                           f"{' (a directory)' if target.is_dir() else ''}; expected "
                           f"{str(meta.parent / f)!r}")
    counts: dict[str, int] = {}
    formats: dict[str, str] = {}
    for entry in info.get("topics_with_message_count") or []:
        try:
            name = str(entry["topic_metadata"]["name"])
            counts[name] = int(entry["message_count"])
            fmt_ = entry["topic_metadata"].get("serialization_format")
            if fmt_:
                formats[name] = str(fmt_)
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise BagError(f"{where!r}: topics_with_message_count entry {entry!r} lacks "
                           "topic_metadata.name / message_count") from err
    return BagMetadata(meta, str(storage), [str(f) for f in files],
                       "" if mode == "NONE" else mode, fmt, counts, formats)
