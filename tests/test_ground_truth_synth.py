"""End to end on a tiny rp.synth run: filters vs the renderer's visibility, labels vs truth."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from roadside_perception.evaluation.truth import truth_visible
from roadside_perception.geometry import angle_diff
from roadside_perception.ground_truth.dataset import DatasetConfig, build_dataset
from roadside_perception.ground_truth.labels import decode_labels, read_label_file
from roadside_perception.ground_truth.runs import RunInputs, RunLabeller
from roadside_perception.synth import recorder

pytestmark = pytest.mark.slow  # the module's synthetic run takes ~12 s to render


@pytest.fixture(scope="module")
def synth_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Scenario 3 run 1 (out-of-context turns), 11 s at 5 Hz: includes two occlusion events."""
    d = tmp_path_factory.mktemp("synth") / "s3_r1"
    recorder.record_run(recorder.RunConfig(scenario=3, run=1, duration_s=11.0, fps=5.0), d)
    return d


def _truth(run_dir: Path) -> dict[int, list[dict[str, str]]]:
    out: dict[int, list[dict[str, str]]] = {}
    with (run_dir / "truth.csv").open(newline="") as fh:
        for r in csv.DictReader(fh):
            out.setdefault(int(r["frame"]), []).append(r)
    return out


def test_filters_agree_with_renderer_visibility(synth_run: Path) -> None:
    lab = RunLabeller(RunInputs.load(synth_run))
    n = agree = occluded_truth = occluded_both = 0
    speed_err, yaw_err = [], []
    for frame, rows in sorted(_truth(synth_run).items()):
        fl = lab.label(frame, int(rows[0]["stamp_ns"]))
        ids = list(fl.states.vehicle_id)
        for r in rows:
            vid = int(r["vehicle_id"])
            if vid not in ids:  # outside the UAV's area: no label candidate
                continue
            i = ids.index(vid)
            in_fov = r["in_fov"] == "1"
            (visible,) = truth_visible([r])  # the renderer knows nothing of the grid
            reason = fl.visibility.reason[i]
            ours = reason in ("", "outside_grid")  # the renderer knows nothing of the grid
            n += 1
            agree += int(ours == visible)
            if in_fov and not visible:
                occluded_truth += 1
                occluded_both += int(reason == "occluded")
            speed_err.append(fl.states.speed_mps[i] - float(r["speed_mps"]))
            yaw_err.append(angle_diff(fl.states.yaw_rad[i], float(r["yaw_rad"])))
    assert n > 100 and occluded_truth >= 3
    assert agree / n >= 0.98, (agree, n)
    assert occluded_both >= 0.8 * occluded_truth
    assert np.sqrt(np.mean(np.square(speed_err))) < 0.15
    assert np.rad2deg(np.sqrt(np.mean(np.square(yaw_err)))) < 0.5


def test_dataset_labels_match_truth(synth_run: Path, tmp_path: Path) -> None:
    rep = build_dataset([synth_run], tmp_path / "D", DatasetConfig())
    m = json.loads((tmp_path / "D" / "manifest.json").read_text())
    assert rep.splits["test_out"] == len(m["images"]) == 55
    assert m["drops"]["occluded"] >= 3 and m["drops"]["outside_uav_time"] > 0
    grid = RunLabeller(RunInputs.load(synth_run)).cal.grid
    truth = _truth(synth_run)
    n = 0
    for e in m["images"]:
        ids, lab = read_label_file(tmp_path / "D" / e["label"])
        rows = {int(r["vehicle_id"]): r for r in truth[e["frame"]]}
        for vid, (x, y, w, ln, yaw) in zip(ids, decode_labels(lab, grid), strict=True):
            r = rows[int(vid)]
            assert np.hypot(x - float(r["x_m"]), y - float(r["y_m"])) < 0.15
            assert abs(w - float(r["width_m"])) < 1e-3 and abs(ln - float(r["length_m"])) < 1e-3
            assert abs(angle_diff(yaw, float(r["yaw_rad"]))) < np.radians(1.0)
            n += 1
    assert n == m["n_labels"] > 50
