"""The bundled opt-in class head ``models/road_users.pt`` (issue 17, R5 of benchmarks/road_users):
it loads through the safe loader as a road-user class head on the bundled model's grid, and on
``bags/sample`` its detector clears the vehicle-only model's detection floors."""

from __future__ import annotations

from pathlib import Path

import torch
from roadside_perception.evaluation.offline import EvalConfig, run_eval
from roadside_perception.model.weights import load_checkpoint

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "models" / "road_users.pt"


def test_road_users_model_is_a_class_head_on_the_bundled_grid() -> None:
    ckpt, default = load_checkpoint(MODEL), load_checkpoint(REPO / "models" / "default.pt")
    assert ckpt.head.num_classes == 6
    assert ckpt.grid == default.grid and ckpt.imgsz == default.imgsz
    assert ckpt.size_norm_m == default.size_norm_m


def test_road_users_model_finds_the_sample_vehicles(tmp_path: Path) -> None:
    n = torch.get_num_threads()
    try:
        metrics = run_eval(REPO / "bags" / "sample", tmp_path, model=MODEL,
                           cfg=EvalConfig(figures=False, num_threads=1))
    finally:
        torch.set_num_threads(n)
    # the vehicle-only model's accuracy-gate floors for detector recall / precision on this clip
    assert metrics["detector"]["recall"] >= 0.86
    assert metrics["detector"]["precision"] >= 0.84
