"""train --head 2d end to end: a tiny synthetic run -> make_dataset (labels2d/ from the
ground-truth pipeline) -> Box2DDataset (labels moved with the letterbox) -> fine-tune the
bundled COCO weights with Detect2DLoss -> a checkpoint the two-stage BoxDetector loads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from roadside_perception.errors import DatasetError, WeightsError
from roadside_perception.model.data import Box2DDataset, collate, load_manifest
from roadside_perception.model.train import TrainConfig, train

REPO = Path(__file__).resolve().parents[1]
COCO = REPO / "models" / "coco_yolov5n.pt"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from roadside_perception.cli.synth import run as synth
    from roadside_perception.ground_truth.dataset import build_dataset

    base = tmp_path_factory.mktemp("t2d")
    assert synth(out=base / "runs", scenarios=[4], runs=[1], duration_s=0.6, start_s=6.0,
                 width=320, height=240) == 0
    build_dataset([base / "runs" / "s4_r1"], base / "ds")
    return base / "ds"


def test_box_dataset_moves_labels_with_the_letterbox(dataset: Path) -> None:
    m = load_manifest(dataset)
    ds = Box2DDataset(m, ["train", "val"], 160)
    n = 0
    for i in range(len(ds)):
        img, rows, _ = ds[i]
        src = np.loadtxt(dataset / ds.items[i].label2d, ndmin=2).reshape(-1, 5)
        assert img.shape == (3, 160, 160) and len(rows) == len(src)
        # 320 x 240 -> scale 0.5, pad_y (160 - 120) / 2 = 20 px
        if len(src):
            np.testing.assert_allclose(rows[:, 1].numpy(), src[:, 1] * 320 * 0.5 / 160,
                                       atol=1e-5)
            np.testing.assert_allclose(rows[:, 2].numpy(), (src[:, 2] * 240 * 0.5 + 20) / 160,
                                       atol=1e-5)
            np.testing.assert_allclose(rows[:, 3:].numpy(), src[:, 3:] * [320, 240] * 0.5 / 160,
                                       atol=1e-5)
        n += len(src)
    assert n > 0, "the scene has labelled vehicles"
    _, targets, _ = collate([ds[0], ds[1]])
    assert targets.shape[1] == 6


def test_fine_tune_coco_head_2d(dataset: Path, tmp_path: Path) -> None:
    from roadside_perception.box_detector import BoxDetector
    from roadside_perception.model.data import AugmentConfig
    from roadside_perception.model.weights import load_checkpoint

    cfg = TrainConfig(data=dataset, out=tmp_path / "ft", head="2d", weights=str(COCO),
                      epochs=3, batch=4, nominal_batch=4, imgsz=128, lr0=0.005,
                      warmup_epochs=0, augment=AugmentConfig.off(), workers=0, device="cpu",
                      freeze=10, log_every=1000)
    result = train(cfg)
    box = [r["train_box"] for r in result.history]
    assert all(np.isfinite(box)) and box[-1] < box[0], box  # it learns on its own frames
    ckpt = load_checkpoint(result.best_path)
    assert ckpt.head is not None and ckpt.head.kind == "detect2d" and ckpt.head.nc == 80
    assert ckpt.imgsz == 128 and ckpt.train_config["head"] == "2d"
    det = BoxDetector(result.best_path, backend="torch")
    assert det.imgsz == 128
    (boxes,) = det.detect([np.zeros((240, 320, 3), np.uint8)])
    assert isinstance(boxes, list)
    summary = json.loads((tmp_path / "ft" / "summary.json").read_text()) \
        if (tmp_path / "ft" / "summary.json").exists() else None
    assert summary is None or summary["epochs"] == 3


def test_head_2d_refuses_ground_plane_weights_and_old_datasets(dataset: Path,
                                                               tmp_path: Path) -> None:
    from test_train_data import write_fake_dataset

    default = REPO / "models" / "default.pt"
    cfg = dict(out=tmp_path / "x", head="2d", epochs=1, batch=2, nominal_batch=2, imgsz=64,
               workers=0, device="cpu")
    if default.is_file():
        with pytest.raises(WeightsError, match="--head 2d fine-tunes a 2-D"):
            train(TrainConfig(data=dataset, weights=str(default), **cfg))  # type: ignore[arg-type]
    old = write_fake_dataset(tmp_path / "old", n_train=2, n_val=1)
    with pytest.raises(DatasetError, match="no 2-D labels"):
        train(TrainConfig(data=old, weights="scratch", arch="n", **cfg))  # type: ignore[arg-type]
    assert torch.get_num_threads() >= 1
