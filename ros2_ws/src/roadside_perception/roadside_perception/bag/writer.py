"""Write rosbag2 directories (MCAP or sqlite3 storage) with rosbags; never imports rclpy.

Usage::

    with BagWriter(run_dir / "bag", storage="mcap") as bag:
        bag.add_topic("/camera/image_raw/compressed", COMPRESSED_IMAGE)
        bag.write("/camera/image_raw/compressed", stamp_ns,
                  compressed_image(stamp_ns, "roadside_camera", jpeg_bytes))

The bag is written as ``.NAME.partial/NAME`` next to ``path`` (so the storage file keeps its
normal name ``NAME_0.mcap`` / ``NAME_0.db3``... as rosbags names it) and renamed to ``path`` on a
clean close, so a reader never sees a half-written bag under the final name and ``overwrite=True``
replaces an old bag only once the new one is complete. On an exception inside the ``with``
block the partial bag is closed (it stays readable) and left under ``.NAME.partial/``.

Stamps are integer nanoseconds; the record stamp given to ``write`` is the bag (log) time,
normally equal to the message's header stamp.

``compression="zstd"`` compresses MCAP chunks with zstd (what ``ros2 bag record`` does with
the MCAP storage presets; readers need no rosbag2 decompression step); with sqlite3 storage it
compresses each message (rosbag2 ``compression_mode: message``, as ``ros2 bag record
--compression-mode message --compression-format zstd``). ``max_bag_size_bytes`` /
``max_bag_duration_s`` split the bag as ``ros2 bag record -b`` / ``-d`` do: the data go into
``NAME_0.mcap``, ``NAME_1.mcap``, ... (``.db3`` for sqlite3) inside the one bag directory, and
one ``metadata.yaml`` lists them all with per-file and per-topic counts, so the files read back
as one bag. A new file starts before a message that would find the current file holding at least
``max_bag_size_bytes`` of message records (uncompressed: message data plus the MCAP record
header; the file adds its summary) or spanning ``max_bag_duration_s`` of bag time; each file
holds at least one message.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from ..errors import BagError
from .messages import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    STRING,
    camera_info,
    compressed_image,
    header,
    image,
    string,
    typestore,
)

__all__ = [
    "BagWriter", "CAMERA_INFO", "COMPRESSED_IMAGE", "IMAGE", "STRING",
    "camera_info", "compressed_image", "header", "image", "string", "typestore",
]

log = logging.getLogger(__name__)

_STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}
COMPRESSIONS = ("zstd",)
#: bytes an MCAP message record adds to the data (opcode, length, channel, sequence, 2 stamps)
_RECORD_OVERHEAD = 31


class BagWriter:
    """Context manager writing one rosbag2 directory.

    Args:
        path: the bag directory to create.
        storage: ``"mcap"`` (default) or ``"sqlite3"``.
        overwrite: replace an existing ``path`` (after the new bag is complete).
        version: rosbag2 metadata version (8 or 9).
        compression: ``None`` or ``"zstd"`` (MCAP chunks; sqlite3: per message).
        max_bag_size_bytes / max_bag_duration_s: split into several files (module docstring).
    """

    def __init__(self, path: Path | str, storage: str = "mcap", *, overwrite: bool = False,
                 version: int = 9, compression: str | None = None,
                 max_bag_size_bytes: int | None = None,
                 max_bag_duration_s: float | None = None) -> None:
        if storage not in _STORAGES:
            raise BagError(f"bag storage {storage!r} unknown; expected one of {sorted(_STORAGES)}")
        if compression is not None and compression not in COMPRESSIONS:
            raise BagError(f"bag compression {compression!r} unknown; expected one of "
                           f"{list(COMPRESSIONS)} or none")
        if max_bag_size_bytes is not None and (isinstance(max_bag_size_bytes, bool)
                                               or int(max_bag_size_bytes) < 1):
            raise BagError(f"max bag size {max_bag_size_bytes!r} bytes; expected an integer >= 1")
        if max_bag_duration_s is not None and not max_bag_duration_s > 0:
            raise BagError(f"max bag duration {max_bag_duration_s!r} s; expected a number > 0")
        self.compression = compression
        self.max_bag_size_bytes = None if max_bag_size_bytes is None else int(max_bag_size_bytes)
        self._max_duration_ns = (None if max_bag_duration_s is None
                                 else round(max_bag_duration_s * 1e9))
        self._split = max_bag_size_bytes is not None or max_bag_duration_s is not None
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise BagError(f"bag path {str(self.path)!r} exists; pass overwrite=True to replace")
        self.storage = storage
        self._tmp_parent = self.path.with_name(f".{self.path.name}.partial")
        self._tmp = self._tmp_parent / self.path.name
        self._version = version
        self._writer: Writer | None = None
        self._connections: dict[str, Connection] = {}
        self._msgtypes: dict[str, str] = {}        # topic -> type, for every split file
        self.counts: dict[str, int] = {}
        self.files: list[str] = []                 # split mode: data files finished so far
        self._split_meta: list[dict[str, Any]] = []
        self._split_bytes = 0
        self._split_first_ns: int | None = None

    # -- lifecycle -------------------------------------------------------------------------
    def open(self) -> BagWriter:
        """Open for writing (called by ``__enter__``)."""
        if self._tmp_parent.exists():
            shutil.rmtree(self._tmp_parent)
        self._tmp_parent.mkdir(parents=True)
        if self._split:
            self._tmp.mkdir()
        self._open_writer()
        return self

    def _writer_dir(self) -> Path:
        if not self._split:
            return self._tmp
        return self._tmp_parent / f"{self.path.name}_{len(self._split_meta)}"

    def _open_writer(self) -> None:
        try:
            writer = Writer(self._writer_dir(), version=self._version,  # type: ignore[arg-type]
                            storage_plugin=_STORAGES[self.storage])
            if self.compression == "zstd":      # mcap: chunks; sqlite3: each message
                writer.set_compression(CompressionMode.STORAGE if self.storage == "mcap"
                                       else CompressionMode.MESSAGE, CompressionFormat.ZSTD)
            writer.open()
        except WriterError as err:
            raise BagError(f"cannot create bag {str(self.path)!r}: {err}") from err
        self._writer = writer
        self._connections = {}
        for topic, msgtype in self._msgtypes.items():
            self._connections[topic] = writer.add_connection(topic, msgtype,
                                                             typestore=typestore())
        self._split_bytes = 0
        self._split_first_ns = None

    def _close_split(self) -> None:
        """Finish the current split file: move it into the bag directory, keep its metadata."""
        assert self._writer is not None
        writer, self._writer = self._writer, None
        writer.close()
        src = self._writer_dir()
        info = yaml.safe_load((src / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        (data_file,) = info["relative_file_paths"]
        os.replace(src / data_file, self._tmp / data_file)
        shutil.rmtree(src)
        self._split_meta.append(info)
        self.files.append(data_file)

    def _write_split_metadata(self) -> None:
        """One metadata.yaml for all split files (per-file and per-topic counts summed)."""
        infos = self._split_meta          # every file holds >= 1 message (or the bag is empty)
        files = [f for i in infos for f in i["files"]]
        starts = [i["starting_time"]["nanoseconds_since_epoch"] for i in infos]
        ends = [s + i["duration"]["nanoseconds"] for s, i in zip(starts, infos, strict=True)]
        topics: dict[str, dict[str, Any]] = {}
        for info in self._split_meta:
            for entry in info.get("topics_with_message_count") or []:
                name = entry["topic_metadata"]["name"]
                if name in topics:
                    topics[name]["message_count"] += entry["message_count"]
                else:
                    topics[name] = {"topic_metadata": entry["topic_metadata"],
                                    "message_count": entry["message_count"]}
        first = self._split_meta[0]
        doc = {"rosbag2_bagfile_information": {
            **first,
            "relative_file_paths": [f["path"] for f in files],
            "files": files,
            "starting_time": {"nanoseconds_since_epoch": min(starts)},
            "duration": {"nanoseconds": max(ends) - min(starts)},
            "message_count": sum(int(i["message_count"]) for i in infos),
            "topics_with_message_count": list(topics.values()),
        }}
        (self._tmp / "metadata.yaml").write_text(yaml.safe_dump(doc, sort_keys=True))

    def close(self) -> None:
        """Finish the bag (metadata.yaml) and move it to its final path."""
        self._finish()
        if self.path.exists():
            old = self.path.with_name(f".{self.path.name}.old-{os.getpid()}")
            os.replace(self.path, old)
            os.replace(self._tmp, self.path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self._tmp, self.path)
        self._tmp_parent.rmdir()
        log.debug("wrote bag %s: %s", self.path, self.counts)

    def _finish(self) -> None:
        if self._writer is None:
            raise BagError(f"bag {str(self.path)!r} is not open")
        if self._split:
            self._close_split()
            self._write_split_metadata()
            return
        writer, self._writer = self._writer, None
        writer.close()

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
        elif self._writer is not None:
            self._finish()
            log.warning("bag %s left incomplete at %s after %s", self.path, self._tmp,
                        exc_type.__name__)

    # -- writing ---------------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register ``topic`` with a ROS 2 message type name (e.g. ``sensor_msgs/msg/Image``)."""
        if self._writer is None:
            raise BagError(f"bag {str(self.path)!r} is not open; use it as a context manager")
        if topic in self._connections:
            known = self._connections[topic].msgtype
            if known != msgtype:
                raise BagError(f"topic {topic!r} already added with type {known!r}, "
                               f"not {msgtype!r}")
            return
        if msgtype not in typestore().types:
            raise BagError(f"message type {msgtype!r} for topic {topic!r} is not in the "
                           "ROS 2 Jazzy typestore")
        self._connections[topic] = self._writer.add_connection(topic, msgtype,
                                                               typestore=typestore())
        self._msgtypes[topic] = msgtype
        self.counts[topic] = 0

    def write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        """Write one message (typestore dataclass, or already-CDR bytes) at bag time stamp_ns.

        A topic not yet added is added with the message's own type.
        """
        if self._writer is None:
            raise BagError(f"bag {str(self.path)!r} is not open; use it as a context manager")
        if topic not in self._connections:
            msgtype = getattr(msg, "__msgtype__", None)
            if msgtype is None:
                raise BagError(f"topic {topic!r} not added and raw bytes carry no type; "
                               "call add_topic first")
            self.add_topic(topic, msgtype)
        conn = self._connections[topic]
        if isinstance(msg, (bytes, bytearray, memoryview)):
            data: bytes | memoryview = msg
        else:
            if getattr(msg, "__msgtype__", conn.msgtype) != conn.msgtype:
                raise BagError(f"message type {msg.__msgtype__!r} written to topic {topic!r} "
                               f"of type {conn.msgtype!r}")
            data = typestore().serialize_cdr(msg, conn.msgtype)
        stamp_ns = int(stamp_ns)
        if self._split and self._split_first_ns is not None and self._split_full(stamp_ns):
            self._close_split()
            self._open_writer()
            conn = self._connections[topic]
        self._writer.write(conn, stamp_ns, data)
        self._split_bytes += len(data) + _RECORD_OVERHEAD
        if self._split_first_ns is None:
            self._split_first_ns = stamp_ns
        self.counts[topic] += 1

    def _split_full(self, stamp_ns: int) -> bool:
        assert self._split_first_ns is not None
        if self.max_bag_size_bytes is not None and self._split_bytes >= self.max_bag_size_bytes:
            return True
        return (self._max_duration_ns is not None
                and stamp_ns - self._split_first_ns >= self._max_duration_ns)
