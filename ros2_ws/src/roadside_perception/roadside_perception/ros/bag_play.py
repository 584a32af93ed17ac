"""Play a rosbag2 / MCAP bag onto a live ROS graph, as ``ros2 bag play`` does.

    bag_tool play bags/sample/bag --clock --loop        (the bag tool dispatches here)

Messages are read raw (CDR bytes) by ``rp.bag.reader`` and handed to ``Publisher.publish(bytes)``
unchanged: no per-field conversion, header stamps exactly as recorded (unless ``restamp``). Each
topic is published with its recorded type under its recorded name, or the name a ``remap`` rule
(``FROM:=TO``, applied as rcl remapping rules of the player node) gives it; QoS reliable, keep
last 10, unless the ``--qos-profile-overrides-path`` YAML (the ``ros2 bag play`` form, keyed by
the bag's topic name) says otherwise.

Timing follows the bag (log) stamps on a :class:`~rp.bag.playback.PlaybackClock` running at
``rate``: a message is published once the clock reaches its stamp. ``start_offset_s`` /
``duration_s`` select a window of the bag; ``loop`` restarts at the window's start (the stamps
jump back: the detector resets its tracker).

``clock_hz``: publish ``/clock`` (``rosgraph_msgs/Clock``) from the playback clock at that rate
(wall time) and right before every message, so nodes with ``use_sim_time:=true`` see bag time
and measure latency against it; a paused player holds the clock. ``restamp``: rewrite the
``header.stamp`` of every message that has one to the current clock (the playback clock with
``clock_hz``, else the system clock), for latency tests against wall time.

Pause: ``start_paused``; ``~/pause`` (``std_msgs/Bool``: true pauses, false resumes); on a
terminal (``keyboard_fd``; the CLI passes stdin when it is a TTY) the keys of
:data:`~rp.bag.playback.KEY_HELP`. Progress: one line rewritten in place on a terminal, else a
line every few seconds, on stderr.

Before the first message the player waits up to ``wait_for_subscribers_s`` for any subscriber to
match (DDS discovery), so the start of a short bag is not lost.
"""

from __future__ import annotations

import os
import select
import sys
import threading
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import IO, Any

import yaml
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool

from ..bag.playback import (
    FASTER,
    KEY_HELP,
    RATE_STEP,
    SLOWER,
    STEP,
    TOGGLE,
    PlaybackClock,
    parse_keys,
    parse_remaps,
    play_window,
)
from ..bag.reader import open_bag
from ..errors import ConfigError, RoadsideError
from .conversions import ns_to_stamp
from .typesupport import message_class

_PROGRESS_PERIOD_S = 5.0          # not a terminal: one progress line this often
_TTY_PROGRESS_PERIOD_S = 0.25     # terminal: the line is rewritten this often
_SLICE_S = 0.05                   # longest sleep between checks of keys / pause / shutdown

_POLICIES = {"history": HistoryPolicy, "reliability": ReliabilityPolicy,
             "durability": DurabilityPolicy, "liveliness": LivelinessPolicy}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


def default_qos() -> QoSProfile:
    return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def load_qos_overrides(path: Path | str) -> dict[str, QoSProfile]:
    """Read a ``ros2 bag play --qos-profile-overrides-path`` YAML: topic -> QoS policies.

    Each topic maps policy short keys to values (``history: keep_last``, ``depth: 5``,
    ``reliability: best_effort``, ``durability: transient_local``, ``liveliness: automatic``,
    ``deadline: {sec: 0, nsec: 0}``, ``lifespan``, ``liveliness_lease_duration``,
    ``avoid_ros_namespace_conventions: false``); unnamed policies keep the player's default
    (reliable, keep last 10, volatile). ConfigError names the file, topic and key.
    """
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"QoS overrides {str(p)!r}: cannot read: {err}") from err
    if not isinstance(doc, dict):
        raise ConfigError(f"QoS overrides {str(p)!r}: expected a mapping of topic names to "
                          f"QoS policies, got {type(doc).__name__}")
    out: dict[str, QoSProfile] = {}
    for topic, policies in doc.items():
        where = f"QoS overrides {str(p)!r}, topic {topic!r}"
        if not isinstance(policies, dict):
            raise ConfigError(f"{where}: expected a mapping of QoS policies, got {policies!r}")
        qos = default_qos()
        for key, value in policies.items():
            try:
                if key in _POLICIES:
                    setattr(qos, key, _POLICIES[key].get_from_short_key(str(value)))
                elif key == "depth":
                    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                        raise ValueError("expected an integer >= 0")
                    qos.depth = value
                elif key in _DURATIONS:
                    if (not isinstance(value, dict) or set(value) != {"sec", "nsec"}
                            or not all(isinstance(v, int) for v in value.values())):
                        raise ValueError("expected {sec: int, nsec: int}")
                    setattr(qos, key, Duration(seconds=value["sec"], nanoseconds=value["nsec"]))
                elif key == "avoid_ros_namespace_conventions":
                    if not isinstance(value, bool):
                        raise ValueError("expected true or false")
                    qos.avoid_ros_namespace_conventions = value
                else:
                    raise ValueError(f"unknown policy; expected one of "
                                     f"{sorted([*_POLICIES, 'depth', *_DURATIONS])}")
            except (KeyError, ValueError, TypeError) as err:
                raise ConfigError(f"{where}: {key}: {value!r} is invalid ({err})") from err
        out[str(topic)] = qos
    return out


class _Keyboard:
    """Non-blocking key reader on a terminal fd (cbreak mode while playing, restored after)."""

    def __init__(self, fd: int) -> None:
        import termios
        import tty

        self.fd = fd
        try:
            self._saved = termios.tcgetattr(fd)
        except termios.error as err:
            raise ConfigError(f"keyboard controls: fd {fd} is not a terminal ({err}); "
                              "expected a TTY (or no keyboard controls)") from err
        tty.setcbreak(fd)

    def commands(self) -> list[str]:
        ready, _, _ = select.select([self.fd], [], [], 0)
        return parse_keys(os.read(self.fd, 64)) if ready else []

    def close(self) -> None:
        import termios

        termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)


def run_play(bag: Path | str, rate: float = 1.0, loop: bool = False,
             topics: Iterable[str] | None = None, start_paused: bool = False, *,
             clock_hz: float | None = None, start_offset_s: float = 0.0,
             duration_s: float | None = None, remap: Iterable[str] = (),
             qos_profile_overrides_path: Path | str | None = None, restamp: bool = False,
             keyboard_fd: int | None = None, progress: IO[str] | None = None,
             wait_for_subscribers_s: float = 1.0, context: Context | None = None,
             companion: Any | None = None) -> int:
    """Publish ``bag``'s messages (``topics``: all when None). 0 when done, 1 on an error.

    ``companion``: nodes that run in the player's process and executor, e.g. the detector of
    ``bag_tool play --mode`` (:class:`rp.ros.play_detector.PlayDetector`):
    ``companion.start(context, played)`` returns them once the publishers exist (``played``:
    bag topic -> (published name, message type)); ``companion.finish()`` runs after the last
    message of a complete playback (not on Ctrl-C); the nodes are destroyed with the player's.
    """
    try:
        if not rate > 0:
            raise ConfigError(f"play rate {rate!r} must be > 0")
        if clock_hz is not None and not clock_hz > 0:
            raise ConfigError(f"--clock frequency {clock_hz!r} Hz must be > 0")
        overrides = (load_qos_overrides(qos_profile_overrides_path)
                     if qos_profile_overrides_path is not None else {})
        player = _Player(Path(bag), float(rate), loop, topics, start_paused, clock_hz,
                         start_offset_s, duration_s, parse_remaps(remap), overrides, restamp,
                         keyboard_fd, progress or sys.stderr)
        player.companion = companion
        return player.play(wait_for_subscribers_s, context)
    except RoadsideError as err:
        print(f"play: {err}", file=sys.stderr)
        return 1


class _Player:
    def __init__(self, bag: Path, rate: float, loop: bool, topics: Iterable[str] | None,
                 start_paused: bool, clock_hz: float | None, start_offset_s: float,
                 duration_s: float | None, remaps: list[tuple[str, str]],
                 overrides: Mapping[str, QoSProfile], restamp: bool, keyboard_fd: int | None,
                 progress: IO[str]) -> None:
        self.bag = bag
        self.reader = open_bag(bag)
        self.wanted = sorted(topics) if topics is not None else None
        self.infos = ({t: self.reader.require_topic(t) for t in self.wanted}
                      if self.wanted is not None else self.reader.topics())
        span = self.reader.time_range_ns()
        if span is None:
            raise ConfigError(f"bag {str(bag)!r} has no messages to play")
        self.first_ns, self.last_ns = span
        self.start_ns, self.end_ns = play_window(span[0], span[1], start_offset_s, duration_s)
        self.loop, self.restamp, self.clock_hz = loop, restamp, clock_hz
        self.remaps, self.overrides = remaps, overrides
        self.start_paused = start_paused
        # held until the subscribers have matched, so /clock never jumps back at the start
        self.clock = PlaybackClock(self.start_ns, rate, paused=True)
        self.keyboard_fd = keyboard_fd
        self.out = progress
        self.tty = bool(getattr(progress, "isatty", lambda: False)())
        self.published = 0
        self.passes = 0
        self._step = False
        self._next_progress = 0.0
        self.keyboard: _Keyboard | None = None
        self._has_header: dict[str, bool] = {}
        self.companion: Any | None = None
        self._classes = {t: message_class(i.msgtype) for t, i in self.infos.items()}
        for t in sorted(set(overrides) - set(self.infos)):
            print(f"play: QoS override for {t!r} ignored: no such topic among those played",
                  file=sys.stderr)

    # -- graph ----------------------------------------------------------------------------
    def play(self, wait_s: float, context: Context | None) -> int:
        own = context is None
        ctx = Context() if context is None else context
        if own:
            ctx.init()
        cli_args = ["--ros-args"] + [a for src, dst in self.remaps
                                     for a in ("-r", f"{src}:={dst}")]
        node = Node("bag_play", context=ctx, cli_args=cli_args if self.remaps else None)
        executor = SingleThreadedExecutor(context=ctx)
        stop = threading.Event()
        spinner = threading.Thread(target=_spin, args=(executor, stop, ctx),
                                   name="bag-play-spin", daemon=True)
        keyboard: _Keyboard | None = None
        extra: list[Node] = []
        try:
            if self.keyboard_fd is not None:
                keyboard = _Keyboard(self.keyboard_fd)
            self.node, self.ctx = node, ctx
            self.pubs = {t: node.create_publisher(self._classes[t], t,
                                                  self.overrides.get(t, default_qos()))
                         for t in self.infos}
            self.clock_pub = None
            if self.clock_hz is not None:
                self.clock_pub = node.create_publisher(
                    Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
                node.create_timer(1.0 / self.clock_hz, self._publish_clock)
            node.create_subscription(Bool, "~/pause",
                                     lambda m: self.clock.set_paused(bool(m.data)), 10)
            executor.add_node(node)
            if self.companion is not None:
                played = {t: (p.topic_name, self.infos[t].msgtype) for t, p in self.pubs.items()}
                extra = list(self.companion.start(ctx, played))
                for n in extra:
                    executor.add_node(n)
            spinner.start()
            self.keyboard = keyboard
            _wait_for_subscribers(self.pubs.values(), wait_s, ctx, self.clock_pub)
            self.clock.set_paused(self.start_paused)
            if self.clock.paused:
                print(f"play: paused; publish false on {node.resolve_topic_name('~/pause')}"
                      + (" or press space" if keyboard else "") + " to start", file=sys.stderr)
            if keyboard is not None:
                print(f"play: {KEY_HELP}", file=sys.stderr)
            while ctx.ok():
                before = self.published
                if not self._play_once():
                    break
                self.passes += 1
                if self.published == before:
                    print("play: no message of the played topics in the window "
                          f"[{self.start_ns}, {self.end_ns}] ns", file=sys.stderr)
                    break
                if not self.loop:
                    break
            self._end_progress()
            print(f"play: published {self.published} messages from {self.bag}", file=sys.stderr)
            if self.companion is not None and ctx.ok():
                self.companion.finish()
            return 0
        except KeyboardInterrupt:
            self._end_progress()
            return 0
        finally:
            if keyboard is not None:
                keyboard.close()
            stop.set()
            if spinner.is_alive():
                spinner.join(timeout=2.0)       # never exit with a thread inside rclpy's wait
            executor.shutdown(timeout_sec=1.0)
            for n in extra:
                n.destroy_node()
            node.destroy_node()
            if own:
                ctx.try_shutdown()

    def _publish_clock(self) -> None:
        if self.clock_pub is not None:
            ns = self.clock.now_ns()
            self.clock_pub.publish(Clock(clock=ns_to_stamp(ns)))

    # -- one pass over the window ------------------------------------------------------------
    def _play_once(self) -> bool:
        """Publish the window once; False when shut down before its end."""
        self.clock.jump(self.start_ns)
        self._next_progress = 0.0
        for m in self.reader.messages(self.wanted, raw=True):
            if m.stamp_ns < self.start_ns:
                continue
            if m.stamp_ns > self.end_ns:
                break
            if not self._wait_until(m.stamp_ns):
                return False
            self._publish(m.topic, m.msg)
        return self.ctx.ok()

    def _wait_until(self, stamp_ns: int) -> bool:
        while self.ctx.ok():
            self._handle_keys()
            if self._step:
                self._step = False
                if self.clock.paused:
                    self.clock.jump(max(stamp_ns, self.clock.now_ns()))
                    return True
            wait = self.clock.seconds_until(stamp_ns)
            if wait is not None and wait <= 0:
                return True
            self._show_progress()
            time.sleep(_SLICE_S if wait is None else min(wait, _SLICE_S))
        return False

    def _handle_keys(self) -> None:
        if self.keyboard is None:
            return
        for cmd in self.keyboard.commands():
            if cmd == TOGGLE:
                self.clock.set_paused(not self.clock.paused)
            elif cmd == STEP:
                self._step = self.clock.paused
            elif cmd in (FASTER, SLOWER):
                self.clock.set_rate(self.clock.rate * (RATE_STEP if cmd == FASTER
                                                       else 1.0 / RATE_STEP))
            self._next_progress = 0.0

    def _publish(self, topic: str, data: Any) -> None:
        if self.clock_pub is not None:
            self._publish_clock()    # the clock has reached the stamp before the message lands
        pub = self.pubs[topic]
        if self.restamp and self._header_type(topic):
            msg = deserialize_message(bytes(data), self._classes[topic])
            now = self.clock.now_ns() if self.clock_pub is not None else time.time_ns()
            msg.header.stamp = ns_to_stamp(now)
            pub.publish(msg)
        else:
            pub.publish(bytes(data))
        self.published += 1
        self._show_progress()

    def _header_type(self, topic: str) -> bool:
        if topic not in self._has_header:
            fields = getattr(self._classes[topic], "get_fields_and_field_types", dict)()
            self._has_header[topic] = fields.get("header") == "std_msgs/Header"
        return self._has_header[topic]

    # -- progress ---------------------------------------------------------------------------
    def _show_progress(self, force: bool = False) -> None:
        now = time.monotonic()
        if now < self._next_progress and not force:
            return
        first = self._next_progress == 0.0
        self._next_progress = now + (_TTY_PROGRESS_PERIOD_S if self.tty else _PROGRESS_PERIOD_S)
        if first and not self.tty and not force:
            return                   # plain log: the first line after a period, not at once
        state = "PAUSED" if self.clock.paused else "RUNNING"
        bag_ns = self.clock.now_ns()
        line = (f"[{state}] bag time {bag_ns * 1e-9:.3f}  "
                f"{(bag_ns - self.start_ns) * 1e-9:.1f}/{(self.end_ns - self.start_ns) * 1e-9:.1f}"
                f" s  rate {self.clock.rate:.2f}  loop {self.passes + 1}  "
                f"published {self.published}")
        if self.tty:
            self.out.write("\r" + line + "\x1b[K")
        else:
            self.out.write("play: " + line + "\n")
        self.out.flush()

    def _end_progress(self) -> None:
        if self.tty:
            self._show_progress(force=True)      # the final state, then leave the line
            self.out.write("\n")
            self.out.flush()


def _spin(executor: SingleThreadedExecutor, stop: threading.Event, ctx: Context) -> None:
    try:
        while not stop.is_set() and ctx.ok():
            executor.spin_once(timeout_sec=0.05)
    except ExternalShutdownException:
        pass                     # the context was shut down (Ctrl-C, or its owner)


def _wait_for_subscribers(pubs: Iterable[Any], wait_s: float, ctx: Context,
                          clock_pub: Any | None = None) -> None:
    """Until a data subscriber (and, with /clock, a clock subscriber) matched, or ``wait_s``."""
    pubs = list(pubs)
    deadline = time.monotonic() + wait_s
    while ctx.ok() and time.monotonic() < deadline:
        if any(p.get_subscription_count() > 0 for p in pubs) and (
                clock_pub is None or clock_pub.get_subscription_count() > 0):
            time.sleep(0.05)     # let the remaining endpoints match too
            return
        time.sleep(0.02)
