"""Playback timing and controls of ``bag_tool play`` (ROS-free; the rclpy side: rp.ros.bag_play).

- :class:`PlaybackClock`: the player's clock in *bag time* (integer ns). It runs at ``rate`` times
  the monotonic clock, stands still while paused, and can jump (start offset, loop restart, a
  step while paused). The player publishes a message once the clock reaches its bag stamp and,
  with ``--clock``, publishes this clock on ``/clock``; so a paused player pauses the graph.
- :func:`parse_keys`: terminal key presses -> playback commands (the ``ros2 bag play`` keys:
  space pauses/resumes, right arrow plays the next message while paused, up/down change the
  rate by 10 %; also Enter, ``s``, ``+``/``-``).
- :func:`parse_remaps`: ``FROM:=TO`` rules, as ``ros2 bag play --remap``.
- :func:`play_window`: the bag-time window ``[start, end]`` that ``--start-offset`` and
  ``--duration`` select.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable

from ..errors import ConfigError

#: rate factor of one up/down key press
RATE_STEP = 1.1

TOGGLE, STEP, FASTER, SLOWER = "toggle_pause", "play_next", "faster", "slower"

_KEYS: tuple[tuple[bytes, str], ...] = (
    (b"\x1b[A", FASTER), (b"\x1b[B", SLOWER), (b"\x1b[C", STEP),
    (b"\x1bOA", FASTER), (b"\x1bOB", SLOWER), (b"\x1bOC", STEP),   # application cursor mode
    (b" ", TOGGLE), (b"\n", TOGGLE), (b"\r", TOGGLE),
    (b"s", STEP), (b"+", FASTER), (b"-", SLOWER),
)

KEY_HELP = ("keys: space pause/resume, right arrow (or s) next message while paused, "
            "up/down (or +/-) rate x1.1 / /1.1")


def parse_keys(data: bytes) -> list[str]:
    """Commands in a chunk of terminal input; unknown bytes are ignored."""
    out: list[str] = []
    i = 0
    while i < len(data):
        for seq, cmd in _KEYS:
            if data.startswith(seq, i):
                out.append(cmd)
                i += len(seq)
                break
        else:
            i += 1
    return out


def parse_remaps(rules: Iterable[str]) -> list[tuple[str, str]]:
    """``["/a:=/b"]`` -> ``[("/a", "/b")]``; ConfigError naming a malformed rule."""
    out = []
    for rule in rules:
        src, sep, dst = str(rule).partition(":=")
        if not sep or not src.strip() or not dst.strip() or ":=" in dst:
            raise ConfigError(f"remap rule {rule!r} is malformed; expected FROM:=TO "
                              "(e.g. /camera/image_raw/compressed:=/cam1/image_raw/compressed)")
        out.append((src.strip(), dst.strip()))
    return out


def play_window(first_ns: int, last_ns: int, start_offset_s: float = 0.0,
                duration_s: float | None = None) -> tuple[int, int]:
    """Bag-time ``(start_ns, end_ns)`` (inclusive) to play; ConfigError when empty or invalid."""
    if not start_offset_s >= 0:
        raise ConfigError(f"start offset {start_offset_s!r} s must be >= 0")
    if duration_s is not None and not duration_s > 0:
        raise ConfigError(f"duration {duration_s!r} s must be > 0")
    start = first_ns + round(start_offset_s * 1e9)
    if start > last_ns:
        raise ConfigError(f"start offset {start_offset_s} s is past the end of the bag "
                          f"({(last_ns - first_ns) * 1e-9:.3f} s long)")
    end = last_ns if duration_s is None else min(last_ns, start + round(duration_s * 1e9))
    return start, end


class PlaybackClock:
    """Bag time (ns) advancing at ``rate`` x the monotonic clock; thread-safe.

    ``monotonic_ns`` is injectable for tests.
    """

    def __init__(self, start_ns: int, rate: float = 1.0, paused: bool = False, *,
                 monotonic_ns: Callable[[], int] = time.monotonic_ns) -> None:
        if not rate > 0:
            raise ConfigError(f"play rate {rate!r} must be > 0")
        self._lock = threading.Lock()
        self._mono = monotonic_ns
        self._bag = int(start_ns)
        self._wall = monotonic_ns()
        self._rate = float(rate)
        self._paused = bool(paused)

    def _now_locked(self) -> int:
        if self._paused:
            return self._bag
        return self._bag + round((self._mono() - self._wall) * self._rate)

    def now_ns(self) -> int:
        with self._lock:
            return self._now_locked()

    @property
    def rate(self) -> float:
        return self._rate

    @property
    def paused(self) -> bool:
        return self._paused

    def jump(self, bag_ns: int) -> None:
        """Set the clock to ``bag_ns`` (keeps paused/running)."""
        with self._lock:
            self._bag, self._wall = int(bag_ns), self._mono()

    def set_paused(self, paused: bool) -> None:
        with self._lock:
            if paused != self._paused:
                self._bag, self._wall = self._now_locked(), self._mono()
                self._paused = paused

    def set_rate(self, rate: float) -> None:
        if not rate > 0:
            raise ConfigError(f"play rate {rate!r} must be > 0")
        with self._lock:
            self._bag, self._wall = self._now_locked(), self._mono()
            self._rate = float(rate)

    def seconds_until(self, bag_ns: int) -> float | None:
        """Wall seconds until the clock reaches ``bag_ns`` (0 if reached); None while paused."""
        with self._lock:
            if self._paused:
                return None
            return max(0.0, (bag_ns - self._now_locked()) * 1e-9 / self._rate)
