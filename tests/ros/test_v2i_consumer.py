"""V2I consumer: strict validation (invalid counted), latency from the stamp, CSV, table."""

from __future__ import annotations

import csv
import threading
import time

import pytest
from roadside_perception.ros.v2i_consumer import CSV_COLUMNS, V2IConsumer, main
from ros_helpers import FakePerception, RosHarness, bgr_frame
from std_msgs.msg import String


def _states_json(stamp_ns: int, n: int = 2) -> str:
    return FakePerception().process(stamp_ns, bgr_frame(1, n, 2)).to_json()


def test_valid_and_invalid_messages_counted_latency_and_csv(ros: RosHarness, tmp_path) -> None:
    path = tmp_path / "states.csv"
    node = ros.add_node(V2IConsumer(csv_path=path, context=ros.ctx))
    pub = ros.publisher(String, "/vehicle_states")
    ros.wait_matched(pub)
    now_ns = ros.probe.get_clock().now().nanoseconds
    stamp_ns = now_ns - 250_000_000                       # 250 ms old
    pub.publish(String(data=_states_json(stamp_ns)))
    pub.publish(String(data='{"schema":"roadside_msgs_py/VehicleStateArray","version":99}'))
    pub.publish(String(data="not json"))
    assert ros.spin_until(lambda: node.received == 3)
    assert node.invalid == 2
    med, p95 = node.latency_summary()
    assert 250.0 <= med < 2000.0 and p95 == pytest.approx(med)
    table = node.table()
    assert "vehicles 2" in table and "confirmed" in table
    node.destroy_node()                                   # closes the CSV
    rows = list(csv.DictReader(path.open()))
    assert tuple(rows[0]) == CSV_COLUMNS and len(rows) == 2
    assert [int(r["track_id"]) for r in rows] == [1, 2]
    assert {int(r["stamp_ns"]) for r in rows} == {stamp_ns}
    assert rows[0]["status"] == "confirmed"


def test_main_with_max_messages_exits_zero(ros: RosHarness, tmp_path, capsys) -> None:
    path = tmp_path / "out.csv"
    result: list[int] = []
    worker = threading.Thread(target=lambda: result.append(main(
        ["v2i_consumer", "--csv", str(path), "--max-messages", "2", "--duration-s", "20"])))
    worker.start()
    pub = ros.publisher(String, "/vehicle_states")
    deadline = time.monotonic() + 20
    while worker.is_alive() and time.monotonic() < deadline:
        pub.publish(String(data=_states_json(5, n=1)))
        ros.spin_until(lambda: False, timeout_s=0.05)
    worker.join(timeout=5)
    assert result == [0]
    assert "0 invalid" in capsys.readouterr().out
    rows = list(csv.DictReader(path.open()))
    assert len(rows) >= 2 and rows[0]["track_id"] == "1"


def test_unwritable_csv_exits_one(capsys, tmp_path) -> None:
    code = main(["v2i_consumer", "--csv", str(tmp_path / "no" / "dir.csv"), "--duration-s",
                 "0.1"])
    assert code == 1
    assert "cannot write" in capsys.readouterr().err
