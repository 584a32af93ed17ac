"""GroundPlaneDetector: roadside images -> vehicle footprints in frame F (preprocess -> model ->
decode -> score filter -> ground-plane NMS).

Decoding (see :mod:`rp.model.heads`): per anchor the head gives ``[p, x̂, ŷ, ŵ, l̂, ψ̂]``;
``(x_m, y_m) = grid.denormalize(x̂, ŷ)`` (``GridBounds`` of the checkpoint), ``width_m = ŵ
size_norm_m``, ``length_m = l̂ size_norm_m``, ``yaw_rad = unit_to_yaw(ψ̂)`` (full heading, front
of the vehicle, in (−π, π]), ``score = p``; predictions with ``score < conf_threshold`` go.

NMS on the ground plane. Candidates are visited in descending score; a candidate is suppressed
by a kept detection when their centres are closer than ``nms_radius_m`` or when either centre lies
inside the other's footprint (rectangle ``length x width`` rotated by yaw, scaled by
``nms_footprint_scale``). Rationale: on the ground plane vehicles never overlap, so two
predictions whose footprints contain each other's centre cannot be two vehicles, while tight but
real configurations (side by side in adjacent lanes, nose to tail in a queue) keep both centres
outside the other footprint. This is cheaper than rotated-rectangle IoU (no polygon clipping),
has no IoU threshold to tune, and treats long trucks (whose duplicates scatter along the length)
and cars consistently. ``nms_radius_m`` is a floor for predictions with implausibly small sizes.

Road-user classes. A checkpoint whose head has a class output (``HeadConfig.num_classes``)
names each detection by its most probable class (``object_class``, probability
``class_score``, :data:`rp.road_users.HEAD_CLASSES`); NMS then runs per category (vehicles as
above; VRUs with radius ``vru_nms_radius_m``, default :data:`VRU_NMS_RADIUS_M`, since people
walk side by side) and a VRU whose centre lies inside a kept vehicle's footprint is dropped (it
is that vehicle). ``vru_conf_threshold`` (default: ``conf_threshold``) keeps VRU detections
down to that score, for a tracker that only continues tracks with them
(``TrackerConfig.vru_birth_min_score``, :mod:`rp.tracking.tracker`).
``cross_category="score"`` (opt-in) resolves a VRU inside a kept vehicle's footprint by score
instead: the more confident of the two stays (a faint vehicle detection on a clear pedestrian
goes). ``vru_merge`` (opt-in) puts each kept VRU at the score-weighted mean of itself and the
VRU candidates it suppressed: YOLO's assignment trains the neighbouring cells of a person to
predict it too, so a person's candidates scatter around it (benchmarks/road_users, sixth
session: all duplicates came from the person anchor in adjacent P3 cells, 0.3-0.8 m apart).
The paper's vehicle-only head names its detections ``car`` / ``truck`` by footprint length
(:func:`rp.road_users.vehicle_class_from_length`).

Backends: ``"auto"`` (default: ``"onnxruntime"`` on CPU, ``"torch"`` on CUDA), ``"torch"`` (CPU
or CUDA, half precision on CUDA, ``torch.inference_mode``) or ``"onnxruntime"`` (CPU; the model
with its decode step exported by :mod:`rp.model.export` once per checkpoint and cached beside it,
see :func:`~rp.model.export.cached_onnx`). Both share preprocessing and the numpy
post-processing above; ``tests/test_detector.py`` pins their detections equal on the bundled
model. onnxruntime is the CPU default because it is 2-3x faster than torch for these graphs and
its idle threads sleep instead of contending with the node (``benchmarks/results/``).

Threads (``num_threads``): onnxruntime intra-op threads (None:
:func:`rp.model.export.default_threads`, the CPUs available to the process, at most 4) or
``torch.set_num_threads`` (process-wide) for torch.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from roadside_perception.detection import Detection
from roadside_perception.errors import ConfigError, ImageError, WeightsError
from roadside_perception.geometry import GridBounds, unit_to_yaw
from roadside_perception.model.export import INPUT_NAME, cached_onnx, export_onnx, ort_session
from roadside_perception.model.preprocess import canvas_to_array, preprocess_array
from roadside_perception.model.weights import Checkpoint, load_checkpoint
from roadside_perception.road_users import HEAD_CLASSES, category, vehicle_class_from_length

LOG = logging.getLogger(__name__)
BACKENDS = ("auto", "torch", "onnxruntime")


def resolve_backend(backend: str, device: str) -> str:
    """``"auto"`` -> ``"onnxruntime"`` on CPU, ``"torch"`` elsewhere (CUDA); others as given."""
    if backend == "auto":
        return "onnxruntime" if torch.device(device).type == "cpu" else "torch"
    return backend


def to_ground(pred: np.ndarray, grid: GridBounds, size_norm_m: float,
              conf_threshold: float) -> np.ndarray:
    """(N, 6) decoded ``[p, x̂, ŷ, ŵ, l̂, ψ̂]`` -> (M, 6) ``[x_m, y_m, width_m, length_m,
    yaw_rad, score]`` float64 with score >= conf_threshold, sorted by descending score.
    With class probabilities (N, 6 + K): (M, 8), ``[..., class_index, class_prob]`` appended
    (the most probable class, index into :data:`rp.road_users.HEAD_CLASSES`)."""
    pred = np.asarray(pred, dtype=np.float64)
    pred = pred[pred[:, 0] >= conf_threshold]
    pred = pred[np.argsort(-pred[:, 0], kind="stable")]
    k = pred.shape[1] - 6
    out = np.empty((len(pred), 8 if k else 6))
    if len(pred):
        out[:, 0:2] = grid.denormalize(pred[:, 1:3])
        out[:, 2:4] = pred[:, 3:5] * size_norm_m
        out[:, 4] = unit_to_yaw(pred[:, 5])
        if k:
            out[:, 6] = np.argmax(pred[:, 6:], axis=1)
            out[:, 7] = np.max(pred[:, 6:], axis=1)
    out[:, 5] = pred[:, 0]
    return out


VRU_NMS_RADIUS_M = 0.3
_VRU_INDEX = [i for i, c in enumerate(HEAD_CLASSES) if category(c) == "vru"]


CROSS_CATEGORY = ("vehicle", "score")


def class_nms(boxes: np.ndarray, radius_m: float = 1.0, footprint_scale: float = 1.0,
              max_det: int = 100, vru_radius_m: float = VRU_NMS_RADIUS_M,
              cross_category: str = "vehicle") -> np.ndarray:
    """NMS of (M, 8) class boxes (:func:`to_ground`, sorted by descending score): per
    category, then a VRU whose centre lies inside a kept vehicle's footprint (one road user
    seen twice: nobody stands inside a car) is resolved by ``cross_category``: ``"vehicle"``
    drops the VRU, ``"score"`` keeps the more confident of the two (greedy in descending score;
    module docstring). Indices sorted by descending score."""
    if cross_category not in CROSS_CATEGORY:
        raise ConfigError(f"cross_category {cross_category!r}: expected one of "
                          f"{CROSS_CATEGORY}")
    vru = np.array([category(HEAD_CLASSES[int(c)]) == "vru" for c in boxes[:, 6]], dtype=bool)
    veh_idx, vru_idx = np.flatnonzero(~vru), np.flatnonzero(vru)
    kept_veh = veh_idx[ground_nms(boxes[veh_idx], radius_m, footprint_scale, max_det)]
    kept_vru = vru_idx[ground_nms(boxes[vru_idx], vru_radius_m, footprint_scale, max_det)]
    if len(kept_veh) and len(kept_vru):
        both = np.concatenate([kept_veh, kept_vru])
        nv = len(kept_veh)
        inside = _inside_footprint(boxes[both], footprint_scale)[:nv, nv:]
        if cross_category == "vehicle":
            kept_vru = kept_vru[~inside.any(axis=0)]
        else:
            clash = np.zeros((len(both), len(both)), dtype=bool)
            clash[:nv, nv:] = inside
            clash |= clash.T
            removed = np.zeros(len(both), dtype=bool)
            for k in np.argsort(both, kind="stable"):  # descending score
                if not removed[k]:
                    removed |= clash[k]
            kept_veh, kept_vru = kept_veh[~removed[:nv]], kept_vru[~removed[nv:]]
    return np.sort(np.concatenate([kept_veh, kept_vru]))[:max_det]


def merge_vru_positions(boxes: np.ndarray, keep: np.ndarray, radius_m: float) -> np.ndarray:
    """A copy of (M, 8) ``boxes`` whose kept VRUs (``keep``) sit at the score-weighted mean of
    themselves and the VRU candidates they suppressed (each unkept VRU candidate within
    ``radius_m`` goes to its nearest kept VRU): the cells around a person all see it."""
    out = boxes.copy()
    vru = np.isin(boxes[:, 6], _VRU_INDEX)
    kv = np.array([k for k in keep if vru[k]], dtype=np.int64)
    rest = np.setdiff1d(np.flatnonzero(vru), kv)
    if not len(kv) or not len(rest):
        return out
    d = np.hypot(boxes[rest, None, 0] - boxes[None, kv, 0],
                 boxes[rest, None, 1] - boxes[None, kv, 1])
    owner = np.argmin(d, axis=1)
    for i, k in enumerate(kv):
        members = np.concatenate([[k], rest[(owner == i) & (d[:, i] < radius_m)]])
        w = boxes[members, 5]
        out[k, 0:2] = (w[:, None] * boxes[members, 0:2]).sum(0) / w.sum()
    return out


def _inside_footprint(boxes: np.ndarray, scale: float) -> np.ndarray:
    """(M, M) bool: centre of j inside the (scaled) footprint of i."""
    d = boxes[None, :, 0:2] - boxes[:, None, 0:2]  # d[i, j] = c_j − c_i
    c, s = np.cos(boxes[:, 4])[:, None], np.sin(boxes[:, 4])[:, None]
    along = d[..., 0] * c + d[..., 1] * s  # along i's heading
    across = -d[..., 0] * s + d[..., 1] * c
    return (np.abs(along) < 0.5 * scale * boxes[:, 3:4]) & \
        (np.abs(across) < 0.5 * scale * boxes[:, 2:3])


def ground_nms(boxes: np.ndarray, radius_m: float = 1.0, footprint_scale: float = 1.0,
               max_det: int = 100) -> np.ndarray:
    """Indices kept by the ground-plane NMS (module docstring); ``boxes`` sorted by score."""
    m = len(boxes)
    if m == 0:
        return np.zeros(0, dtype=np.int64)
    dist = np.linalg.norm(boxes[None, :, 0:2] - boxes[:, None, 0:2], axis=-1)
    inside = _inside_footprint(boxes, footprint_scale)
    clash = (dist < radius_m) | inside | inside.T
    removed = np.zeros(m, dtype=bool)
    keep: list[int] = []
    for i in range(m):
        if removed[i]:
            continue
        keep.append(i)
        if len(keep) >= max_det:
            break
        removed |= clash[i]
    return np.asarray(keep, dtype=np.int64)


class GroundPlaneDetector:
    """Ground-plane vehicle detector for one site (its checkpoint fixes grid, imgsz, sizes)."""

    def __init__(
        self,
        checkpoint: str | Path | Checkpoint,
        device: str = "cpu",
        conf_threshold: float = 0.25,
        nms_radius_m: float = 1.0,
        nms_footprint_scale: float = 1.0,
        max_det: int = 100,
        backend: str = "auto",
        num_threads: int | None = None,
        vru_nms_radius_m: float = VRU_NMS_RADIUS_M,
        vru_conf_threshold: float | None = None,
        cross_category: str = "vehicle",
        vru_merge: bool = False,
    ) -> None:
        ckpt = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
        if backend not in BACKENDS:
            raise ConfigError(f"backend: {backend!r}, expected one of {BACKENDS}")
        backend = resolve_backend(backend, device)
        self._check_args(ckpt, device, conf_threshold, nms_radius_m, nms_footprint_scale,
                         max_det, backend)
        assert ckpt.grid is not None and ckpt.imgsz is not None and ckpt.head is not None
        self._grid = GridBounds(**ckpt.grid)
        self._imgsz = int(ckpt.imgsz)
        self.size_norm_m = float(ckpt.size_norm_m or ckpt.head.size_norm_m)
        self.conf_threshold = float(conf_threshold)
        self.nms_radius_m = float(nms_radius_m)
        self.nms_footprint_scale = float(nms_footprint_scale)
        self.max_det = int(max_det)
        if not vru_nms_radius_m >= 0:
            raise ConfigError(f"vru_nms_radius_m {vru_nms_radius_m!r}: expected >= 0")
        self.vru_nms_radius_m = float(vru_nms_radius_m)
        if vru_conf_threshold is not None and not 0.0 <= vru_conf_threshold <= 1.0:
            raise ConfigError(f"vru_conf_threshold: {vru_conf_threshold!r}, expected in [0, 1]")
        self.vru_conf_threshold = None if vru_conf_threshold is None \
            else float(vru_conf_threshold)
        if cross_category not in CROSS_CATEGORY:
            raise ConfigError(f"cross_category {cross_category!r}: expected one of "
                              f"{CROSS_CATEGORY}")
        self.cross_category = cross_category
        self.vru_merge = bool(vru_merge)
        self.backend = backend
        self.device = torch.device(device)
        self._session: Any = None
        self._free_inputs: list[np.ndarray] = []  # network inputs not in use (_input_buffer)
        self._inputs_lock = threading.Lock()
        self.onnx_source: str | None = None  # where the ONNX graph came from (cache or export)
        if backend == "onnxruntime":
            if Path(ckpt.path).is_file():
                self._session, self.onnx_source = cached_onnx(ckpt.path, ckpt.build_model,
                                                              self._imgsz, num_threads)
            else:  # an in-memory checkpoint: nothing to key a cache on
                self._session = ort_session(export_onnx(ckpt.build_model(), self._imgsz),
                                            num_threads)
                self.onnx_source = "exported:memory"
            self._model = None
        else:
            if num_threads is not None:
                torch.set_num_threads(int(num_threads))
            self._half = self.device.type == "cuda"
            model = ckpt.build_model()
            self._model = (model.half() if self._half else model).to(self.device).eval()
        LOG.info("detector: %s, backend %s on %s, imgsz %d, grid %s, conf %.2f, nms %.2f m%s",
                 ckpt.path, backend, device, self._imgsz, self._grid, conf_threshold,
                 nms_radius_m, f", onnx {self.onnx_source}" if self.onnx_source else "")

    @staticmethod
    def _check_args(ckpt: Checkpoint, device: str, conf: float, radius: float, scale: float,
                    max_det: int, backend: str) -> None:
        if ckpt.head is None or ckpt.head.kind != "ground_plane":
            kind = None if ckpt.head is None else ckpt.head.kind
            raise WeightsError(f"{ckpt.path}: detector needs a ground-plane checkpoint, got head "
                               f"{kind!r} ({ckpt.kind})")
        if ckpt.grid is None or ckpt.imgsz is None:
            raise WeightsError(f"{ckpt.path}: checkpoint lacks 'grid' or 'imgsz'")
        if backend not in BACKENDS:
            raise ConfigError(f"backend: {backend!r}, expected one of {BACKENDS}")
        if backend == "onnxruntime" and device != "cpu":
            raise ConfigError(f"backend 'onnxruntime' runs on CPU only, got device {device!r}")
        if not 0.0 <= conf <= 1.0:
            raise ConfigError(f"conf_threshold: {conf!r}, expected in [0, 1]")
        if radius < 0 or scale < 0 or max_det < 1:
            raise ConfigError(f"nms_radius_m {radius!r} / nms_footprint_scale {scale!r} / "
                              f"max_det {max_det!r}: expected >= 0, >= 0, >= 1")

    @property
    def grid(self) -> GridBounds:
        return self._grid

    @property
    def imgsz(self) -> int:
        return self._imgsz

    @property
    def source_long_side_px(self) -> int:
        """The longest image side this detector can use: it letterboxes every image down to
        ``imgsz`` and reports ground coordinates (no image pixel), so a JPEG may be decoded
        straight down to a longer side of ``imgsz`` or more
        (:func:`rp.image_decode.jpeg_scale_factor`,
        :attr:`rp.pipeline.Perception.jpeg_min_long_side_px`)."""
        return self._imgsz

    def predict(self, x: np.ndarray | torch.Tensor) -> np.ndarray:
        """(B, 3, imgsz, imgsz) float32 batch -> (B, N, 6) decoded predictions (numpy)."""
        if self._session is not None:  # no torch op on this path (see rp.model.preprocess)
            arr = x.numpy() if isinstance(x, torch.Tensor) else x
            return np.asarray(self._session.run(None, {INPUT_NAME: arr})[0])
        assert self._model is not None
        with torch.inference_mode():
            if isinstance(x, np.ndarray):
                x = torch.from_numpy(x)
            x = x.to(self.device, torch.float16 if self._half else torch.float32)
            pred = self._model.decode(self._model(x))
            return pred.float().cpu().numpy()

    def postprocess(self, pred: np.ndarray) -> list[list[Detection]]:
        """(B, N, 6) decoded predictions -> detections per image (filter, metres, NMS)."""
        out = []
        vru_conf = self.conf_threshold if self.vru_conf_threshold is None \
            else self.vru_conf_threshold
        for p in pred:
            boxes = to_ground(p, self._grid, self.size_norm_m,
                              min(self.conf_threshold, vru_conf) if p.shape[-1] > 6
                              else self.conf_threshold)
            if boxes.shape[1] > 6:
                if vru_conf != self.conf_threshold:
                    vru = np.isin(boxes[:, 6], _VRU_INDEX)
                    boxes = boxes[np.where(vru, boxes[:, 5] >= vru_conf,
                                           boxes[:, 5] >= self.conf_threshold)]
                keep = class_nms(boxes, self.nms_radius_m, self.nms_footprint_scale,
                                 self.max_det, self.vru_nms_radius_m, self.cross_category)
                if self.vru_merge:
                    boxes = merge_vru_positions(boxes, keep, self.vru_nms_radius_m)
                out.append([Detection(*map(float, boxes[k, :6]),
                                      object_class=HEAD_CLASSES[int(boxes[k, 6])].value,
                                      class_score=float(boxes[k, 7])) for k in keep])
                continue
            keep = ground_nms(boxes, self.nms_radius_m, self.nms_footprint_scale, self.max_det)
            out.append([Detection(*map(float, boxes[k, :6]),
                                  object_class=vehicle_class_from_length(boxes[k, 3]))
                        for k in keep])
        return out

    @contextmanager
    def _input_buffer(self, n: int) -> Iterator[np.ndarray | None]:
        """An (n, 3, imgsz, imgsz) float32 network input for one call, reused from call to call
        (a fresh one a call cost ~300 page faults a frame, ~0.3-0.5 core-ms, quiet7): taken
        from the detector's free buffers (a view of the first n images of a larger one, or a
        new one when none fits, which replaces the free ones) and given back after the call,
        so that calls running at once in several threads never share one, buffers made by a
        warm-up in one thread serve the threads that come later (quiet8), and there are never
        more buffers than calls that ran at once; None off the CPU."""
        if self.device.type != "cpu":
            yield None
            return
        with self._inputs_lock:
            fits = [k for k, b in enumerate(self._free_inputs) if len(b) >= n]
            k = min(fits, key=lambda k: len(self._free_inputs[k])) if fits else None
            buf = None if k is None else self._free_inputs.pop(k)
            if buf is None:  # every free one is too small: a larger one replaces them, so
                self._free_inputs.clear()  # there are never more than calls at once
        if buf is None:
            buf = np.empty((n, 3, self._imgsz, self._imgsz), np.float32)
        try:
            yield buf[:n]
        finally:
            with self._inputs_lock:
                self._free_inputs.append(buf)

    def detect(self, images: Sequence[np.ndarray], color: str = "bgr") -> list[list[Detection]]:
        """Detections for each image (uint8 BGR by default; see rp.model.preprocess)."""
        with self._input_buffer(len(images)) as buf:
            x, _ = preprocess_array(images, self._imgsz, color, buf)
            pred = self.predict(x)
        return self.postprocess(pred)

    def detect_canvases(self, canvases: np.ndarray) -> list[list[Detection]]:
        """Detections for a (B, imgsz, imgsz, 3) uint8 batch of RGB images already letterboxed
        (:func:`rp.model.preprocess.letterbox_into`; e.g. JPEGs decoded straight into it):
        :meth:`detect` without its colour conversion and letterbox copies, the same output."""
        if canvases.ndim != 4 or canvases.shape[1:] != (self._imgsz, self._imgsz, 3) or \
                canvases.dtype != np.uint8:
            raise ImageError(f"canvases: shape {canvases.shape} dtype {canvases.dtype}; "
                             f"expected (B, {self._imgsz}, {self._imgsz}, 3) uint8")
        with self._input_buffer(len(canvases)) as buf:
            pred = self.predict(canvas_to_array(canvases, buf))
        return self.postprocess(pred)
