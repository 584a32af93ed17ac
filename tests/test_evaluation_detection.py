"""rp.evaluation.detection and the evaluate_model CLI: detector-level metrics on dataset splits.

A tiny dataset is written here: uniform gray images whose gray level keys the image, so that a
fake detector can look up the image's true vehicles (metres, kept before label encoding) and
return them exactly, shifted, rotated or with extra false positives.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch
from roadside_perception.cli import evaluate_model
from roadside_perception.detector import Detection
from roadside_perception.errors import DatasetError, EvaluationError
from roadside_perception.evaluation.detection import (
    DetectionEvalReport,
    aggregate,
    check_floors,
    evaluate_detections,
    evaluate_image,
    format_markdown,
)
from roadside_perception.geometry import GridBounds, wrap_angle
from roadside_perception.ground_truth.labels import encode_labels, format_labels

torch.set_num_threads(1)
GRID = GridBounds(-24.0, 40.0, -20.0, 44.0)
# (split, scenario, run, images); frame 2 of each run has no vehicle (3 empty test images)
RUNS = [("test_in", 1, 5, 3), ("test_in", 2, 5, 3), ("test_out", 3, 1, 3), ("test_out", 3, 2, 2),
        ("train", 1, 1, 1)]
LEVEL0, STEP = 10, 16


def level_key(img: np.ndarray) -> int:
    return int(round((float(img.mean()) - LEVEL0) / STEP))


def write_dataset(root: Path, rng: np.random.Generator) -> dict[int, np.ndarray]:
    """The dataset; returns key -> (N, 5) true ``[x_m, y_m, width_m, length_m, yaw_rad]``."""
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    truth: dict[int, np.ndarray] = {}
    entries = []
    for split, s, r, n in RUNS:
        for f in range(n):
            key = len(entries)
            n_veh = 0 if f == 2 else int(rng.integers(1, 4))
            # vehicles on a row 8 m apart (never within 2 m of each other)
            xy = np.column_stack([-15.0 + 8.0 * np.arange(n_veh) + rng.uniform(0, 1, n_veh),
                                  rng.uniform(-10.0, 30.0, n_veh)])
            yaw = np.where(np.arange(n_veh) == 0, math.pi - 0.01, rng.uniform(-3, 3, n_veh))
            state = np.column_stack([xy, rng.uniform(1.6, 2.2, n_veh),
                                     rng.uniform(4.0, 6.0, n_veh), yaw]).reshape(-1, 5)
            truth[key] = state
            name = f"s{s}_r{r}_{f:06d}"
            img = np.full((24, 32, 3), LEVEL0 + STEP * key, np.uint8)
            cv2.imwrite(str(root / "images" / f"{name}.jpg"), img)
            lab = encode_labels(*state[:, [0, 1, 2, 3, 4]].T, grid=GRID, size_norm_m=20.0)
            (root / "labels" / f"{name}.txt").write_text(format_labels(np.arange(n_veh), lab))
            entries.append({"file": f"images/{name}.jpg", "label": f"labels/{name}.txt",
                            "scenario": s, "run": r, "frame": f, "stamp_ns": f * 10**8,
                            "n_labels": n_veh, "split": split})
    manifest = {"format": "roadside-gp-dataset", "version": 1, "calibration": {},
                "grid": GRID.to_dict(), "size_norm_m": 20.0, "yaw_encoding": "paper",
                "images": entries, "splits": {}, "drops": {}}
    (root / "manifest.json").write_text(json.dumps(manifest))
    return truth


class FakeDetector:
    """Returns each image's true vehicles moved by (dx_m, dy_m), rotated by dyaw_rad, plus
    ``extra`` detections far from any vehicle on every image."""

    def __init__(self, truth: dict[int, np.ndarray], dx_m: float = 0.0, dy_m: float = 0.0,
                 dyaw_rad: float = 0.0, extra: int = 0, drop_last: bool = False) -> None:
        self.truth, self.dx, self.dy, self.dyaw = truth, dx_m, dy_m, dyaw_rad
        self.extra, self.drop_last = extra, drop_last
        self.seen: list[int] = []

    def detect(self, images: list[np.ndarray], color: str = "bgr") -> list[list[Detection]]:
        out = []
        for img in images:
            key = level_key(img)
            self.seen.append(key)
            dets = [Detection(x + self.dx, y + self.dy, w, ln, float(wrap_angle(a + self.dyaw)),
                              0.9) for x, y, w, ln, a in self.truth[key]]
            dets += [Detection(38.0, 42.0 - 3.0 * i, 1.8, 4.5, 0.0, 0.5)
                     for i in range(self.extra)]
            out.append(dets)
        return out[:-1] if self.drop_last else out


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[int, np.ndarray]]:
    root = tmp_path_factory.mktemp("det_eval") / "ds"
    return root, write_dataset(root, np.random.default_rng(0))


def n_labels(truth: dict[int, np.ndarray], keys: range) -> int:
    return sum(len(truth[k]) for k in keys)


TEST_IN, TEST_OUT = range(0, 6), range(6, 11)


def test_exact_detections_give_recall_one_and_zero_errors(dataset: Any) -> None:
    root, truth = dataset
    fake = FakeDetector(truth)
    rep = evaluate_detections(fake, root, ("test_in", "test_out"), batch_size=4)
    assert sorted(fake.seen) == list(range(11))  # train image not evaluated
    m = rep.overall
    assert m.n_images == 11 and m.n_empty_images == 3
    assert m.n_labels == n_labels(truth, range(11)) == m.tp and m.fp == m.fn == 0
    assert m.recall == m.precision == 1.0 and m.recall_at_m == {"1": 1.0, "2": 1.0}
    assert m.position_error_m["max"] < 1e-4 and m.yaw_error_deg["max"] < 1e-3
    assert m.width_error_m["max"] < 1e-4 and m.length_error_m["max"] < 1e-4
    assert m.yaw_error_deg["flipped_fraction"] == 0.0
    assert list(rep.per_split) == ["test_in", "test_out"]
    assert rep.per_split["test_in"].n_labels == n_labels(truth, TEST_IN)
    assert rep.per_split["test_out"].n_images == 5
    assert list(rep.per_scenario) == ["s1", "s2", "s3"]
    assert list(rep.per_run) == ["s1_r5", "s2_r5", "s3_r1", "s3_r2"]
    assert rep.per_run["s3_r2"].n_images == 2 and rep.per_scenario["s3"].n_images == 5
    assert all(c["passed"] for c in check_floors(m))


def test_known_shift_and_yaw_offset_are_measured_exactly(dataset: Any) -> None:
    root, truth = dataset
    dyaw = math.radians(10.0)  # wraps across ±pi for the first vehicle of each image
    rep = evaluate_detections(FakeDetector(truth, dx_m=0.3, dy_m=-0.4, dyaw_rad=dyaw), root,
                              ("test_in",))
    m = rep.overall
    assert m.recall == 1.0 and m.n_labels == n_labels(truth, TEST_IN)
    for key in ("mean", "median", "p95", "max"):
        assert m.position_error_m[key] == pytest.approx(0.5, abs=1e-4)
        assert m.yaw_error_deg[key] == pytest.approx(10.0, abs=1e-3)
    assert m.yaw_error_deg["bias_deg"] == pytest.approx(10.0, abs=1e-3)
    checks = {c["metric"]: c["passed"] for c in check_floors(m)}
    assert checks == {"recall": True, "position_error_m.median": True,
                      "yaw_error_deg.median": False}


def test_beyond_gate_is_missed_but_found_at_2m(dataset: Any) -> None:
    root, truth = dataset
    rep = evaluate_detections(FakeDetector(truth, dx_m=1.5), root, ("test_in", "test_out"))
    m = rep.overall
    assert m.tp == 0 and m.fn == m.n_labels and m.fp == m.n_detections == m.n_labels
    assert m.recall == 0.0 and m.recall_at_m["2"] == 1.0 and m.precision == 0.0
    assert m.position_error_m["n"] == 0 and m.position_error_m["median"] is None
    assert [c["passed"] for c in check_floors(m)] == [False, False, False]
    wide = evaluate_detections(FakeDetector(truth, dx_m=1.5), root, ("test_in",), gate_m=2.0)
    assert wide.overall.recall == 1.0 and list(wide.overall.recall_at_m) == ["2"]
    assert wide.overall.position_error_m["median"] == pytest.approx(1.5, abs=1e-4)


def test_heading_flips_are_counted(dataset: Any) -> None:
    root, truth = dataset
    m = evaluate_detections(FakeDetector(truth, dyaw_rad=math.pi), root, ("test_out",)).overall
    assert m.yaw_error_deg["flipped_fraction"] == 1.0
    assert m.yaw_error_deg["median"] == pytest.approx(180.0, abs=1e-3)


def test_empty_label_images_count_false_positives(dataset: Any) -> None:
    root, truth = dataset
    m = evaluate_detections(FakeDetector(truth, extra=2), root, ("test_in", "test_out")).overall
    assert m.recall == 1.0 and m.fp == 2 * 11 and m.fp_on_empty_images == 2 * 3
    assert m.precision == pytest.approx(m.tp / (m.tp + 22))
    empty = evaluate_image([Detection(0.0, 0.0, 1.8, 4.5, 0.0, 0.9)], np.zeros((0, 5)), (1.0,))
    assert (empty.tp, empty.fp, empty.fn, empty.position_error_m.shape) == (0, 1, 0, (0,))


def test_hungarian_beats_greedy_nearest() -> None:
    gt = np.array([[0.0, 0.0, 1.8, 4.5, 0.0], [1.2, 0.0, 1.8, 4.5, 0.0]])
    dets = [Detection(0.55, 0.0, 1.8, 4.5, 0.0, 0.9), Detection(-0.7, 0.0, 1.8, 4.5, 0.0, 0.8)]
    r = evaluate_image(dets, gt, (1.0,))
    assert r.tp == 2 and sorted(np.round(r.position_error_m, 6)) == [0.65, 0.7]


def test_max_images_spreads_over_the_split_and_progress(dataset: Any) -> None:
    root, truth = dataset
    fake, stream = FakeDetector(truth), io.StringIO()
    rep = evaluate_detections(fake, root, ("test_out",), max_images=3, progress=stream)
    assert fake.seen == [6, 8, 10] and rep.overall.n_images == 3
    assert "evaluate_model: 3/3 images" in stream.getvalue() and "images/s" in stream.getvalue()


def test_report_dict_and_markdown(dataset: Any) -> None:
    root, truth = dataset
    rep = evaluate_detections(FakeDetector(truth, dx_m=0.5), root, ("test_in", "test_out"))
    assert isinstance(rep, DetectionEvalReport)
    doc = json.loads(json.dumps(rep.to_dict(), allow_nan=False))
    assert set(doc["per_run"]) == {"s1_r5", "s2_r5", "s3_r1", "s3_r2"}
    assert doc["floors"]["overall"][1]["value"] == pytest.approx(0.5, abs=1e-4)
    md = format_markdown(rep)
    assert "| **overall** | 11 |" in md and "| s3_r2 | 2 |" in md and "recall@2m" in md
    for line in md.splitlines():  # every table row has as many cells as its header
        if line.startswith("| group | metric"):
            width = line.count("|")
        elif line.startswith("| group | images"):
            width = line.count("|")
        elif line.startswith("|"):
            assert line.count("|") == width, line


@pytest.mark.parametrize(("kwargs", "err", "match"), [
    ({"splits": ("nope",)}, DatasetError, r"split 'nope' has no images; splits present"),
    ({"splits": "test_in"}, EvaluationError, "non-empty sequence"),
    ({"gate_m": 0.0}, EvaluationError, r"gates \(0.0, 2.0\)"),
    ({"batch_size": 0}, EvaluationError, "batch_size 0"),
    ({"max_images": 0}, EvaluationError, "max_images 0"),
])
def test_argument_errors(dataset: Any, kwargs: dict[str, Any], err: type, match: str) -> None:
    root, truth = dataset
    with pytest.raises(err, match=match):
        evaluate_detections(FakeDetector(truth), root, **kwargs)


def test_detector_and_dataset_errors(dataset: Any, tmp_path: Path) -> None:
    root, truth = dataset
    with pytest.raises(EvaluationError, match="returned 7 results for 8 images"):
        evaluate_detections(FakeDetector(truth, drop_last=True), root, ("test_in", "test_out"))
    with pytest.raises(DatasetError, match="no manifest.json"):
        evaluate_detections(FakeDetector(truth), tmp_path)
    broken = tmp_path / "broken"
    write_dataset(broken, np.random.default_rng(1))
    (broken / "images" / "s2_r5_000001.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(DatasetError, match=r"s2_r5_000001.jpg: image missing or not decodable"):
        evaluate_detections(FakeDetector(truth), broken)


# --------------------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from roadside_perception.model.weights import save_checkpoint
    from roadside_perception.model.yolo import build_model

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    return save_checkpoint(path, build_model("n").eval(), imgsz=64, grid=GRID)


def _main(argv: list[str]) -> int:
    with pytest.raises(SystemExit) as exc:
        evaluate_model.main(argv)
    return int(exc.value.code)


def test_cli_end_to_end(dataset: Any, tiny_ckpt: Path, tmp_path: Path,
                        capsys: pytest.CaptureFixture[str]) -> None:
    root, _ = dataset
    out = tmp_path / "eval"
    code = _main(["--data", str(root), "--model", str(tiny_ckpt), "--max-images", "2",
                  "--threads", "1", "--out", str(out)])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    doc = json.loads((out / "detection_metrics.json").read_text())
    assert doc["splits"] == ["test_in", "test_out"] and doc["overall"]["n_images"] == 4
    assert doc["model"]["imgsz"] == 64 and doc["gate_m"] == 1.0
    assert (out / "detection_metrics.md").read_text().startswith("# Detector evaluation")
    assert len((out / "detection_images.csv").read_text().splitlines()) == 5
    assert "overall: 4 images" in cap.out and "floors:" in cap.out
    assert "evaluate_model: 4/4 images" in cap.err


@pytest.mark.parametrize(("argv", "match"), [
    (["--model", "{tmp}/none.pt"], "checkpoint file not found"),
    (["--data", "{tmp}"], "no manifest.json"),
    (["--splits", "val"], "split 'val' has no images"),
])
def test_cli_errors_are_one_line_exit_1(dataset: Any, tiny_ckpt: Path, tmp_path: Path,
                                        argv: list[str], match: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    root, _ = dataset
    base = ["--data", str(root), "--model", str(tiny_ckpt), "--out", str(tmp_path / "o")]
    code = _main(base + [a.format(tmp=tmp_path) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert len(err) == 1 and err[0].startswith("evaluate_model: error:") and match in err[0]


def test_cli_help_has_examples() -> None:
    text = evaluate_model.build_parser().format_help()
    assert "examples:" in text and "ros2 run roadside_perception evaluate_model" in text
    for flag in ("--gate-m", "--backend", "--max-images", "--splits", "--conf"):
        assert flag in text


def test_ungated_errors_count_misses_at_the_gate(dataset: Any) -> None:
    """A detector that finds half of the vehicles precisely keeps a small gated median but its
    ungated median (misses at the gate) is halfway to the gate."""
    gt = np.array([[0.0, 0.0, 1.8, 4.5, 0.0], [10.0, 0.0, 1.8, 4.5, 0.0],
                   [20.0, 0.0, 1.8, 4.5, 0.0], [30.0, 0.0, 1.8, 4.5, 0.0]])
    dets = [Detection(0.2, 0.0, 1.8, 4.5, 0.0, 0.9), Detection(10.2, 0.0, 1.8, 4.5, 0.1, 0.9)]
    m = aggregate([evaluate_image(dets, gt, (1.0,))], (1.0,))
    assert m.recall == 0.5 and m.position_error_m["median"] == pytest.approx(0.2)
    assert m.position_error_m_ungated["n"] == 4
    assert m.position_error_m_ungated["median"] == pytest.approx(0.6)  # of 0.2, 0.2, 1, 1
    assert m.position_error_m_ungated["max"] == pytest.approx(1.0)
    assert m.yaw_error_deg_ungated["median"] == pytest.approx((math.degrees(0.1) + 180) / 2)
    root, truth = dataset
    none = evaluate_detections(FakeDetector(truth, dx_m=1.5), root, ("test_in",)).overall
    assert none.position_error_m["median"] is None
    assert none.position_error_m_ungated["median"] == pytest.approx(1.0)  # the 1 m gate
    assert none.yaw_error_deg_ungated["median"] == pytest.approx(180.0)
    md = format_markdown(evaluate_detections(FakeDetector(truth), root, ("test_in",)))
    assert "pos med m, misses at gate" in md


def test_reading_a_dataset_needs_no_torch() -> None:
    """The manifest's one home (rp.ground_truth.manifest) is plain Python: detector evaluation
    reads a dataset without importing the training stack."""
    import subprocess
    import sys

    code = ("import sys, roadside_perception.evaluation.detection as d, "
            "roadside_perception.ground_truth.manifest as m, roadside_perception.model.data as t\n"
            "assert d.load_manifest is m.load_manifest is t.load_manifest\n")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0
    code = ("import sys, roadside_perception.evaluation.detection\n"
            "assert 'torch' not in sys.modules, 'torch imported'\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
