"""Optional UAV (nadir) frames: the 0.05 m/px ground texture with the vehicles drawn top-down.

Orthographic projection through the scene's :class:`rp.geometry.TopViewTransform` (u right,
v down, north up). Faces whose outward normal points up are drawn lowest first (a roof covers
the bonnet; raked windscreens show as dark bands at the front), with the run's lighting.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from .background import M0_PER_PX, TEX_PX
from .camera import Lighting
from .renderer import SceneObject
from .scene import GroundTexture, SceneConfig, ground_texture

__all__ = ["TopViewRenderer", "uav_texture"]


def uav_texture(cfg: SceneConfig) -> GroundTexture:
    """The finest ground texture level, which is also the UAV image (top_view transform)."""
    return ground_texture(cfg, M0_PER_PX, M0_PER_PX * TEX_PX / 2)


class TopViewRenderer:
    """Draws nadir frames over the UAV texture."""

    def __init__(self, cfg: SceneConfig, lighting: Lighting, seed: int = 0,
                 half_extent_m: float | None = None) -> None:
        """``half_extent_m``: cover [-h, h]^2 at the finest texture scale instead of the
        standard UAV image (the hover video needs a margin around its nominal view)."""
        self.tex = uav_texture(cfg) if half_extent_m is None else \
            ground_texture(cfg, M0_PER_PX, float(half_extent_m))
        self.light = lighting
        exposure = np.asarray(lighting.exposure_bgr, np.float32)
        self.background = np.clip(self.tex.image_bgr * exposure, 0, 255).astype(np.uint8)
        self._rng = np.random.default_rng([seed, 78])

    def render(self, objects: Sequence[SceneObject]) -> NDArray[np.uint8]:
        img = self.background.copy()
        self.draw(img, objects)
        noise = self._rng.normal(0.0, self.light.noise_sigma, img.shape[:2] + (1,))
        return np.asarray(cv2.add(img, np.repeat(noise.astype(np.int16), 3, axis=2),
                                  dtype=cv2.CV_8U), np.uint8)

    def draw(self, img: NDArray[np.uint8], objects: Sequence[SceneObject]) -> None:
        """Draw the objects' upward faces into ``img`` (texture pixels), lowest first."""
        faces: list[tuple[float, NDArray[np.int32], tuple[float, ...]]] = []
        for obj in objects:
            faces.extend(self._faces(obj))
        for _, pts, col in sorted(faces, key=lambda f: f[0]):
            cv2.fillPoly(img, [pts], col, cv2.LINE_AA, 2)

    def draw_shadows(self, img: NDArray[np.uint8], objects: Sequence[SceneObject]) -> None:
        """Darken the ground under each object's cast shadow (its bounding box swept along
        the sun direction), by the lighting's shadow factor; call before :meth:`draw`."""
        sun = self.light.sun_dir
        if sun[2] <= 1e-3:
            return
        shift = -sun[:2] / sun[2]                      # ground offset per metre of height
        k = float(self.light.shadow_factor)
        for obj in objects:
            lo, hi = obj.mesh.face_quads.reshape(-1, 3).min(0), \
                obj.mesh.face_quads.reshape(-1, 3).max(0)
            c, s = np.cos(obj.yaw_rad), np.sin(obj.yaw_rad)
            R = np.array([[c, -s], [s, c]])
            fp = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
            fp = fp @ R.T + np.array([obj.x_m, obj.y_m])
            pts = np.vstack([fp, fp + shift * float(hi[2])])
            hull = cv2.convexHull(np.round(self.tex.top_view.to_top(pts) * 4)
                                  .astype(np.int32))
            x0, y0, w, h = cv2.boundingRect(hull // 4)
            x0, y0 = max(x0 - 1, 0), max(y0 - 1, 0)
            x1, y1 = min(x0 + w + 3, img.shape[1]), min(y0 + h + 3, img.shape[0])
            if x1 <= x0 or y1 <= y0:
                continue
            mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
            cv2.fillPoly(mask, [hull - np.array([x0 * 4, y0 * 4], np.int32)], 255,
                         cv2.LINE_AA, 2)
            a = mask.astype(np.float32)[..., None] * ((k - 1.0) / 255.0) + 1.0
            roi = img[y0:y1, x0:x1]
            roi[:] = np.clip(roi * a, 0, 255).astype(np.uint8)

    def _faces(self, obj: SceneObject) -> list[tuple[float, NDArray[np.int32],
                                                      tuple[float, ...]]]:
        mesh = obj.mesh
        c, s = np.cos(obj.yaw_rad), np.sin(obj.yaw_rad)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        T = np.array([obj.x_m, obj.y_m, 0.0])
        normals = mesh.face_normals @ R.T
        out = []
        for p in range(len(mesh.parts)):
            for f in range(5):
                n = normals[p, f]
                if n[2] <= 0.05:
                    continue
                quad = mesh.face_quads[p, f] @ R.T + T
                col = self._colour(obj, mesh.parts[p].role, n)
                out.append((float(quad[:, 2].mean()), self._px(quad), col))
                for d_i, d in enumerate(mesh.decals):
                    if (d.part, d.face) == (p, f):
                        dq = mesh.decal_quads[d_i] @ R.T + T
                        out.append((float(quad[:, 2].mean()) + 1e-3, self._px(dq),
                                    self._colour(obj, d.role, n)))
        return out

    def _px(self, quad: NDArray[np.float64]) -> NDArray[np.int32]:
        return np.round(self.tex.top_view.to_top(quad[:, :2]) * 4).astype(np.int32)

    def _colour(self, obj: SceneObject, role: str, n: NDArray[np.float64]) -> tuple[float, ...]:
        base = np.asarray(obj.appearance.colour(role), np.float64)
        col = base * float(self.light.shade(n)) * np.asarray(self.light.exposure_bgr)
        return tuple(float(v) for v in np.clip(col, 0, 255))
