"""Dataset builder and the make_dataset CLI on tiny fake runs (bag + CSV + calibration)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from roadside_perception.cli.make_dataset import run as make_dataset
from roadside_perception.errors import DatasetError, GroundTruthError
from roadside_perception.ground_truth.dataset import (
    DatasetConfig,
    SplitProtocol,
    build_dataset,
)
from roadside_perception.ground_truth.labels import read_label_file
from roadside_perception.ground_truth.runs import iter_image_frames
from test_ground_truth_fakes import two_vehicles, write_run

T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("runs")
    veh = two_vehicles(np.random.default_rng(0))
    return {
        "s1_r1": write_run(base / "s1_r1", 1, 1, veh, n_frames=10),
        # frames at UAV time 7.5 .. 8.6 s; the tracks end at 8.0 s
        "s3_r2": write_run(base / "s3_r2", 3, 2, veh, n_frames=12, uav_t0_ns=T0 - 7_500_000_000),
        "s2_r5": write_run(base / "s2_r5", 2, 5, veh, n_frames=4),
    }


def test_layout_labels_and_images(runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "DATASET"
    rep = build_dataset(list(runs.values()), out)
    m = json.loads((out / "manifest.json").read_text())
    assert (m["format"], m["version"], m["yaw_encoding"], m["size_norm_m"]) == \
        ("roadside-gp-dataset", 1, "paper", 20.0)
    assert m["grid"] == m["calibration"]["grid"] == {"x_min_m": -32.0, "x_max_m": 32.0,
                                                     "y_min_m": -32.0, "y_max_m": 32.0}
    assert m["splits"] == {"train": 8, "val": 2, "test_in": 4, "test_out": 12} == rep.splits
    assert len(m["images"]) == 26 == rep.n_images
    first = m["images"][0]
    assert first["file"] == "images/s1_r1_000000.jpg"
    assert first["label"] == "labels/s1_r1_000000.txt"
    assert (first["scenario"], first["run"], first["frame"]) == (1, 1, 0)
    frames = {f.frame: f for f in iter_image_frames(runs["s1_r1"] / "bag")}
    assert first["stamp_ns"] == frames[0].stamp_ns == T0
    for e in m["images"]:
        ids, lab = read_label_file(out / e["label"])
        assert len(ids) == e["n_labels"] and np.all((lab >= 0) & (lab <= 1))
        if e["scenario"] == 1:  # JPEG bytes copied, not re-encoded
            assert (out / e["file"]).read_bytes() == frames[e["frame"]].data
    # both vehicles are in view in s1_r1 -> 2 labels per frame
    s1 = [e for e in m["images"] if e["scenario"] == 1]
    assert all(e["n_labels"] == 2 for e in s1)
    # s3_r2: frames at UAV t = 7.5 + 0.1 i; vehicles end at 8.0 s -> 6 frames in time
    runs_by = {r["name"]: r for r in m["runs"]}
    assert runs_by["s3_r2"]["drops"]["outside_uav_time"] == 2 * 6
    assert m["drops"]["outside_uav_time"] == 12
    assert sum(m["drops"].values()) + m["n_labels"] == 2 * 26  # nothing vanishes
    assert set(m["drops"]) >= {"outside_fov", "occluded", "outside_grid", "outside_uav_time"}


def test_stride_rerun_and_rebuild(runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "D"
    cfg = DatasetConfig(stride=3)
    rep = build_dataset([runs["s1_r1"]], out, cfg)
    assert [r.skipped for r in rep.runs] == [False]
    names = sorted(p.name for p in (out / "images").iterdir())
    assert names == [f"s1_r1_{i:06d}.jpg" for i in (0, 3, 6, 9)]
    mtime = (out / "images" / names[0]).stat().st_mtime_ns
    rep = build_dataset([runs["s1_r1"]], out, cfg)
    assert [r.skipped for r in rep.runs] == [True] and rep.n_images == 4
    assert (out / "images" / names[0]).stat().st_mtime_ns == mtime
    rep = build_dataset([runs["s1_r1"]], out, DatasetConfig(stride=5))  # options changed
    assert [r.skipped for r in rep.runs] == [False]
    assert sorted(p.name for p in (out / "images").iterdir()) == \
        ["s1_r1_000000.jpg", "s1_r1_000005.jpg"]
    (out / "labels" / "s1_r1_000005.txt").unlink()  # damaged output -> rebuilt
    rep = build_dataset([runs["s1_r1"]], out, DatasetConfig(stride=5))
    assert [r.skipped for r in rep.runs] == [False] and (out / "labels/s1_r1_000005.txt").exists()


def test_split_protocol() -> None:
    p = SplitProtocol()
    s = p.assign(1, 2, 100, seed=0)
    assert s.count("val") == 20 and s.count("train") == 80
    assert s == p.assign(1, 2, 100, seed=0) and s != p.assign(1, 2, 100, seed=1)
    assert p.assign(4, 5, 3, 0) == ["test_in"] * 3 and p.assign(3, 1, 2, 0) == ["test_out"] * 2
    with pytest.raises(DatasetError, match=r"run s5_r1 \(scenario 5, run 1\) is not covered"):
        p.assign(5, 1, 10, 0)
    custom = SplitProtocol(trainval_scenarios=(5,), trainval_runs=(1,), val_fraction=0.5)
    assert custom.assign(5, 1, 4, 0).count("val") == 2


def test_offset_override_and_no_overlap(runs: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(GroundTruthError, match=r"roadside frames span UAV time \[-100.000, "
                                               r".*uav_t0_stamp_ns=.*\(override\)"):
        build_dataset([runs["s1_r1"]], tmp_path / "X",
                      DatasetConfig(offset_ns=T0 + 100_000_000_000))


def test_cli(runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "C"
    assert make_dataset(runs=[runs["s2_r5"]], out=out, stride=2, figures=True) == 0
    line = capsys.readouterr().out
    assert "2 images, 4 labels" in line and '"test_in": 2' in line
    figs = sorted(p.name for p in (out / "figures" / "s2_r5").iterdir())
    assert "top_view.png" in figs and "kinematics_vehicle1.png" in figs
    assert any(f.startswith("overlay_") for f in figs)
    assert make_dataset(runs=[tmp_path / "nope"], out=out) == 1
    assert "run directory" in capsys.readouterr().err


def test_broken_inputs_name_file_and_key(runs: dict[str, Path], tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    bad = write_run(tmp_path / "s1_r2", 1, 2, two_vehicles(), n_frames=2)
    cal = bad / "calibration.yaml"
    cal.write_text(cal.read_text().replace("grid:", "gird:"))
    assert make_dataset(runs=[bad], out=tmp_path / "B") == 1
    err = capsys.readouterr().err
    assert "calibration.yaml" in err and "gird" in err
    cal.unlink()
    with pytest.raises(DatasetError, match=r"missing calibration.yaml"):
        build_dataset([bad], tmp_path / "B")
    (bad / "run.json").write_text('{"scenario": 1, "run": "two"}')
    with pytest.raises(DatasetError, match=r"run.json: key 'run': 'two'; expected an integer"):
        build_dataset([bad], tmp_path / "B")


def test_labels2d_are_the_projected_boxes_of_the_labelled_vehicles(runs: dict[str, Path],
                                                                   tmp_path: Path) -> None:
    """labels2d/: one YOLO row per ground-plane label, the projected 3-D box of that vehicle."""
    from roadside_perception.calibration import load_calibration
    from roadside_perception.geometry import GridBounds, box_corners_3d
    from roadside_perception.ground_truth.labels import decode_labels

    out = tmp_path / "DATASET"
    build_dataset([runs["s1_r1"]], out)
    m = json.loads((out / "manifest.json").read_text())
    cal = load_calibration(runs["s1_r1"] / "calibration.yaml")
    h = cal.camera.height
    n_rows = 0
    for e in m["images"]:
        assert e["label2d"] == e["label"].replace("labels/", "labels2d/")
        rows = np.loadtxt(out / e["label2d"], ndmin=2).reshape(-1, 5)
        _, lab = read_label_file(out / e["label"])
        assert len(rows) == e["n_labels"]
        assert set(rows[:, 0].astype(int)) <= {2, 7}
        assert np.all((rows[:, 1:] >= 0) & (rows[:, 1:] <= 1))
        # each ground label's 3-D box projects into its 2-D row (bottom edge = lowest corner)
        gp = decode_labels(lab, GridBounds(**m["grid"]), m["size_norm_m"])
        for g, r in zip(gp, rows, strict=True):
            x, y, wid, ln, yaw = (float(v) for v in g[:5])
            uv = cal.project_points(box_corners_3d(x, y, yaw, wid, ln, 1.6 if ln < 7 else 3.2))
            v_bottom = min(float(uv[:, 1].max()), h - 1.0)
            assert (r[2] + r[4] / 2) * h == pytest.approx(v_bottom, abs=0.5)
        n_rows += len(rows)
    assert n_rows > 0
