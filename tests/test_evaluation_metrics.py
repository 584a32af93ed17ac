"""Matching, metrics, entry/exit flags, frame decoding, progress; no rclpy in bag/evaluation."""

from __future__ import annotations

import ast
import io
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import roadside_perception
from roadside_perception.bag.messages import COMPRESSED_IMAGE, IMAGE, compressed_image, image
from roadside_perception.errors import BagError, EvaluationError
from roadside_perception.evaluation.frames import decode_image
from roadside_perception.evaluation.matching import Objects, count_id_switches, match_frame
from roadside_perception.evaluation.metrics import Frame, evaluate_frames, stats, summarize
from roadside_perception.evaluation.progress import Progress
from roadside_perception.evaluation.truth import distance_to_border_m, flag_entry_exit


def _objs(xy: list[tuple[float, float]], ids: list[int] | None = None,
          yaw: list[float] | None = None, evaluated: list[bool] | None = None) -> Objects:
    n = len(xy)
    return Objects.build(ids or list(range(n)), np.array(xy, dtype=float).reshape(n, 2),
                         yaw or [0.0] * n, [2.0] * n, [4.5] * n, [5.0] * n, evaluated)


def test_hungarian_is_optimal_not_greedy() -> None:
    # greedy (closest pair first) would take p0-g0 (0.9 m) and leave p1-g1 at 2.9 m > gate
    pred = _objs([(0.0, 0.0), (1.8, 0.0)])
    gt = _objs([(0.9, 0.0), (-1.0, 0.0)])
    m = match_frame(pred, gt, gate_m=2.0)
    assert sorted(m.pairs) == [(0, 1), (1, 0)]
    assert m.false_pos == [] and m.false_neg == []


def test_gate_and_dont_care() -> None:
    pred = _objs([(0.0, 0.0), (10.0, 0.0), (30.0, 0.0)])
    gt = _objs([(0.5, 0.0), (10.5, 0.0), (50.0, 0.0)], evaluated=[True, False, True])
    m = match_frame(pred, gt, gate_m=2.0)
    assert m.pairs == [(0, 0)] and m.ignored == [(1, 1)]
    assert m.false_pos == [2] and m.false_neg == [2]
    outside = Objects.build([9], [[30.0, 0.0]], [0.0], [2.0], [4.5], evaluated=[False])
    m2 = match_frame(outside, gt, gate_m=2.0)
    assert m2.false_pos == [] and m2.ignored_pred == [0]
    rows = evaluate_frames([Frame(0, 0, outside, gt)])
    assert [r.kind for r in rows].count("ignored") == 1 and summarize(rows, 1)["precision"] is None
    with pytest.raises(EvaluationError, match="gate_m=0.0"):
        match_frame(pred, gt, gate_m=0.0)


def test_yaw_error_is_wrapped() -> None:
    pred = _objs([(0.0, 0.0)], yaw=[math.radians(179.0)])
    gt = _objs([(0.0, 0.0)], yaw=[math.radians(-179.0)])
    rows = evaluate_frames([Frame(0, 0, pred, gt)])
    m = summarize(rows, 1)
    assert m["yaw_error_deg"]["mean"] == pytest.approx(2.0)
    assert m["yaw_error_deg"]["bias_deg"] == pytest.approx(-2.0)
    assert m["yaw_error_deg"]["flipped_fraction"] == 0.0


def test_id_switches_and_coverage() -> None:
    frames = []
    tracks = [7, 7, None, 7, 8, 8, 7]  # matched track id per frame (None: missed)
    for i, tid in enumerate(tracks):
        pred = _objs([(0.1, 0.0)], ids=[tid]) if tid is not None else Objects.empty()
        frames.append(Frame(i, i * 100, pred, _objs([(0.0, 0.0)], ids=[1])))
    m = summarize(evaluate_frames(frames), len(frames))
    assert m["id_switches"] == 2  # 7 -> 8 -> 7; the gap does not count
    assert m["per_vehicle"]["1"]["track_ids"] == [7, 8]
    assert m["coverage_per_vehicle"]["1"] == pytest.approx(6 / 7)
    assert m["recall"] == pytest.approx(6 / 7) and m["precision"] == 1.0
    assert count_id_switches([(1, 3), (2, 4), (1, 3), (2, 5)]) == {1: 0, 2: 1}


def test_stats_and_empty() -> None:
    s = stats([1.0, 2.0, 3.0, np.nan])
    assert s["n"] == 3 and s["mean"] == 2.0 and s["median"] == 2.0 and s["max"] == 3.0
    assert stats([])["mean"] is None
    m = summarize([], 0)
    assert m["precision"] is None and m["recall"] is None and m["id_switches"] == 0


def test_flag_entry_exit() -> None:
    stamps = np.arange(0, 50) * 100_000_000  # 10 Hz, 5 s
    inside = np.zeros(50, bool)
    inside[10:40] = True  # enters at 1.0 s, leaves after 3.9 s
    flags, entries = flag_entry_exit(stamps, inside, edge_time_s=0.5)
    assert entries == [1_000_000_000]
    assert np.flatnonzero(flags).tolist() == [10, 11, 12, 13, 14, 35, 36, 37, 38, 39]
    flags, entries = flag_entry_exit(stamps, np.ones(50, bool), 0.5)  # inside from the start
    assert entries == [] and not flags.any()


def test_distance_to_border() -> None:
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    d = distance_to_border_m(np.array([[5, 5], [1, 5], [5, 12]], float), square)
    np.testing.assert_allclose(d, [5.0, 1.0, 2.0])


def test_decode_images() -> None:
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 255, (6, 8, 3), dtype=np.uint8)
    np.testing.assert_array_equal(decode_image(image(1, "c", bgr), IMAGE), bgr)
    rgb = decode_image(image(1, "c", bgr[:, :, ::-1].copy(), "rgb8"), IMAGE)
    np.testing.assert_array_equal(rgb, bgr)
    ok, png = cv2.imencode(".png", bgr)
    np.testing.assert_array_equal(
        decode_image(compressed_image(1, "c", png.tobytes(), "png"), COMPRESSED_IMAGE), bgr)
    with pytest.raises(BagError, match="corrupt_compressed"):
        decode_image(compressed_image(1, "c", b"\xff\xd8 not a jpeg"), COMPRESSED_IMAGE)
    with pytest.raises(BagError, match="encoding '16UC1'"):
        decode_image(image(1, "c", bgr[:, :, 0], "16UC1"), IMAGE)


def test_progress_line() -> None:
    buf = io.StringIO()
    bar = Progress(buf, total=10, label="eval", every_s=0.0)
    bar.update(5)
    bar.done()
    lines = buf.getvalue().splitlines()  # not a terminal: one line per refresh, no \r
    assert "\r" not in buf.getvalue() and all(line.startswith("eval: ") for line in lines)
    assert "eval: 5/10 frames ( 50.0 %)" in lines[-1] and "frames/s, ETA" in lines[-1]
    quiet = Progress(None, total=3, label="eval")  # no stream: nothing is written anywhere
    quiet.update(3)
    assert quiet.count == 3 and bar.count == 5
    quiet.done()
    unknown = io.StringIO()
    bar = Progress(unknown, total=None, label="read", every_s=0.0, unit="messages")
    bar.update(7)
    bar.done()
    assert "read: 7 messages," in unknown.getvalue() and "messages/s" in unknown.getvalue()


def _imports(nodes: list[ast.AST]) -> list[str]:
    out = []
    for node in nodes:
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            out.append("." * node.level + (node.module or ""))
    return out


def _forbidden(name: str) -> bool:
    top = name.lstrip(".").split(".")[0]
    return top == "rclpy" or top.endswith("_msgs") or (name.startswith(".") and top == "ros")


def test_bag_and_evaluation_never_import_rclpy() -> None:
    root = Path(roadside_perception.__file__).parent
    files = [*root.glob("bag/*.py"), *root.glob("evaluation/*.py")]
    assert len(files) >= 10
    for f in files:
        bad = [n for n in _imports(list(ast.walk(ast.parse(f.read_text())))) if _forbidden(n)]
        assert bad == [], f"{f} imports {bad}"
    # the CLI imports rp.ros only lazily, inside run() for play/record
    cli = ast.parse((root / "cli/bag_tool.py").read_text())
    assert [n for n in _imports(cli.body) if _forbidden(n)] == []
    assert _forbidden("..ros.bag_play") and _forbidden("sensor_msgs.msg")
    assert not _forbidden("roadside_msgs_py")


def test_prefetch_order_errors_and_early_stop() -> None:
    from roadside_perception.evaluation.frames import prefetch

    assert list(prefetch(iter(range(20)), depth=2)) == list(range(20))

    def boom():  # type: ignore[no-untyped-def]
        yield 1
        raise BagError("bad frame 2")

    with pytest.raises(BagError, match="bad frame 2"):
        list(prefetch(boom()))
    it = prefetch(iter(range(1000)), depth=1)
    assert next(it) == 0
    it.close()  # joins the worker without deadlock


def test_ungated_errors_count_every_evaluated_truth() -> None:
    """Two of four vehicles matched at 0.1 / 0.3 m, two missed: the gated errors describe the
    two matches only, the ungated ones all four with each miss at the gate (yaw: 180°)."""
    pred = _objs([(0.1, 0.0), (10.3, 0.0)], yaw=[0.0, math.radians(4.0)])
    gt = _objs([(0.0, 0.0), (10.0, 0.0), (20.0, 0.0), (30.0, 0.0)])
    m = summarize(evaluate_frames([Frame(0, 0, pred, gt)], gate_m=2.0), 1, gate_m=2.0)
    assert m["gate_m"] == 2.0 and m["recall"] == 0.5
    assert m["position_error_m"]["median"] == pytest.approx(0.2)
    u = m["position_error_m_ungated"]
    assert u["n"] == 4 and u["median"] == pytest.approx((0.3 + 2.0) / 2) and u["max"] == 2.0
    assert m["yaw_error_deg_ungated"]["median"] == pytest.approx((4.0 + 180.0) / 2)
    assert m["inside"]["position_error_m_ungated"]["n"] == 4
    assert m["per_vehicle"]["2"]["position_error_m_ungated"]["median"] == 2.0
    none = summarize(evaluate_frames([Frame(0, 0, Objects.empty(), gt)], gate_m=1.5), 1, 1.5)
    assert none["position_error_m"]["n"] == 0 and none["position_error_m_ungated"]["p95"] == 1.5
