"""Play a rosbag2 / MCAP bag onto a live ROS graph with the recorded timing.

    bag_tool play bags/sample --rate 2 --loop          (the bag tool dispatches here)

Messages are read raw (CDR bytes) by ``rp.bag.reader`` and handed to ``Publisher.publish(bytes)``
unchanged: no per-field conversion, header stamps exactly as recorded. Each topic is published
with its recorded name and type (reliable, depth 10). Timing follows the bag (log) stamps scaled
by ``1 / rate``; ``loop`` restarts at the end (the stamps jump back: the detector resets its
tracker). ``start_paused`` waits, as does a pause while playing, until ``~/pause`` receives
``std_msgs/Bool`` false (true pauses again) or, on a terminal, Enter is pressed.

Before the first message the player waits up to ``wait_for_subscribers_s`` for any subscriber to
match (DDS discovery), so the start of a short bag is not lost.
"""

from __future__ import annotations

import select
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool

from ..bag.reader import open_bag
from ..errors import ConfigError, RoadsideError
from .typesupport import message_class

_PROGRESS_PERIOD_S = 5.0


class _Pause:
    """Pause state shared by the ~/pause subscription, stdin and the play loop."""

    def __init__(self, paused: bool) -> None:
        self._running = threading.Event()
        if not paused:
            self._running.set()

    def set(self, paused: bool) -> None:
        (self._running.clear if paused else self._running.set)()

    @property
    def paused(self) -> bool:
        return not self._running.is_set()

    def wait(self, ok: Any, timeout_s: float = 0.1) -> float:
        """Block while paused (and ``ok()``); returns the seconds spent paused."""
        t0 = time.monotonic()
        while not self._running.wait(timeout_s):
            _poll_stdin(self)
            if not ok():
                break
        return time.monotonic() - t0


def _poll_stdin(pause: _Pause) -> None:
    if not sys.stdin.isatty():
        return
    ready, _, _ = select.select([sys.stdin], [], [], 0)
    if ready:
        sys.stdin.readline()
        pause.set(not pause.paused)


def run_play(bag: Path | str, rate: float = 1.0, loop: bool = False,
             topics: Iterable[str] | None = None, start_paused: bool = False, *,
             wait_for_subscribers_s: float = 1.0, context: Context | None = None) -> int:
    """Publish ``bag``'s messages (``topics``: all when None). 0 when done, 1 on an error."""
    try:
        if not rate > 0:
            raise ConfigError(f"play rate {rate!r} must be > 0")
        return _play(Path(bag), float(rate), loop, topics, start_paused, wait_for_subscribers_s,
                     context)
    except RoadsideError as err:
        print(f"play: {err}", file=sys.stderr)
        return 1


def _play(bag: Path, rate: float, loop: bool, topics: Iterable[str] | None, start_paused: bool,
          wait_s: float, context: Context | None) -> int:
    reader = open_bag(bag)
    wanted = sorted(topics) if topics is not None else None
    infos = ({t: reader.require_topic(t) for t in wanted} if wanted is not None
             else reader.topics())
    own = context is None
    ctx = Context() if context is None else context
    if own:
        ctx.init()
    node = Node("bag_play", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    stop = threading.Event()
    spinner = threading.Thread(target=_spin, args=(executor, stop, ctx), name="bag-play-spin",
                               daemon=True)
    try:
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        pubs = {t: node.create_publisher(message_class(i.msgtype), t, qos)
                for t, i in infos.items()}
        pause = _Pause(start_paused)
        node.create_subscription(Bool, "~/pause", lambda m: pause.set(bool(m.data)), 10)
        executor.add_node(node)
        spinner.start()
        _wait_for_subscribers(pubs.values(), wait_s, ctx)
        if start_paused:
            print(f"play: paused; publish false on {node.resolve_topic_name('~/pause')} "
                  "or press Enter to start", file=sys.stderr)
        total = 0
        while ctx.ok():
            total += _play_once(reader, wanted, pubs, rate, pause, ctx)
            if not loop:
                break
        print(f"play: published {total} messages from {bag}", file=sys.stderr)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        stop.set()
        if spinner.is_alive():
            spinner.join(timeout=2.0)       # never exit with a thread inside rclpy's wait
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        if own:
            ctx.try_shutdown()


def _spin(executor: SingleThreadedExecutor, stop: threading.Event, ctx: Context) -> None:
    while not stop.is_set() and ctx.ok():
        executor.spin_once(timeout_sec=0.1)


def _wait_for_subscribers(pubs: Iterable[Any], wait_s: float, ctx: Context) -> None:
    pubs = list(pubs)
    deadline = time.monotonic() + wait_s
    while ctx.ok() and time.monotonic() < deadline:
        if any(p.get_subscription_count() > 0 for p in pubs):
            time.sleep(0.05)     # let the remaining endpoints match too
            return
        time.sleep(0.02)


def _play_once(reader: Any, wanted: list[str] | None, pubs: dict[str, Any], rate: float,
               pause: _Pause, ctx: Context) -> int:
    count = 0
    bag_t0: int | None = None
    wall_t0 = time.monotonic()
    next_report = wall_t0 + _PROGRESS_PERIOD_S
    for m in reader.messages(wanted, raw=True):
        if bag_t0 is None:
            bag_t0 = m.stamp_ns
        wall_t0 += pause.wait(ctx.ok)
        target = wall_t0 + (m.stamp_ns - bag_t0) * 1e-9 / rate
        while ctx.ok() and (delay := target - time.monotonic()) > 0:
            time.sleep(min(delay, 0.1))
            if pause.paused:
                paused_s = pause.wait(ctx.ok)
                wall_t0, target = wall_t0 + paused_s, target + paused_s
        if not ctx.ok():
            break
        pubs[m.topic].publish(bytes(m.msg))
        count += 1
        if time.monotonic() >= next_report:
            next_report += _PROGRESS_PERIOD_S
            print(f"play: {count} messages, bag time {(m.stamp_ns - bag_t0) * 1e-9:.1f} s",
                  file=sys.stderr)
    return count
