"""Record live topics into an MCAP rosbag2 directory (raw CDR, no conversion).

    bag_tool record /camera/image_raw/compressed /vehicle_states --out run1 --duration-s 60

``topics`` are names (the type is discovered from the graph, waiting up to
``discovery_timeout_s``) or ``NAME:TYPE`` (e.g. ``/vehicles:geometry_msgs/msg/PoseArray``).
Subscriptions are ``raw=True``: rclpy hands over the CDR bytes, which ``rp.bag.writer.BagWriter``
writes unchanged, stamped with the receive time (node clock, so ``use_sim_time`` works). QoS
follows the publishers: reliable when every discovered publisher is reliable, else best effort;
keep last 100. Stops after ``duration_s``, after ``max_messages`` (all topics together), or on
Ctrl-C; the bag is finished (metadata.yaml) in every case.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Mapping
from pathlib import Path

from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from ..bag.writer import BagWriter
from ..errors import BagError, ConfigError, RoadsideError
from .typesupport import message_class

_DEPTH = 100


def parse_topics(topics: Iterable[str] | Mapping[str, str]) -> dict[str, str | None]:
    """``["/a", "/b:pkg/msg/T"]`` -> ``{"/a": None, "/b": "pkg/msg/T"}`` (names made absolute)."""
    items = topics.items() if isinstance(topics, Mapping) else (
        (t.split(":", 1) + [None])[:2] for t in topics)
    out: dict[str, str | None] = {}
    for name, msgtype in items:
        name = name.strip()
        if not name:
            raise ConfigError(f"record topic {name!r} is empty; expected /name or /name:pkg/msg/T")
        out[name if name.startswith("/") else f"/{name}"] = msgtype or None
    if not out:
        raise ConfigError("record needs at least one topic")
    return out


def run_record(topics: Iterable[str] | Mapping[str, str], out: Path | str,
               duration_s: float | None = None, max_messages: int | None = None, *,
               discovery_timeout_s: float = 5.0, overwrite: bool = False,
               context: Context | None = None) -> int:
    """Record ``topics`` into the bag directory ``out``; 0 when done, 1 on an error."""
    try:
        if duration_s is not None and not duration_s > 0:
            raise ConfigError(f"record duration_s {duration_s!r} must be > 0")
        if max_messages is not None and max_messages < 1:
            raise ConfigError(f"record max_messages {max_messages!r} must be >= 1")
        return _record(parse_topics(topics), Path(out), duration_s, max_messages,
                       discovery_timeout_s, overwrite, context)
    except RoadsideError as err:
        print(f"record: {err}", file=sys.stderr)
        return 1


def _record(wanted: dict[str, str | None], out: Path, duration_s: float | None,
            max_messages: int | None, discovery_s: float, overwrite: bool,
            context: Context | None) -> int:
    own = context is None
    ctx = Context() if context is None else context
    if own:
        ctx.init()
    node = Node("bag_record", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        types = _discover(node, executor, wanted, discovery_s)
        with BagWriter(out, storage="mcap", overwrite=overwrite) as writer:
            count = _spin_and_write(node, executor, writer, types, duration_s, max_messages)
        print(f"record: wrote {count} messages on {len(types)} topics to {out}")
        return 0
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        if own:
            ctx.try_shutdown()


def _discover(node: Node, executor: SingleThreadedExecutor, wanted: dict[str, str | None],
              timeout_s: float) -> dict[str, str]:
    types = {t: mt for t, mt in wanted.items() if mt}
    deadline = time.monotonic() + timeout_s
    while len(types) < len(wanted):
        graph = dict(node.get_topic_names_and_types())
        for topic in wanted:
            if topic not in types and graph.get(topic):
                if len(graph[topic]) > 1:
                    raise BagError(f"topic {topic!r} has several types {graph[topic]!r}; "
                                   "give one as NAME:TYPE")
                types[topic] = graph[topic][0]
        if time.monotonic() >= deadline:
            missing = sorted(set(wanted) - set(types))
            raise BagError(f"topics {missing!r} not seen on the graph within {timeout_s} s; "
                           "is the publisher running (same ROS_DOMAIN_ID)? or give NAME:TYPE")
        executor.spin_once(timeout_sec=0.05)
    return types


def _qos_for(node: Node, topic: str) -> QoSProfile:
    infos = node.get_publishers_info_by_topic(topic)
    reliable = bool(infos) and all(
        i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    return QoSProfile(depth=_DEPTH, reliability=(ReliabilityPolicy.RELIABLE if reliable
                                                 else ReliabilityPolicy.BEST_EFFORT))


def _spin_and_write(node: Node, executor: SingleThreadedExecutor, writer: BagWriter,
                    types: dict[str, str], duration_s: float | None,
                    max_messages: int | None) -> int:
    count = 0

    def make_callback(topic: str):  # noqa: ANN202 - closure per topic
        def callback(data: bytes) -> None:
            nonlocal count
            if max_messages is not None and count >= max_messages:
                return
            writer.write(topic, node.get_clock().now().nanoseconds, data)
            count += 1
        return callback

    for topic, msgtype in types.items():
        writer.add_topic(topic, msgtype)
        node.create_subscription(message_class(msgtype), topic, make_callback(topic),
                                 _qos_for(node, topic), raw=True)
    end = time.monotonic() + duration_s if duration_s is not None else None
    try:
        while node.context.ok():
            if max_messages is not None and count >= max_messages:
                break
            if end is not None and time.monotonic() >= end:
                break
            executor.spin_once(timeout_sec=0.05)
    except KeyboardInterrupt:
        pass
    return count
