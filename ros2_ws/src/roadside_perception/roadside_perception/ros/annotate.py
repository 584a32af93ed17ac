"""Debug overlay: vehicle footprints (projected with the calibration) and ids on the input image.

No rclpy here. Footprint corners in F (``rp.geometry.footprint_corners``) are projected to raw
image pixels with ``Calibration.ground_to_pixel``; a vehicle whose footprint cannot be projected
(behind the camera: GeometryError) is skipped. Without a calibration only the frame summary is
drawn. Returns a new (H, W, 3) uint8 BGR array; the input (possibly a read-only view) is untouched.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import GeometryError
from ..geometry import footprint_corners

_GREEN = (60, 220, 60)
_WHITE = (255, 255, 255)


def annotate(image_bgr: np.ndarray, states: object, calibration: object | None) -> np.ndarray:
    out = np.ascontiguousarray(image_bgr).copy()
    vehicles = list(getattr(states, "vehicles", ()))
    for v in vehicles:
        if calibration is None:
            break
        try:
            corners_m = np.asarray(footprint_corners(v.x_m, v.y_m, v.yaw_rad, v.width_m,
                                                     v.length_m), dtype=np.float64)
            uv = np.asarray(calibration.ground_to_pixel(corners_m), dtype=np.float64)
        except GeometryError:
            continue
        if not np.all(np.isfinite(uv)):
            continue
        pts = np.round(uv).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], isClosed=True, color=_GREEN, thickness=2, lineType=cv2.LINE_AA)
        # corners are CCW from front-left: the first edge is the front
        cv2.line(out, tuple(pts[0, 0]), tuple(pts[3, 0]), _WHITE, 2, cv2.LINE_AA)
        u, v_px = pts[:, 0, 0].min(), pts[:, 0, 1].min()
        cv2.putText(out, f"{int(v.track_id)}", (int(u), int(v_px) - 4), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5, _GREEN, 1, cv2.LINE_AA)
    cv2.putText(out, f"{len(vehicles)} vehicles", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, _WHITE,
                1, cv2.LINE_AA)
    return out
