"""Record live topics into a rosbag2 directory (raw CDR, no conversion): the everyday subset of
``ros2 bag record``.

    bag_tool record /camera/image_raw/compressed /vehicle_states --out run1 --duration-s 60
    bag_tool record --all --exclude '/rosout|/parameter_events' --out run2 -b 100000000
    bag_tool record --regex '^/camera/' --storage sqlite3 --out run3 -d 60

Topics: ``topics`` are names (the type is discovered from the graph, waiting up to
``discovery_timeout_s``) or ``NAME:TYPE`` (e.g. ``/vehicles:geometry_msgs/msg/PoseArray``);
``all_topics`` records every topic on the graph and ``regex`` every topic whose name the regular
expression matches (``re.search``); both keep watching the graph while recording, so topics that
appear later are recorded from their first discovered message on. Hidden topics (a name part
starting with ``_``) are left out of ``all_topics``/``regex`` unless ``include_hidden``.
``exclude`` (regular expression, ``re.search``) removes topics from any of these. A topic that
``all_topics``/``regex`` cannot record (several types, or a type the bag typestore does not
know) is reported once on stderr and skipped; a named topic like that is an error.

Subscriptions are ``raw=True``: rclpy hands over the CDR bytes, which ``rp.bag.writer.BagWriter``
writes unchanged, stamped with the receive time (node clock, so ``use_sim_time`` works). QoS
follows the publishers: reliable when every discovered publisher is reliable, else best effort;
keep last 100. Storage ``mcap`` (default) or ``sqlite3``; ``compression="zstd"`` (MCAP chunk
compression; sqlite3: per message); ``max_bag_size_bytes`` / ``max_bag_duration_s`` split the
bag into several files of one bag (see ``BagWriter``). Stops after ``duration_s``, after
``max_messages`` (all topics together), or on Ctrl-C; the bag is finished (metadata.yaml) in
every case.
"""

from __future__ import annotations

import re
import sys
import time
from collections.abc import Iterable, Mapping
from pathlib import Path

from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from ..bag.messages import typestore
from ..bag.writer import BagWriter
from ..errors import BagError, ConfigError, RoadsideError
from .typesupport import message_class

_DEPTH = 100
_POLL_S = 0.1             # graph polling period for all_topics / regex


def parse_topics(topics: Iterable[str] | Mapping[str, str],
                 allow_empty: bool = False) -> dict[str, str | None]:
    """``["/a", "/b:pkg/msg/T"]`` -> ``{"/a": None, "/b": "pkg/msg/T"}`` (names made absolute)."""
    items = topics.items() if isinstance(topics, Mapping) else (
        (t.split(":", 1) + [None])[:2] for t in topics)
    out: dict[str, str | None] = {}
    for name, msgtype in items:
        name = name.strip()
        if not name:
            raise ConfigError(f"record topic {name!r} is empty; expected /name or /name:pkg/msg/T")
        out[name if name.startswith("/") else f"/{name}"] = msgtype or None
    if not out and not allow_empty:
        raise ConfigError("record needs at least one topic (or all_topics / regex)")
    return out


class TopicSelection:
    """Which graph topics to record: named ones, ``--all``, ``--regex``, minus ``--exclude``."""

    def __init__(self, named: Mapping[str, str | None], all_topics: bool = False,
                 regex: str | None = None, exclude: str | None = None,
                 include_hidden: bool = False) -> None:
        self.named = dict(named)
        self.all_topics = all_topics
        self.regex = _compile("regex", regex)
        self.exclude = _compile("exclude", exclude)
        self.include_hidden = include_hidden
        if not self.named and not all_topics and self.regex is None:
            raise ConfigError("record needs topics, --all or --regex")

    @property
    def dynamic(self) -> bool:
        return self.all_topics or self.regex is not None

    def excluded(self, topic: str) -> bool:
        return self.exclude is not None and self.exclude.search(topic) is not None

    def matches(self, topic: str) -> bool:
        """A graph topic picked by ``--all`` / ``--regex`` (named topics are always wanted)."""
        if self.excluded(topic):
            return False
        if topic in self.named:
            return True
        if not self.include_hidden and any(p.startswith("_") for p in topic.split("/")):
            return False
        return self.all_topics or (self.regex is not None and self.regex.search(topic) is not None)


def _compile(what: str, pattern: str | None) -> re.Pattern[str] | None:
    if pattern is None:
        return None
    try:
        return re.compile(pattern)
    except re.error as err:
        raise ConfigError(f"record --{what} {pattern!r} is not a valid regular expression: "
                          f"{err}") from err


def run_record(topics: Iterable[str] | Mapping[str, str], out: Path | str,
               duration_s: float | None = None, max_messages: int | None = None, *,
               all_topics: bool = False, regex: str | None = None, exclude: str | None = None,
               include_hidden: bool = False, storage: str = "mcap",
               compression: str | None = None, max_bag_size_bytes: int | None = None,
               max_bag_duration_s: float | None = None, discovery_timeout_s: float = 5.0,
               overwrite: bool = False, context: Context | None = None) -> int:
    """Record into the bag directory ``out``; 0 when done, 1 on an error."""
    try:
        if duration_s is not None and not duration_s > 0:
            raise ConfigError(f"record duration_s {duration_s!r} must be > 0")
        if max_messages is not None and max_messages < 1:
            raise ConfigError(f"record max_messages {max_messages!r} must be >= 1")
        selection = TopicSelection(parse_topics(topics, allow_empty=True), all_topics, regex,
                                   exclude, include_hidden)
        for t in selection.named:
            if selection.excluded(t):
                raise ConfigError(f"record topic {t!r} is named and also excluded by "
                                  f"--exclude {exclude!r}")
        # checked before touching the graph, so a bad option never leaves a bag behind
        BagWriter(out, storage=storage, overwrite=overwrite, compression=compression,
                  max_bag_size_bytes=max_bag_size_bytes, max_bag_duration_s=max_bag_duration_s)
        return _Recorder(selection, Path(out), duration_s, max_messages, discovery_timeout_s,
                         dict(storage=storage, overwrite=overwrite, compression=compression,
                              max_bag_size_bytes=max_bag_size_bytes,
                              max_bag_duration_s=max_bag_duration_s)).run(context)
    except RoadsideError as err:
        print(f"record: {err}", file=sys.stderr)
        return 1


class _Recorder:
    def __init__(self, selection: TopicSelection, out: Path, duration_s: float | None,
                 max_messages: int | None, discovery_s: float, writer_kwargs: dict) -> None:
        self.selection, self.out = selection, out
        self.duration_s, self.max_messages = duration_s, max_messages
        self.discovery_s = discovery_s
        self.writer_kwargs = writer_kwargs
        self.count = 0
        self.recording: dict[str, str] = {}
        self._reported: set[str] = set()

    def run(self, context: Context | None) -> int:
        own = context is None
        ctx = Context() if context is None else context
        if own:
            ctx.init()
        node = Node("bag_record", context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        self.node, self.executor = node, executor
        try:
            types = self._discover_named()
            with BagWriter(self.out, **self.writer_kwargs) as writer:
                self.writer = writer
                for topic, msgtype in types.items():
                    self._subscribe(topic, msgtype)
                self._spin()
            files = len(writer.files) or 1
            print(f"record: wrote {self.count} messages on {len(self.recording)} topics to "
                  f"{self.out} ({files} file(s))")
            if not self.recording:
                print("record: no topic matched; the bag is empty", file=sys.stderr)
            return 0
        finally:
            executor.shutdown(timeout_sec=1.0)
            node.destroy_node()
            if own:
                ctx.try_shutdown()

    # -- topics -------------------------------------------------------------------------
    def _discover_named(self) -> dict[str, str]:
        wanted = self.selection.named
        types = {t: mt for t, mt in wanted.items() if mt}
        deadline = time.monotonic() + self.discovery_s
        while len(types) < len(wanted):
            graph = dict(self.node.get_topic_names_and_types())
            for topic in wanted:
                if topic not in types and graph.get(topic):
                    if len(graph[topic]) > 1:
                        raise BagError(f"topic {topic!r} has several types {graph[topic]!r}; "
                                       "give one as NAME:TYPE")
                    types[topic] = graph[topic][0]
            if time.monotonic() >= deadline:
                missing = sorted(set(wanted) - set(types))
                raise BagError(f"topics {missing!r} not seen on the graph within "
                               f"{self.discovery_s} s; is the publisher running (same "
                               "ROS_DOMAIN_ID)? or give NAME:TYPE")
            self.executor.spin_once(timeout_sec=0.05)
        for topic, msgtype in types.items():
            if msgtype not in typestore().types:
                raise BagError(f"topic {topic!r}: type {msgtype!r} is not in the ROS 2 Jazzy "
                               "typestore; it cannot be recorded")
            message_class(msgtype)          # BagError now if no Python interface is installed
        return types

    def _poll_graph(self) -> None:
        for topic, msgtypes in self.node.get_topic_names_and_types():
            if topic in self.recording or topic in self._reported \
                    or not self.selection.matches(topic):
                continue
            if len(msgtypes) != 1:
                self._skip(topic, f"several types {msgtypes!r}")
            elif msgtypes[0] not in typestore().types:
                self._skip(topic, f"type {msgtypes[0]!r} is not in the ROS 2 Jazzy typestore")
            else:
                try:
                    self._subscribe(topic, msgtypes[0])
                except BagError as err:
                    self._skip(topic, str(err))

    def _skip(self, topic: str, why: str) -> None:
        self._reported.add(topic)
        print(f"record: not recording {topic!r}: {why}", file=sys.stderr)

    def _qos_for(self, topic: str) -> QoSProfile:
        infos = self.node.get_publishers_info_by_topic(topic)
        reliable = bool(infos) and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        return QoSProfile(depth=_DEPTH, reliability=(ReliabilityPolicy.RELIABLE if reliable
                                                     else ReliabilityPolicy.BEST_EFFORT))

    def _subscribe(self, topic: str, msgtype: str) -> None:
        cls = message_class(msgtype)
        self.writer.add_topic(topic, msgtype)
        self.recording[topic] = msgtype

        def callback(data: bytes) -> None:
            if self.max_messages is not None and self.count >= self.max_messages:
                return
            self.writer.write(topic, self.node.get_clock().now().nanoseconds, data)
            self.count += 1

        self.node.create_subscription(cls, topic, callback, self._qos_for(topic), raw=True)

    # -- loop ---------------------------------------------------------------------------
    def _spin(self) -> None:
        end = time.monotonic() + self.duration_s if self.duration_s is not None else None
        next_poll = 0.0
        try:
            while self.node.context.ok():
                if self.max_messages is not None and self.count >= self.max_messages:
                    break
                now = time.monotonic()
                if end is not None and now >= end:
                    break
                if self.selection.dynamic and now >= next_poll:
                    next_poll = now + _POLL_S
                    self._poll_graph()
                self.executor.spin_once(timeout_sec=0.05)
        except KeyboardInterrupt:
            pass
