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
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

from ..errors import BagError
from .messages import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    POSE_ARRAY,
    STRING,
    camera_info,
    compressed_image,
    header,
    image,
    pose_array,
    string,
    typestore,
)

__all__ = [
    "BagWriter", "CAMERA_INFO", "COMPRESSED_IMAGE", "IMAGE", "POSE_ARRAY", "STRING",
    "camera_info", "compressed_image", "header", "image", "pose_array", "string", "typestore",
]

log = logging.getLogger(__name__)

_STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


class BagWriter:
    """Context manager writing one rosbag2 directory.

    Args:
        path: the bag directory to create.
        storage: ``"mcap"`` (default) or ``"sqlite3"``.
        overwrite: replace an existing ``path`` (after the new bag is complete).
        version: rosbag2 metadata version (8 or 9).
    """

    def __init__(self, path: Path | str, storage: str = "mcap", *, overwrite: bool = False,
                 version: int = 9) -> None:
        if storage not in _STORAGES:
            raise BagError(f"bag storage {storage!r} unknown; expected one of {sorted(_STORAGES)}")
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise BagError(f"bag path {str(self.path)!r} exists; pass overwrite=True to replace")
        self.storage = storage
        self._tmp_parent = self.path.with_name(f".{self.path.name}.partial")
        self._tmp = self._tmp_parent / self.path.name
        self._version = version
        self._writer: Writer | None = None
        self._connections: dict[str, Connection] = {}
        self.counts: dict[str, int] = {}

    # -- lifecycle -------------------------------------------------------------------------
    def open(self) -> BagWriter:
        """Open for writing (called by ``__enter__``)."""
        if self._tmp_parent.exists():
            shutil.rmtree(self._tmp_parent)
        self._tmp_parent.mkdir(parents=True)
        try:
            self._writer = Writer(self._tmp, version=self._version,  # type: ignore[arg-type]
                                  storage_plugin=_STORAGES[self.storage])
            self._writer.open()
        except WriterError as err:
            raise BagError(f"cannot create bag {str(self.path)!r}: {err}") from err
        return self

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
        self._writer.write(conn, int(stamp_ns), data)
        self.counts[topic] += 1
