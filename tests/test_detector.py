"""GroundPlaneDetector: decoding and ground-plane NMS on hand-built arrays, end to end on a tiny
checkpoint with both backends, and configuration errors."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from roadside_perception.detector import (
    Detection,
    GroundPlaneDetector,
    ground_nms,
    resolve_backend,
    to_ground,
)
from roadside_perception.errors import ConfigError, WeightsError
from roadside_perception.geometry import GridBounds
from roadside_perception.model.heads import HeadConfig
from roadside_perception.model.weights import save_checkpoint
from roadside_perception.model.yolo import build_model

torch.set_num_threads(1)
GRID = GridBounds(-32.0, 32.0, -30.0, 34.0)


def box(x: float, y: float, w: float, length: float, yaw: float, score: float) -> list[float]:
    return [x, y, w, length, yaw, score]


# ---------------------------------------------------------------------------- decoding
def test_to_ground_units_filter_and_order() -> None:
    pred = np.array([
        [0.30, 0.50, 0.25, 0.09, 0.225, 0.75],  # kept, second
        [0.90, 0.00, 1.00, 0.10, 0.250, 1.00],  # kept, first
        [0.10, 0.50, 0.50, 0.10, 0.250, 0.50],  # below threshold
    ])
    out = to_ground(pred, GRID, 20.0, conf_threshold=0.25)
    assert out.shape == (2, 6)
    np.testing.assert_allclose(out[0], [-32.0, -30.0, 2.0, 5.0, math.pi, 0.9])
    np.testing.assert_allclose(out[1], [0.0, 18.0, 1.8, 4.5, math.pi / 2, 0.3], atol=1e-12)
    assert to_ground(pred, GRID, 20.0, conf_threshold=0.95).shape == (0, 6)


# ---------------------------------------------------------------------------------- NMS
def test_nms_merges_duplicates_keeps_neighbours() -> None:
    boxes = np.array([
        box(0.0, 0.0, 1.8, 4.5, 0.0, 0.9),
        box(0.3, 0.2, 1.9, 4.4, 0.05, 0.8),  # duplicate of 0
        box(0.0, 2.0, 1.8, 4.5, 0.0, 0.7),  # adjacent lane, side by side: kept
        box(5.0, 0.0, 1.8, 4.5, 0.0, 0.6),  # nose to tail, 0.5 m gap: kept
        box(20.0, 0.0, 2.5, 10.0, math.pi / 2, 0.5),  # truck heading north
        box(20.0, 3.5, 2.5, 9.0, math.pi / 2, 0.4),  # duplicate 3.5 m along the truck's axis
        box(23.0, 0.0, 1.8, 4.5, math.pi / 2, 0.3),  # car in the next lane beside the truck
    ])
    keep = ground_nms(boxes, radius_m=1.0)
    assert keep.tolist() == [0, 2, 3, 4, 6]
    assert ground_nms(boxes, radius_m=1.0, max_det=2).tolist() == [0, 2]
    assert ground_nms(np.zeros((0, 6))).shape == (0,)


def test_nms_symmetric_and_radius_floor() -> None:
    # a low-score big footprint contains the high-score small one's centre: suppressed too
    boxes = np.array([box(0.0, 0.0, 0.2, 0.2, 0.0, 0.9), box(1.5, 0.0, 2.0, 5.0, 0.0, 0.8)])
    assert ground_nms(boxes, radius_m=0.5).tolist() == [0]
    tiny = np.array([box(0.0, 0.0, 0.1, 0.1, 0.0, 0.9), box(0.8, 0.0, 0.1, 0.1, 0.0, 0.8)])
    assert ground_nms(tiny, radius_m=1.0).tolist() == [0]
    assert ground_nms(tiny, radius_m=0.5).tolist() == [0, 1]


# --------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    model = build_model("n")
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():  # BN statistics of random images, so that features do not vanish
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.momentum = 1.0
        model(torch.rand(4, 3, 64, 64, generator=g))
    model.eval()
    with torch.no_grad():
        for conv in model.head.m:  # varied outputs, many confident predictions for NMS to merge
            conv.weight.copy_(torch.randn(conv.weight.shape, generator=g) * 0.05)
            conv.bias.view(3, 6)[:, 0] += 7.0
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    return save_checkpoint(path, model, imgsz=64, grid=GRID)


@pytest.fixture(scope="module")
def images() -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8),
            rng.integers(0, 256, (40, 40), dtype=np.uint8)]


def numeric(dets: list[Detection]) -> np.ndarray:
    """(N, 6) x, y, width, length, yaw, score of detections (the class fields apart)."""
    return np.array([d[:6] for d in dets], dtype=float).reshape(-1, 6)


def classes(dets: list[Detection]) -> list[tuple[str, float]]:
    return [(d.object_class, round(d.class_score, 4)) for d in dets]


def det_input(det: GroundPlaneDetector, images: list[np.ndarray]) -> torch.Tensor:
    from roadside_perception.model.preprocess import preprocess

    return preprocess(images, det.imgsz)[0]


def test_detect_end_to_end(tiny_ckpt: Path, images: list[np.ndarray]) -> None:
    det = GroundPlaneDetector(tiny_ckpt, conf_threshold=0.5)
    assert det.grid == GRID and det.imgsz == 64
    out = det.detect(images)
    assert len(out) == 2 and all(len(d) > 0 for d in out)
    for dets in out:
        assert all(isinstance(d, Detection) for d in dets)
        scores = [d.score for d in dets]
        assert scores == sorted(scores, reverse=True) and min(scores) >= 0.5
        xy = np.array([[d.x_m, d.y_m] for d in dets])
        # centres reach at most half a cell beyond the grid: 16 m on the 2 x 2 P5 grid at 64 px
        assert (xy[:, 0] > GRID.x_min_m - 16.01).all() and (xy[:, 0] < GRID.x_max_m + 16.01).all()
        assert (xy[:, 1] > GRID.y_min_m - 16.01).all() and (xy[:, 1] < GRID.y_max_m + 16.01).all()
        assert all(-math.pi < d.yaw_rad <= math.pi and d.width_m > 0 for d in dets)
    assert 0 < len(out[0]) < 0.5 * np.count_nonzero(det.predict(det_input(det, images))[0, :, 0]
                                                     >= 0.5)  # NMS merged candidates
    alone = det.detect([images[1]])[0]
    assert len(alone) == len(out[1])  # batching does not change a frame's result
    np.testing.assert_allclose(numeric(alone), numeric(out[1]), atol=1e-2)
    assert classes(alone) == classes(out[1])


def test_onnxruntime_backend_matches_torch(tiny_ckpt: Path, images: list[np.ndarray]) -> None:
    ref = GroundPlaneDetector(tiny_ckpt, conf_threshold=0.5).detect(images)
    ort = GroundPlaneDetector(tiny_ckpt, conf_threshold=0.5, backend="onnxruntime").detect(images)
    for a, b in zip(ref, ort, strict=True):
        assert len(a) == len(b) > 0
        np.testing.assert_allclose(numeric(a), numeric(b), atol=1e-2)  # m, rad, score
        assert classes(a) == classes(b)


def test_detector_refuses_wrong_checkpoints_and_args(tmp_path: Path, tiny_ckpt: Path) -> None:
    d2 = save_checkpoint(tmp_path / "d2.pt", build_model("n", HeadConfig(kind="detect2d")),
                         imgsz=64, grid=GRID)
    with pytest.raises(WeightsError, match="needs a ground-plane checkpoint, got head 'detect2d'"):
        GroundPlaneDetector(d2)
    no_grid = save_checkpoint(tmp_path / "ng.pt", build_model("n"), imgsz=64, grid=None)
    with pytest.raises(WeightsError, match="lacks 'grid'"):
        GroundPlaneDetector(no_grid)
    with pytest.raises(ConfigError, match="backend: 'tensorrt'"):
        GroundPlaneDetector(tiny_ckpt, backend="tensorrt")
    with pytest.raises(ConfigError, match="conf_threshold: 1.5"):
        GroundPlaneDetector(tiny_ckpt, conf_threshold=1.5)
    with pytest.raises(ConfigError, match="CPU only"):
        GroundPlaneDetector(tiny_ckpt, device="cuda", backend="onnxruntime")


def test_auto_backend_resolution() -> None:
    assert resolve_backend("auto", "cpu") == "onnxruntime"
    assert resolve_backend("auto", "cuda:0") == "torch"  # torch stays for CUDA (fp16)
    assert resolve_backend("torch", "cpu") == "torch"


def test_default_backend_is_onnxruntime_and_matches_torch_on_the_bundled_model(
        repo_root: Path, tmp_path: Path) -> None:
    """The CPU default (auto -> onnxruntime, graph from the ONNX cache) gives the torch
    backend's detections on real frames of bags/sample with the bundled model: same count,
    same order, equal to float32 noise (measured max difference ~5e-6)."""
    from roadside_perception.bag.reader import open_bag
    from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic

    ckpt = tmp_path / "default.pt"  # a copy: the ONNX cache lands beside it, not in models/
    shutil.copyfile(repo_root / "models" / "default.pt", ckpt)
    reader = open_bag(repo_root / "bags" / "sample" / "bag")
    src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), 60)
    frames = [im for _, batch in src.images(8) for im in batch][::6]
    ref = GroundPlaneDetector(ckpt, backend="torch").detect(frames)
    default = GroundPlaneDetector(ckpt, num_threads=1)
    assert default.backend == "onnxruntime" and default.onnx_source.startswith("exported:")
    cached = GroundPlaneDetector(ckpt, num_threads=1)
    assert cached.onnx_source == default.onnx_source.replace("exported:", "cache:")
    for det in (default, cached):
        out = det.detect(frames)
        assert sum(map(len, out)) >= 20  # vehicles in view: a real comparison
        for a, b in zip(ref, out, strict=True):
            assert len(a) == len(b)
            if a:
                np.testing.assert_allclose(numeric(b), numeric(a), rtol=0, atol=1e-4)
                assert classes(b) == classes(a)


def test_network_inputs_are_never_shared_by_calls_at_once_and_are_reused(
        tiny_ckpt: Path, images: list[np.ndarray]) -> None:
    """Each call gets its own network input while it runs (two at once: two buffers); a call
    after them, in any thread and with a smaller batch, reuses one (a view of its first rows);
    a larger batch replaces the free buffers (no more buffers than calls at once); the
    detections are those of a fresh detector."""
    import threading

    det = GroundPlaneDetector(tiny_ckpt, conf_threshold=0.5, backend="onnxruntime")
    with det._input_buffer(3) as a, det._input_buffer(3) as b:
        assert a.shape == b.shape == (3, 3, 64, 64) and not np.shares_memory(a, b)
    seen: list[np.ndarray] = []

    def later() -> None:
        with det._input_buffer(2) as c:
            seen.append(c)

    t = threading.Thread(target=later)
    t.start()
    t.join()
    (c,) = seen
    assert c.shape == (2, 3, 64, 64) and c.flags.c_contiguous
    assert np.shares_memory(c, a) or np.shares_memory(c, b)
    for n in (4, 1, 5, 6):  # growing batches: a larger buffer replaces the free ones
        with det._input_buffer(n) as d:
            assert d.shape[0] == n
    assert [len(b) for b in det._free_inputs] == [6]
    got = det.detect(images)
    fresh = GroundPlaneDetector(tiny_ckpt, conf_threshold=0.5, backend="onnxruntime")
    assert [numeric(d).tolist() for d in got] == [numeric(d).tolist()
                                                  for d in fresh.detect(images)]
