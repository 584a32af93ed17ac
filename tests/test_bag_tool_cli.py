"""bag_tool play / record: every command-line option reaches run_play / run_record (stubbed,
no ROS graph; the options' behaviour is tested on a live graph in tests/ros/)."""

from __future__ import annotations

import os
import pty
import sys
import types
from pathlib import Path
from typing import Any

import pytest
from roadside_perception.cli.bag_tool import _foreground_tty, build_parser, run


@pytest.fixture()
def calls(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, Any, dict[str, Any]]]:
    got: list[tuple[str, Any, dict[str, Any]]] = []
    play = types.ModuleType("roadside_perception.ros.bag_play")
    play.run_play = lambda bag, **kw: got.append(("play", bag, kw)) or 0  # type: ignore
    rec = types.ModuleType("roadside_perception.ros.bag_record")
    rec.run_record = (lambda topics, out, **kw:  # type: ignore
                      got.append(("record", topics, {"out": out, **kw})) or 0)
    monkeypatch.setitem(sys.modules, "roadside_perception.ros.bag_play", play)
    monkeypatch.setitem(sys.modules, "roadside_perception.ros.bag_record", rec)
    return got


def _run(argv: list[str]) -> int:
    return run(**vars(build_parser().parse_args(argv)))


def test_every_play_option_reaches_run_play(calls, tmp_path: Path) -> None:
    assert _run(["play", "bag", "-r", "2.5", "--loop", "--topics", "/a", "/b", "--clock", "100",
                 "--start-offset", "1.5", "--duration", "3", "-m", "/a:=/x", "/b:=/y",
                 "--qos-profile-overrides-path", "q.yaml", "--restamp", "-p",
                 "--wait-for-subscribers", "0.5"]) == 0
    (_, bag, kw), = calls
    assert bag == Path("bag")
    assert kw == {"rate": 2.5, "loop": True, "topics": ["/a", "/b"], "start_paused": True,
                  "clock_hz": 100.0, "start_offset_s": 1.5, "duration_s": 3.0,
                  "remap": ["/a:=/x", "/b:=/y"], "qos_profile_overrides_path": Path("q.yaml"),
                  "restamp": True, "keyboard_fd": None, "wait_for_subscribers_s": 0.5,
                  "companion": None}  # no --mode: play only, no detector in the process
    calls.clear()
    assert _run(["play", "bag"]) == 0
    assert calls[0][2] | {"clock_hz": None, "rate": 1.0, "loop": False, "topics": None,
                          "start_offset_s": 0.0, "duration_s": None, "remap": (),
                          "restamp": False} == calls[0][2]


def test_keyboard_only_on_a_foreground_terminal(calls, monkeypatch: pytest.MonkeyPatch) -> None:
    master, slave = pty.openpty()
    try:
        tty_in = os.fdopen(slave, "r", closefd=False)
        assert _foreground_tty(tty_in) is None  # a terminal, but we are not its foreground job
        monkeypatch.setattr(os, "tcgetpgrp", lambda fd: os.getpgrp())
        assert _foreground_tty(tty_in) == slave
        monkeypatch.setattr(sys, "stdin", tty_in)
        assert _run(["play", "bag"]) == 0
        assert _run(["play", "bag", "--disable-keyboard-controls"]) == 0
        assert [c[2]["keyboard_fd"] for c in calls] == [slave, None]
    finally:
        os.close(master)
        os.close(slave)
    assert _foreground_tty(types.SimpleNamespace(isatty=lambda: False)) is None


def test_every_record_option_reaches_run_record(calls) -> None:
    assert _run(["record", "/a", "--topics", "/b:std_msgs/msg/String", "-a", "-e", "^/c",
                 "-x", "rosout", "--include-hidden-topics", "-o", "out", "-s", "sqlite3",
                 "-b", "1000", "-d", "60", "--duration-s", "5", "--max-messages", "9",
                 "--discovery-timeout", "2", "--overwrite"]) == 0
    (_, topics, kw), = calls
    assert topics == ["/a", "/b:std_msgs/msg/String"]
    assert kw == {"out": Path("out"), "duration_s": 5.0, "max_messages": 9, "all_topics": True,
                  "regex": "^/c", "exclude": "rosout", "include_hidden": True,
                  "storage": "sqlite3", "compression": None, "max_bag_size_bytes": 1000,
                  "max_bag_duration_s": 60.0, "discovery_timeout_s": 2.0, "overwrite": True}
    calls.clear()
    assert _run(["record", "--all", "--compression", "zstd", "--out", "o"]) == 0
    assert (calls[0][1], calls[0][2]["compression"], calls[0][2]["storage"]) == ([], "zstd",
                                                                               "mcap")
    for bad in (["record", "/a", "-o", "o", "-s", "rosbag1"],
                ["record", "/a", "-o", "o", "--compression", "lz4"],
                ["record", "/a", "-o", "o", "-b", "0"]):
        with pytest.raises(SystemExit):
            build_parser().parse_args(bad)
