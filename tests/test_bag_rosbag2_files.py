"""Bags that rosbag2 itself wrote (tests/data/rosbag2, see its README), and damaged metadata.

The sqlite3 talker bag's metadata.yaml spells the offered QoS profiles differently from its db's
``topics`` table (as rosbag2 wrote them): every message must still be read, as a direct SQL count
says, and the bag must read exactly like its MCAP twin.
"""

from __future__ import annotations

import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from roadside_perception.bag.reader import open_bag
from roadside_perception.errors import BagError

DATA = Path(__file__).parent / "data" / "rosbag2"
SQLITE, MCAP = DATA / "talker_sqlite3", DATA / "talker_mcap"


def _sql_counts(db: Path) -> dict[str, int]:
    con = sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro", uri=True)
    try:
        return dict(con.execute("SELECT t.name, count(m.id) FROM topics t LEFT JOIN messages m "
                                "ON m.topic_id = t.id GROUP BY t.name").fetchall())
    finally:
        con.close()


def test_sqlite3_talker_reads_every_message_despite_qos_strings() -> None:
    meta = yaml.safe_load((SQLITE / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    con = sqlite3.connect(SQLITE / "talker.db3")
    db_qos = dict(con.execute("SELECT name, offered_qos_profiles FROM topics").fetchall())
    con.close()
    meta_qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
                for t in meta["topics_with_message_count"]}
    assert db_qos["/topic"] != meta_qos["/topic"]          # the trap: they differ
    reader = open_bag(SQLITE)
    counts = {t: i.count for t, i in reader.topics().items()}
    assert counts == _sql_counts(SQLITE / "talker.db3") == {
        "/topic": 10, "/rosout": 10, "/parameter_events": 0}
    assert sum(1 for _ in reader.messages()) == 20
    assert reader.warnings == [] and reader.stopped_at is None and not reader.skipped


def test_sqlite3_and_mcap_twins_read_alike() -> None:
    a, b = open_bag(SQLITE), open_bag(MCAP)
    assert {t: (i.msgtype, i.count, i.first_stamp_ns, i.last_stamp_ns)
            for t, i in a.topics().items()} == {
        t: (i.msgtype, i.count, i.first_stamp_ns, i.last_stamp_ns) for t, i in b.topics().items()}

    def frames(reader):
        return sorted((m.topic, m.stamp_ns, m.msg.data if m.topic == "/topic" else m.msg.msg)
                      for m in reader.messages())

    got = frames(a)
    assert got == frames(b) and len(got) == 20
    assert [d for t, _, d in got if t == "/topic"][:2] == ["Hello, world! 0", "Hello, world! 1"]
    assert b.warnings == []


def test_counts_differing_from_metadata_warn_once(tmp_path: Path) -> None:
    bag = tmp_path / "talker"
    shutil.copytree(SQLITE, bag)
    text = (bag / "metadata.yaml").read_text()
    (bag / "metadata.yaml").write_text(text.replace("message_count: 10\n", "message_count: 12\n",
                                                    1))
    reader = open_bag(bag)
    reader.topics()
    list(reader.messages())
    assert len(reader.warnings) == 1
    assert "topic '/topic' has 10 message(s) in the data but metadata.yaml says 12" in (
        reader.warnings[0])


@pytest.mark.parametrize("name", ["wrong_format_mcap", "wrong_format_sqlite3"])
def test_non_cdr_encoding_is_named(name: str) -> None:
    reader = open_bag(DATA / name)
    info = reader.topics()["/test_topic"]
    assert (info.serialization_format, info.count) == ("wrong_format", 3)
    assert any("'/test_topic'" in w and "'wrong_format' cannot be decoded" in w
               for w in reader.warnings), reader.warnings
    assert list(reader.messages()) == []
    assert reader.skipped["/test_topic"] == {"encoding 'wrong_format' (expected 'cdr')": 3}
    with pytest.raises(BagError, match=r"'/test_topic' .* message encoding 'wrong_format'"):
        reader.require_topic("/test_topic", ["test_msgs/msg/BasicTypes"])


def _bag_tool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "roadside_perception.cli.bag_tool", *args],
                          capture_output=True, text=True, timeout=120)


def _damaged_metadata(tmp_path: Path, how: str) -> Path:
    bag = tmp_path / how
    shutil.copytree(SQLITE, bag)
    meta = bag / "metadata.yaml"
    if how == "missing_data_file":
        (bag / "talker.db3").unlink()
    elif how == "binary_garbage":
        meta.write_bytes(bytes(range(256)) * 4)
    elif how == "parent_dir":
        meta.write_text(meta.read_text().replace("- talker.db3", "- .."))
    elif how == "absolute_path":
        meta.write_text(meta.read_text().replace("- talker.db3", "- /etc/passwd"))
    elif how == "not_yaml":
        meta.write_text("rosbag2_bagfile_information: [unclosed\n")
    elif how == "no_storage":
        meta.write_text("rosbag2_bagfile_information: {version: 4}\n")
    return bag


@pytest.mark.parametrize(("how", "match"), [
    ("missing_data_file", r"data file 'talker.db3' is missing"),
    ("binary_garbage", r"not UTF-8 text"),
    ("parent_dir", r"entry '\.\.' leaves the bag directory"),
    ("absolute_path", r"entry '/etc/passwd' leaves the bag directory"),
    ("not_yaml", r"not valid YAML at line"),
    ("no_storage", r"storage_identifier None"),
])
def test_metadata_problems_are_one_line_errors(tmp_path: Path, how: str, match: str) -> None:
    bag = _damaged_metadata(tmp_path, how)
    with pytest.raises(BagError, match=match):
        open_bag(bag)
    if how in ("missing_data_file", "parent_dir"):       # and through the CLI: one line, exit 1
        proc = _bag_tool("info", str(bag))
        assert proc.returncode == 1 and "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_truncated_sqlite3_file_reads_what_is_there(tmp_path: Path) -> None:
    bag = tmp_path / "cut"
    shutil.copytree(SQLITE, bag)
    data = (bag / "talker.db3").read_bytes()
    (bag / "talker.db3").write_bytes(data[:len(data) // 2])
    reader = open_bag(bag)
    reader.topics()
    assert reader.stopped_at is not None and "talker.db3" in reader.stopped_at.file
    assert any("damaged bag" in w for w in reader.warnings)
    proc = _bag_tool("info", str(bag))
    assert proc.returncode == 0 and "Traceback" not in proc.stderr
    assert sum(ln.startswith("WARNING: damaged bag") for ln in proc.stderr.splitlines()) == 1


def test_info_json_into_a_closed_pipe_is_quiet() -> None:
    """`info --json | head`: the reader has gone before info writes; no traceback, exit 0."""
    proc = subprocess.Popen([sys.executable, "-m", "roadside_perception.cli.bag_tool", "info",
                             "--json", str(SQLITE)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdout.close()                     # closed before the child writes a byte
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0
    assert "Traceback" not in err and "BrokenPipe" not in err, err
