"""2-D image boxes of ground-truth vehicles: the oracle of the two-stage pipeline and its labels.

A vehicle's box is the axis-aligned bounding rectangle of its projected 3-D box (the outline of
:func:`.visibility.box_outlines_px`: 8 corners through ``Calibration.project_points``, the same
projection the occlusion filter uses), clipped to the image ``[0, W−1] x [0, H−1]``. For a box
standing on the ground the rectangle's bottom edge is the image of the footprint corner nearest
the camera, so these boxes are what a perfect 2-D detector would output (amodal, truncated by the
image border).

2-D training labels (``make_dataset``: ``labels2d/<image>.txt``, YOLO format ``class cx cy w
h`` normalised by the image size, COCO class ids :data:`COCO_CLASS_IDS`) are these boxes for
exactly the vehicles that get a ground-plane label (same FoV, grid and occlusion rules, the
outlines the occlusion filter computed), so a 2-D model is trained on the data the one-stage model
sees.

Class label (:func:`box_label`): a pedestrian or cyclist keeps its road-user class
(``pedestrian`` = COCO ``person``, ``bicycle``); a vehicle is named by length (the rule of
:class:`.visibility.VisibilityConfig`): ``truck`` from ``truck_min_length_m`` (7 m) on, else
``car`` — the COCO classes the two-stage detector knows.

:class:`OracleBoxes` reads a synthetic run's ``truth.csv`` (the renderer's exact states) and gives
per frame stamp the boxes of the vehicles a perfect detector would report: ``in_fov`` and
``visible_fraction >= min_visible_fraction`` (0.5 = the label rule of the occlusion filter), score
1. Fed through :class:`rp.ground_lift.GroundLifter` they give the two-stage method's floor: the
geometric error of "box -> ground position" with no detector error.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import GroundTruthError
from ..ground_lift import Box2D
from ..road_users import category
from .visibility import VisibilityConfig, box_outlines_px

__all__ = ["COCO_CLASS_IDS", "OracleBoxes", "box_label", "class_label", "format_labels2d",
           "hull_box", "outline_boxes"]


def class_label(length_m: float, cfg: VisibilityConfig | None = None) -> str:
    """``truck`` for length >= ``truck_min_length_m``, else ``car``."""
    cfg = cfg or VisibilityConfig()
    return "truck" if float(length_m) >= cfg.truck_min_length_m else "car"


def box_label(object_class: str | None, length_m: float) -> str:
    """A box's label: a VRU class (``pedestrian``, ``bicycle``) as it is, anything else (a
    vehicle, or None: a vehicle of a file without classes) by :func:`class_label`."""
    if object_class is not None and category(object_class) == "vru":
        return object_class
    return class_label(length_m)


#: label -> COCO class id (as rp.box_detector.COCO_ROAD_USER_CLASSES)
COCO_CLASS_IDS = {"pedestrian": 0, "bicycle": 1, "car": 2, "motorcycle": 3, "bus": 5,
                  "truck": 7}


def hull_box(hull: np.ndarray | None, width: int, height: int) -> np.ndarray | None:
    """``[u_min, v_min, u_max, v_max]`` of an outline clipped to a ``width x height`` image;
    None when there is no outline or none of it is inside the image."""
    if hull is None:
        return None
    lo, hi = hull.min(axis=0), hull.max(axis=0)
    if hi[0] < 0 or hi[1] < 0 or lo[0] > width - 1 or lo[1] > height - 1:
        return None
    u0, u1 = np.clip([lo[0], hi[0]], 0.0, width - 1.0)
    v0, v1 = np.clip([lo[1], hi[1]], 0.0, height - 1.0)
    return np.array([u0, v0, u1, v1]) if u1 > u0 and v1 > v0 else None


def format_labels2d(boxes: np.ndarray, lengths_m: np.ndarray, width: int, height: int,
                    classes: Sequence[str | None] | None = None) -> str:
    """YOLO label text: one ``class cx cy w h`` line per finite box (COCO class ids of
    :func:`box_label`, centre and size normalised by the image size); ``classes``: the
    road-user class of each box (None: vehicles, named by length)."""
    lines = []
    lengths = np.asarray(lengths_m, float).reshape(-1)
    names = [None] * len(lengths) if classes is None else list(classes)
    for b, ln, cls in zip(np.asarray(boxes, float).reshape(-1, 4), lengths, names, strict=True):
        if not np.all(np.isfinite(b)):
            continue
        cx, cy = (b[0] + b[2]) / 2 / width, (b[1] + b[3]) / 2 / height
        bw, bh = (b[2] - b[0]) / width, (b[3] - b[1]) / height
        lines.append(f"{COCO_CLASS_IDS[box_label(cls, ln)]} {cx:.6f} {cy:.6f} {bw:.6f} "
                     f"{bh:.6f}")
    return "".join(f"{line}\n" for line in lines)


def outline_boxes(cal: Any, states: Any, heights_m: np.ndarray) -> np.ndarray:
    """(N, 4) ``[u_min, v_min, u_max, v_max]`` raw pixels of each vehicle's projected 3-D box,
    clipped to the image; NaN rows for boxes not projectable or entirely outside the image.
    ``states``: anything with ``x_m, y_m, yaw_rad, width_m, length_m`` arrays (FrameStates)."""
    out = np.full((len(states.x_m), 4), np.nan)
    for i, hull in enumerate(box_outlines_px(cal, states, np.asarray(heights_m, float))):
        box = hull_box(hull, cal.camera.width, cal.camera.height)
        if box is not None:
            out[i] = box
    return out


class _States:
    def __init__(self, rows: list[dict[str, str]]) -> None:
        for k in ("x_m", "y_m", "yaw_rad", "width_m", "length_m", "height_m"):
            setattr(self, k, np.array([float(r[k]) for r in rows]))
        self.object_class = [r.get("class") for r in rows]

    def __len__(self) -> int:
        return len(self.x_m)


class OracleBoxes:
    """Exact boxes per stamp from a synthetic run's ``truth.csv`` (see the module docstring)."""

    def __init__(self, truth_csv: str | Path, calibration: Any,
                 min_visible_fraction: float = 0.5) -> None:
        self.path = Path(truth_csv)
        self.calibration = calibration
        self.min_visible_fraction = float(min_visible_fraction)
        self._rows: dict[int, list[dict[str, str]]] = {}
        need = {"stamp_ns", "x_m", "y_m", "yaw_rad", "width_m", "length_m", "height_m",
                "in_fov", "visible_fraction"}
        try:
            with self.path.open(newline="") as f:
                reader = csv.DictReader(f)
                missing = need - set(reader.fieldnames or ())
                if missing:
                    raise GroundTruthError(f"{self.path}: truth.csv lacks columns "
                                           f"{sorted(missing)!r}")
                for row in reader:
                    self._rows.setdefault(int(row["stamp_ns"]), []).append(row)
        except (OSError, ValueError) as err:
            raise GroundTruthError(f"{self.path}: unreadable truth.csv ({err})") from err

    def boxes_at(self, stamp_ns: int) -> list[Box2D]:
        """The boxes a perfect detector reports at ``stamp_ns`` (none for unknown stamps)."""
        rows = [r for r in self._rows.get(int(stamp_ns), [])
                if r["in_fov"].strip().lower() in ("1", "true")
                and float(r["visible_fraction"]) >= self.min_visible_fraction]
        if not rows:
            return []
        states = _States(rows)
        boxes = outline_boxes(self.calibration, states, states.height_m)
        return [Box2D(*map(float, b), 1.0, box_label(c, ln))
                for b, ln, c in zip(boxes, states.length_m, states.object_class, strict=True)
                if np.all(np.isfinite(b))]

    def detect(self, images: Sequence[np.ndarray]) -> list[list[Box2D]]:
        raise GroundTruthError("OracleBoxes gives boxes per stamp (boxes_at), not per image: "
                               "drive Perception.process_detections with them")
