"""Playback timing and controls of bag_tool play (ROS-free part): clock, keys, remaps, window."""

from __future__ import annotations

import pytest
from roadside_perception.bag.playback import (
    FASTER,
    SLOWER,
    STEP,
    TOGGLE,
    PlaybackClock,
    parse_keys,
    parse_remaps,
    play_window,
)
from roadside_perception.errors import ConfigError


class FakeMonotonic:
    def __init__(self) -> None:
        self.ns = 1_000

    def __call__(self) -> int:
        return self.ns


def test_clock_runs_at_rate_holds_while_paused_and_jumps() -> None:
    mono = FakeMonotonic()
    clock = PlaybackClock(5_000_000_000, rate=2.0, monotonic_ns=mono)
    mono.ns += 1_000_000_000                       # 1 s of wall time at rate 2
    assert clock.now_ns() == 7_000_000_000
    assert clock.seconds_until(8_000_000_000) == pytest.approx(0.5)
    assert clock.seconds_until(6_000_000_000) == 0.0
    clock.set_paused(True)
    mono.ns += 3_000_000_000
    assert clock.now_ns() == 7_000_000_000 and clock.seconds_until(8_000_000_000) is None
    clock.set_paused(False)
    mono.ns += 500_000_000
    assert clock.now_ns() == 8_000_000_000
    clock.set_rate(0.5)
    mono.ns += 1_000_000_000
    assert clock.now_ns() == 8_500_000_000
    clock.jump(1_000)
    assert clock.now_ns() == 1_000
    with pytest.raises(ConfigError, match="must be > 0"):
        clock.set_rate(0.0)
    with pytest.raises(ConfigError, match="must be > 0"):
        PlaybackClock(0, rate=-1.0)


def test_parse_keys_as_ros2_bag_play() -> None:
    assert parse_keys(b" ") == [TOGGLE]
    assert parse_keys(b"\x1b[C\x1b[A\x1b[Bx s+-\n") == [STEP, FASTER, SLOWER, TOGGLE, STEP,
                                                        FASTER, SLOWER, TOGGLE]
    assert parse_keys(b"\x1bOC") == [STEP]
    assert parse_keys(b"qz") == []


def test_parse_remaps() -> None:
    assert parse_remaps(["/a:=/b", " c := /d/e "]) == [("/a", "/b"), ("c", "/d/e")]
    for bad in ("/a", "/a:=", ":=/b", "/a:=/b:=/c"):
        with pytest.raises(ConfigError, match="expected FROM:=TO"):
            parse_remaps([bad])


def test_play_window() -> None:
    s = 10**9
    assert play_window(100 * s, 110 * s) == (100 * s, 110 * s)
    assert play_window(100 * s, 110 * s, 2.5, 3.0) == (102_500_000_000, 105_500_000_000)
    assert play_window(100 * s, 110 * s, 8.0, 30.0) == (108 * s, 110 * s)
    with pytest.raises(ConfigError, match="past the end of the bag"):
        play_window(100 * s, 110 * s, 11.0)
    with pytest.raises(ConfigError, match=">= 0"):
        play_window(100 * s, 110 * s, -1.0)
    with pytest.raises(ConfigError, match="> 0"):
        play_window(100 * s, 110 * s, 0.0, 0.0)
