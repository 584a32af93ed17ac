"""Read one rosbag2 sqlite3 file (``*.db3``) with plain SQL (stdlib ``sqlite3``, read-only).

Every row of the ``messages`` table is returned, joined to its ``topics`` row by ``topic_id``
alone: nothing else in the topic metadata (offered QoS profiles, type hashes) has to agree with
``metadata.yaml`` for a message to be read. (rosbags' reader matched connections on the QoS
strings too, and a bag that rosbag2 itself wrote, whose ``metadata.yaml`` spells the profiles
differently from its ``topics`` table, read as zero messages.) Schema versions 1-4 and later
are handled alike: the columns used (``topics.id, name, type, serialization_format``,
``messages.topic_id, timestamp, data``) exist in all of them; ``message_definitions`` (schema 4)
supplies type definitions when present.

Rows are returned in ``timestamp`` order (as ``ros2 bag play`` does). A file that is not a
database, is truncated or is otherwise malformed stops the walk: :attr:`Sqlite3Stream.error`
says why, after the messages that could be read.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple


class SqliteTopic(NamedTuple):
    id: int
    name: str
    msgtype: str
    serialization_format: str


class SqliteMessage(NamedTuple):
    topic: SqliteTopic
    stamp_ns: int
    data: bytes


class Sqlite3Stream:
    """Topics, definitions and messages of one ``.db3`` file; see the module doc."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.topics: dict[int, SqliteTopic] = {}
        self.definitions: dict[str, tuple[str, str]] = {}   # type -> (encoding, text)
        self.error: str | None = None
        self.orphans = 0            # rows whose topic_id is not in the topics table

    def _connect(self) -> sqlite3.Connection:
        uri = f"{self.path.resolve().as_uri()}?mode=ro"
        try:
            con = sqlite3.connect(uri, uri=True)
            con.execute("SELECT count(*) FROM sqlite_master").fetchone()
            return con
        except sqlite3.OperationalError:
            # a read-only copy with a stale -wal/-shm, or a directory we cannot write into
            con = sqlite3.connect(f"{self.path.resolve().as_uri()}?immutable=1", uri=True)
            return con

    def messages(self) -> Iterator[SqliteMessage]:
        try:
            con = self._connect()
        except sqlite3.Error as err:
            self.error = f"cannot open as sqlite3 ({type(err).__name__}: {err})"
            return
        try:
            yield from self._walk(con)
        except sqlite3.Error as err:
            self.error = f"sqlite3 file unreadable ({type(err).__name__}: {err})"
        finally:
            con.close()

    def _walk(self, con: sqlite3.Connection) -> Iterator[SqliteMessage]:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        missing = {"topics", "messages"} - tables
        if missing:
            self.error = (f"not a rosbag2 sqlite3 file: no table(s) {sorted(missing)} "
                          f"(tables: {sorted(tables)})")
            return
        for tid, name, typ, fmt in con.execute(
                "SELECT id, name, type, serialization_format FROM topics"):
            self.topics[int(tid)] = SqliteTopic(int(tid), str(name), str(typ), str(fmt or ""))
        if "message_definitions" in tables:
            for typ, enc, text in con.execute("SELECT topic_type, encoding, "
                                              "encoded_message_definition FROM "
                                              "message_definitions"):
                if text:
                    self.definitions[str(typ)] = (str(enc), str(text))
        for tid, stamp, data in con.execute(
                "SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id"):
            topic = self.topics.get(int(tid))
            if topic is None:
                self.orphans += 1
                continue
            yield SqliteMessage(topic, int(stamp), bytes(data))
