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

    def __init__(self, cfg: SceneConfig, lighting: Lighting, seed: int = 0) -> None:
        self.tex = uav_texture(cfg)
        self.light = lighting
        exposure = np.asarray(lighting.exposure_bgr, np.float32)
        self.background = np.clip(self.tex.image_bgr * exposure, 0, 255).astype(np.uint8)
        self._rng = np.random.default_rng([seed, 78])

    def render(self, objects: Sequence[SceneObject]) -> NDArray[np.uint8]:
        img = self.background.copy()
        faces: list[tuple[float, NDArray[np.int32], tuple[float, ...]]] = []
        for obj in objects:
            faces.extend(self._faces(obj))
        for _, pts, col in sorted(faces, key=lambda f: f[0]):
            cv2.fillPoly(img, [pts], col, cv2.LINE_AA, 2)
        noise = self._rng.normal(0.0, self.light.noise_sigma, img.shape[:2] + (1,))
        return np.asarray(cv2.add(img, np.repeat(noise.astype(np.int16), 3, axis=2),
                                  dtype=cv2.CV_8U), np.uint8)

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
