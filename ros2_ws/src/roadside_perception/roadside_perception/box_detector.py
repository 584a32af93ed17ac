"""Two-stage pipeline, stage 1: a 2-D YOLOv5 (standard Detect head) -> vehicle boxes in the image.

``BoxDetector(checkpoint)`` runs the project's own :class:`~rp.model.yolo.YoloModel` with the
:class:`~rp.model.heads.Detect2D` head: the official COCO ``yolov5{n,s,...}.pt`` (read by the
allow-listing unpickler, :func:`rp.model.weights.load_checkpoint`), the bundled
``models/coco_yolov5n.pt`` (the same weights in the project's safe checkpoint format) or a 2-D
model fine-tuned with ``train --head 2d``.

Steps: letterbox (:mod:`rp.model.preprocess`, the same input path as the ground-plane detector)
-> model -> ``Detect2D.decode`` (``[cx, cy, w, h]`` canvas pixels, objectness, class scores) ->
score = objectness x class score of the best *vehicle* class (:data:`COCO_VEHICLE_CLASSES`: car,
motorcycle, bus, truck; other classes are ignored) -> ``score >= conf_threshold`` -> NMS
(``cv2.dnn.NMSBoxesBatched``, IoU ``iou_threshold``) across all vehicle classes (one vehicle often
scores as both car and truck), separately for person and for bicycle (a rider's box overlaps
its bicycle's)
-> boxes mapped back to source-image pixels and clipped to the image. Output:
:class:`rp.ground_lift.Box2D` (raw pixels, score, label).

Road users: ``classes=COCO_ROAD_USER_CLASSES`` (pipeline ``two_stage_classes="road_users"``)
also keeps COCO person (label ``pedestrian``) and bicycle; a rider's person box on a bicycle or
motorcycle box is merged into it (:func:`rp.ground_lift.merge_riders`), so a cyclist is one
``bicycle``. The default stays the vehicle classes.

Backends as :class:`rp.detector.GroundPlaneDetector`: ``auto`` (onnxruntime on CPU, torch on
CUDA), ``torch`` (half precision on CUDA) or ``onnxruntime`` (CPU; the export is cached beside
the checkpoint, :func:`rp.model.export.cached_onnx`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from .detector import BACKENDS, resolve_backend
from .errors import ConfigError, WeightsError
from .ground_lift import Box2D, merge_riders
from .model.export import INPUT_NAME, cached_onnx, export_onnx, ort_session
from .model.preprocess import Letterbox, check_imgsz, preprocess
from .model.weights import Checkpoint, load_checkpoint

__all__ = ["COCO_VEHICLE_CLASSES", "COCO_ROAD_USER_CLASSES", "TWO_STAGE_CLASSES", "BoxDetector"]

LOG = logging.getLogger(__name__)
# COCO class index -> label (the vehicle classes of the 80 COCO classes)
COCO_VEHICLE_CLASSES: dict[int, str] = {2: "car", 3: "motorcycle", 5: "bus", 7: "truck"}
# ... and the road users: person (a pedestrian, or a rider merged into its bike) and bicycle
COCO_ROAD_USER_CLASSES: dict[int, str] = {0: "pedestrian", 1: "bicycle", **COCO_VEHICLE_CLASSES}
#: the class sets of ``build_perception(two_stage_classes=...)``
TWO_STAGE_CLASSES: dict[str, dict[int, str]] = {"vehicles": COCO_VEHICLE_CLASSES,
                                                "road_users": COCO_ROAD_USER_CLASSES}


class BoxDetector:
    """2-D vehicle detector on roadside images (see the module docstring)."""

    def __init__(self, checkpoint: str | Path | Checkpoint, device: str = "cpu",
                 conf_threshold: float = 0.25, iou_threshold: float = 0.45,
                 imgsz: int | None = None, classes: Mapping[int, str] | None = None,
                 max_det: int = 100, backend: str = "auto",
                 num_threads: int | None = None) -> None:
        ckpt = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
        if ckpt.head is None or ckpt.head.kind != "detect2d":
            kind = None if ckpt.head is None else ckpt.head.kind
            raise WeightsError(f"{ckpt.path}: two_stage mode needs a 2-D (Detect) checkpoint "
                               f"such as models/coco_yolov5n.pt, got head {kind!r} "
                               f"({ckpt.kind}); use mode one_stage for ground-plane models")
        if backend not in BACKENDS:
            raise ConfigError(f"backend: {backend!r}, expected one of {BACKENDS}")
        backend = resolve_backend(backend, device)
        if backend == "onnxruntime" and device != "cpu":
            raise ConfigError(f"backend 'onnxruntime' runs on CPU only, got device {device!r}")
        for name, v in (("conf_threshold", conf_threshold), ("iou_threshold", iou_threshold)):
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{name}: {v!r}, expected in [0, 1]")
        if max_det < 1:
            raise ConfigError(f"max_det: {max_det!r}, expected >= 1")
        self.imgsz = check_imgsz(int(imgsz or ckpt.imgsz or 640))
        names = dict(COCO_VEHICLE_CLASSES if classes is None else classes)
        nc = ckpt.head.nc
        bad = [c for c in names if not 0 <= c < nc]
        if bad or not names:
            raise ConfigError(f"{ckpt.path}: classes {names!r} do not fit the head's {nc} classes")
        self.classes = names
        self._cls_idx = np.array(sorted(names), dtype=np.int64)
        # NMS group per kept class: every vehicle class one group, each VRU class its own
        self._nms_group = np.array([{"pedestrian": 1, "bicycle": 2}.get(names[int(c)], 0)
                                    for c in self._cls_idx], dtype=np.int64)
        self.conf_threshold = float(conf_threshold)
        self.iou_threshold = float(iou_threshold)
        self.max_det = int(max_det)
        self.backend = backend
        self.device = torch.device(device)
        self._session: Any = None
        self._model: Any = None
        if backend == "onnxruntime":
            if Path(ckpt.path).is_file():
                self._session, _ = cached_onnx(ckpt.path, ckpt.build_model, self.imgsz,
                                               num_threads)
            else:
                self._session = ort_session(export_onnx(ckpt.build_model(), self.imgsz),
                                            num_threads)
        else:
            model = ckpt.build_model()
            if num_threads is not None:
                torch.set_num_threads(int(num_threads))
            self._half = self.device.type == "cuda"
            self._model = (model.half() if self._half else model).to(self.device).eval()
        LOG.info("2-D detector: %s, backend %s on %s, imgsz %d, classes %s, conf %.2f",
                 ckpt.path, backend, device, self.imgsz, names, conf_threshold)

    def predict(self, x: torch.Tensor) -> np.ndarray:
        """(B, 3, S, S) float32 batch -> (B, N, 5 + nc) decoded predictions (numpy)."""
        if self._session is not None:
            return np.asarray(self._session.run(None, {INPUT_NAME: x.numpy()})[0])
        with torch.inference_mode():
            x = x.to(self.device, torch.float16 if self._half else torch.float32)
            return self._model.decode(self._model(x)).float().cpu().numpy()

    def postprocess(self, pred: np.ndarray, boxes: Sequence[Letterbox]) -> list[list[Box2D]]:
        """Decoded predictions + letterboxes -> boxes per image (module docstring)."""
        out = []
        for p, lb in zip(pred, boxes, strict=True):
            cls_scores = p[:, 4:5] * p[:, 5 + self._cls_idx]
            best = cls_scores.argmax(axis=1)
            score = cls_scores[np.arange(len(p)), best]
            keep = score >= self.conf_threshold
            p, best, score = p[keep], best[keep], score[keep]
            xyxy = np.concatenate([p[:, 0:2] - p[:, 2:4] / 2, p[:, 0:2] + p[:, 2:4] / 2], axis=1)
            order = []
            if len(p):
                xywh = np.concatenate([xyxy[:, :2], p[:, 2:4]], axis=1)
                order = np.asarray(cv2.dnn.NMSBoxesBatched(
                    xywh.tolist(), score.tolist(), self._nms_group[best].tolist(),
                    self.conf_threshold, self.iou_threshold, top_k=self.max_det)).reshape(-1)
            w, h = lb.src_width_px, lb.src_height_px
            dets = []
            for k in order:
                (u0, v0), (u1, v1) = lb.from_canvas(xyxy[k].reshape(2, 2))
                u0, u1 = np.clip([u0, u1], 0.0, w - 1.0)
                v0, v1 = np.clip([v0, v1], 0.0, h - 1.0)
                if u1 > u0 and v1 > v0:
                    label = self.classes[int(self._cls_idx[best[k]])]
                    dets.append(Box2D(float(u0), float(v0), float(u1), float(v1),
                                      float(score[k]), label))
            out.append(merge_riders(dets))
        return out

    def detect(self, images: Sequence[np.ndarray], color: str = "bgr") -> list[list[Box2D]]:
        """Vehicle boxes for each image (uint8 BGR by default; see rp.model.preprocess)."""
        x, boxes = preprocess(images, self.imgsz, color)
        return self.postprocess(self.predict(x), boxes)
