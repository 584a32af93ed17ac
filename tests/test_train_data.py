"""rp.model.data: manifest loading, labels, photometric-only augmentation, batching, sampling.

Also home of :func:`write_fake_dataset`, the tiny dataset writer the other test_train_* files use
(so the training tests do not depend on the ground-truth session's builder).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from roadside_perception.errors import ConfigError, DatasetError
from roadside_perception.model.data import (
    AugmentConfig,
    EpochSampler,
    GroundPlaneDataset,
    augment_image,
    collate,
    epoch_permutation,
    load_manifest,
    read_labels,
)
from roadside_perception.model.preprocess import preprocess_image

GRID = {"x_min_m": -32.0, "x_max_m": 32.0, "y_min_m": -32.0, "y_max_m": 32.0}


def write_fake_dataset(
    root: Path, n_train: int = 8, n_val: int = 4, width: int = 128, height: int = 96,
    seed: int = 0, max_vehicles: int = 2,
) -> Path:
    """A learnable toy dataset in the DESIGN.md layout: each vehicle is a filled rectangle whose
    image position is a linear function of (x_hat, y_hat), whose size follows (w_hat, l_hat)
    and whose colour (hue) encodes psi_hat, on a dark background."""
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "labels").mkdir(exist_ok=True)
    entries = []
    for i in range(n_train + n_val):
        img = np.full((height, width, 3), 30, np.uint8)
        lines = []
        for vid in range(int(rng.integers(1, max_vehicles + 1))):
            x, y = rng.uniform(0.15, 0.85, 2)
            w_hat, l_hat = rng.uniform(0.08, 0.12), rng.uniform(0.18, 0.3)
            psi = rng.uniform(0.05, 0.95)
            u, v = 8 + x * (width - 16), 8 + y * (height - 16)
            hw, hh = 40 * l_hat, 40 * w_hat
            hsv = np.uint8([[[int(psi * 179), 220, 230]]])
            color = tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])
            cv2.rectangle(img, (int(u - hw), int(v - hh)), (int(u + hw), int(v + hh)), color, -1)
            lines.append(f"{vid} {x:.6f} {y:.6f} {w_hat:.6f} {l_hat:.6f} {psi:.6f}")
        name = f"s1_r1_{i:06d}"
        cv2.imwrite(str(root / "images" / f"{name}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        (root / "labels" / f"{name}.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
        entries.append({"file": f"images/{name}.jpg", "label": f"labels/{name}.txt",
                        "scenario": 1, "run": 1, "frame": i, "stamp_ns": i * 33_333_333,
                        "split": "train" if i < n_train else "val"})
    manifest = {"format": "roadside-gp-dataset", "version": 1, "calibration": {}, "grid": GRID,
                "size_norm_m": 20.0, "yaw_encoding": "paper", "images": entries,
                "splits": {"train": n_train, "val": n_val, "test_in": 0, "test_out": 0},
                "drops": {}}
    (root / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    return root


@pytest.fixture()
def dataset_dir(tmp_path: Path) -> Path:
    return write_fake_dataset(tmp_path / "ds")


def test_manifest_round_trip(dataset_dir: Path) -> None:
    m = load_manifest(dataset_dir)
    assert len(m.items) == 12
    assert len(m.split(["train"])) == 8 and len(m.split(["val"])) == 4
    assert m.grid == GRID and m.size_norm_m == 20.0 and m.yaw_encoding == "paper"
    assert m.items[3].frame == 3 and m.items[3].file == "images/s1_r1_000003.jpg"


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.pop("grid"), "missing key 'grid'"),
        (lambda d: d.update(format="yolo"), "format/version 'yolo'"),
        (lambda d: d["images"][2].pop("split"), r"images\[2\]: missing key 'split'"),
        (lambda d: d["grid"].update(x_min_m="a"), "key 'x_min_m' = 'a'"),
    ],
)
def test_manifest_errors(dataset_dir: Path, edit, match: str) -> None:  # type: ignore[no-untyped-def]
    path = dataset_dir / "manifest.json"
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(DatasetError, match=match):
        load_manifest(dataset_dir)


def test_missing_manifest(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no manifest.json"):
        load_manifest(tmp_path)


def test_bad_label_line_names_file_and_line(dataset_dir: Path) -> None:
    p = dataset_dir / "labels" / "s1_r1_000000.txt"
    p.write_text("1 0.5 0.5 0.1 0.2 0.3\n2 0.5 nan\n")
    with pytest.raises(DatasetError, match=r"s1_r1_000000.txt:2"):
        read_labels(p)


def test_labels_outside_grid_are_dropped(dataset_dir: Path) -> None:
    (dataset_dir / "labels" / "s1_r1_000000.txt").write_text(
        "1 0.5 0.5 0.1 0.2 0.3\n2 1.2 0.5 0.1 0.2 0.3\n3 0.4 -0.1 0.1 0.2 0.3\n")
    ds = GroundPlaneDataset(load_manifest(dataset_dir), ["train"], 64)
    np.testing.assert_allclose(ds.labels(0), [[1, 0.5, 0.5, 0.1, 0.2, 0.3]], rtol=1e-6)


def test_sample_matches_detector_preprocessing(dataset_dir: Path) -> None:
    """Training input == the detector's preprocess_image of the same frame (one input path)."""
    ds = GroundPlaneDataset(load_manifest(dataset_dir), ["val"], 96)
    img, labels, index = ds[1]
    assert img.dtype == torch.uint8 and img.shape == (3, 96, 96) and index == 1
    ref, _ = preprocess_image(ds.load_image(1), 96, "bgr")
    torch.testing.assert_close(img.float() / 255.0, ref)
    assert labels.shape[1] == 6


def test_collate_builds_contract_targets(dataset_dir: Path) -> None:
    ds = GroundPlaneDataset(load_manifest(dataset_dir), ["train"], 64)
    imgs, targets, idx = collate([ds[0], ds[1], ds[2]])
    assert imgs.shape == (3, 3, 64, 64) and imgs.dtype == torch.float32
    assert float(imgs.max()) <= 1.0 and idx.tolist() == [0, 1, 2]
    n = [len(ds.labels(i)) for i in range(3)]
    assert targets.shape == (sum(n), 7)
    assert targets[:, 0].tolist() == [0.0] * n[0] + [1.0] * n[1] + [2.0] * n[2]
    torch.testing.assert_close(targets[: n[0], 1:], torch.from_numpy(ds.labels(0)))


def test_augmentation_is_seeded_per_sample_and_epoch(dataset_dir: Path) -> None:
    m = load_manifest(dataset_dir)
    a = GroundPlaneDataset(m, ["train"], 64, AugmentConfig(), seed=3)
    b = GroundPlaneDataset(m, ["train"], 64, AugmentConfig(), seed=3)
    assert torch.equal(a[2][0], b[2][0]) and torch.equal(a[2][0], b[(0, 2)][0])
    assert not torch.equal(a[2][0], b[(1, 2)][0])  # the epoch enters the seed
    plain = GroundPlaneDataset(m, ["train"], 64, None)
    off = GroundPlaneDataset(m, ["train"], 64, AugmentConfig.off())
    assert torch.equal(plain[2][0], off[2][0])
    assert torch.equal(a[2][1], plain[2][1])  # labels never change


def _gray(img: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64)
    return (g - g.mean()) / (g.std() + 1e-9)


def test_augmentation_keeps_geometry() -> None:
    """Strong photometric jitter: the augmented frame still correlates best at zero shift."""
    rng = np.random.default_rng(0)
    img = np.zeros((96, 128, 3), np.uint8)
    for _ in range(6):
        x, y = rng.integers(5, 100), rng.integers(5, 70)
        cv2.rectangle(img, (int(x), int(y)), (int(x) + 20, int(y) + 12),
                      tuple(int(c) for c in rng.integers(60, 255, 3)), -1)
    cfg = AugmentConfig(brightness_contrast_prob=1.0, noise_prob=1.0, blur_prob=1.0, jpeg_prob=1.0)
    for k in range(5):
        out = augment_image(img, cfg, np.random.default_rng(k))
        assert out.shape == img.shape and out.dtype == np.uint8
        g0, g1 = _gray(img), _gray(out)
        zero = float((g0 * g1).mean())
        shifted = max(float((g0[:, :-3] * g1[:, 3:]).mean()), float((g0[:-3] * g1[3:]).mean()))
        assert zero > 0.8 and zero > shifted + 0.05


def test_augment_config_validation() -> None:
    with pytest.raises(ConfigError, match="noise_prob = 1.5"):
        AugmentConfig(noise_prob=1.5)
    with pytest.raises(ConfigError, match="jpeg_quality_min=0"):
        AugmentConfig(jpeg_quality_min=0)


@pytest.mark.parametrize(("n", "world"), [(10, 1), (10, 2), (11, 2), (7, 3)])
def test_epoch_sampler_shards(n: int, world: int) -> None:
    shards = [EpochSampler(n, seed=5, rank=r, world_size=world) for r in range(world)]
    for s in shards:
        s.set_epoch(2)
    idx = [s.indices() for s in shards]
    assert list(shards[0])[0] == (2, idx[0][0])  # keys carry the epoch
    assert {len(i) for i in idx} == {len(shards[0])} == {-(-n // world)}
    assert set().union(*map(set, idx)) == set(range(n))
    interleaved = [i for group in zip(*idx, strict=True) for i in group][:n]
    assert interleaved == epoch_permutation(n, 5, 2).tolist() != list(range(n))
    np.testing.assert_array_equal(epoch_permutation(n, 5, 2), epoch_permutation(n, 5, 2))
    assert not np.array_equal(epoch_permutation(50, 5, 2), epoch_permutation(50, 5, 3))
