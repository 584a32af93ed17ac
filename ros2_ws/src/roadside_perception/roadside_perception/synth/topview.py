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

from ..errors import ImageError
from .background import M0_PER_PX, TEX_PX
from .camera import Lighting
from .renderer import SceneObject
from .scene import GroundTexture, SceneConfig, ground_texture

__all__ = ["TopViewRenderer", "uav_texture", "coverage", "composite_polygons", "SUPERSAMPLE"]

#: sub-pixels per pixel and axis of the exact-coverage fill
SUPERSAMPLE = 4
_SHIFT = 4                                    # fractional bits of the fillPoly vertices


def uav_texture(cfg: SceneConfig) -> GroundTexture:
    """The finest ground texture level, which is also the UAV image (top_view transform)."""
    return ground_texture(cfg, M0_PER_PX, M0_PER_PX * TEX_PX / 2)


def _area2(p: NDArray[np.float64]) -> NDArray[np.float64]:
    """Twice the signed areas of polygons (..., n, 2)."""
    return np.sum(p[..., 0] * np.roll(p[..., 1], -1, axis=-1)
                  - np.roll(p[..., 0], -1, axis=-1) * p[..., 1], axis=-1)


def _inset(polys: NDArray[np.float64], d: float) -> tuple[NDArray[np.float64],
                                                          NDArray[np.bool_]]:
    """Convex polygons (F, n, 2) with every edge moved inwards by ``d * max(|n_x|, |n_y|)``
    (n its unit normal: by how much fillPoly's inclusive rule grows that edge, measured:
    0.50 sub-pixel for axis-parallel edges, 0.36 at 45 deg), and which of them are left (not
    seen edge-on, not thinner than the inset, no repeated corner)."""
    a0 = _area2(polys)
    e = np.roll(polys, -1, axis=1) - polys
    ln = np.linalg.norm(e, axis=2, keepdims=True)
    n = np.stack([-e[..., 1], e[..., 0]], axis=2) / np.maximum(ln, 1e-12)
    n *= np.sign(a0)[:, None, None]                                  # inward unit normals
    off = np.sum(n * polys, axis=2) + d * np.abs(n).max(axis=2)      # edge i: n_i . q = off_i
    n0, o0 = np.roll(n, 1, axis=1), np.roll(off, 1, axis=1)          # the edge before corner i
    det = n0[..., 0] * n[..., 1] - n0[..., 1] * n[..., 0]
    ok = np.abs(det) > 1e-6
    sd = np.where(ok, det, 1.0)
    q = np.stack([(o0 * n[..., 1] - off * n0[..., 1]) / sd,
                  (n0[..., 0] * off - n[..., 0] * o0) / sd], axis=2)
    q = np.where(ok[..., None], q, polys + n * (d * np.abs(n).max(axis=2, keepdims=True)))
    good = (np.abs(a0) > 1e-9) & (ln[..., 0].min(axis=1) > 1e-9) & (_area2(q) * a0 > 0)
    return q, good


def _canvas(polys: Sequence[NDArray[np.float64]], shape: tuple[int, ...]
            ) -> tuple[int, int, int, int] | None:
    """Pixel box (x0, y0, x1, y1) around the polygons, inside ``shape``; None if outside."""
    allp = np.vstack(polys)
    x0 = max(int(np.floor(allp[:, 0].min())) - 1, 0)
    y0 = max(int(np.floor(allp[:, 1].min())) - 1, 0)
    x1 = min(int(np.ceil(allp[:, 0].max())) + 2, shape[1])
    y1 = min(int(np.ceil(allp[:, 1].max())) + 2, shape[0])
    return None if x1 <= x0 or y1 <= y0 else (x0, y0, x1, y1)


def _fill_sub(canvas: NDArray[np.float32], polys: Sequence[NDArray[np.float64]], x0: int,
              y0: int, values: Sequence[tuple[float, ...]]) -> None:
    """Fill convex ``polys`` (pixel coordinates, integer = pixel centre) in order into the
    supersampled ``canvas`` whose pixel (0, 0) is the first sub-pixel of pixel (x0, y0).
    fillPoly also sets the sub-pixels its outline passes through (about half a sub-pixel
    more on every side), so outlines are moved inwards by that much first (:func:`_inset`);
    a polygon with a repeated corner (rare) is cleaned of it on its own."""
    S, scale = SUPERSAMPLE, float(1 << _SHIFT)
    by_n: dict[int, list[int]] = {}
    for i, p in enumerate(polys):
        by_n.setdefault(len(p), []).append(i)
    inset: dict[int, NDArray[np.float64] | None] = {}
    for idx in by_n.values():
        q, good = _inset((np.stack([polys[i] for i in idx]) - (x0, y0) + 0.5) * S - 0.5, 0.5)
        for k, i in enumerate(idx):
            inset[i] = q[k] if good[k] else None
    for i, p in enumerate(polys):
        q = inset[i]
        if q is None:                          # edge-on, too thin, or a repeated corner
            keep = np.any(np.abs(p - np.roll(p, 1, axis=0)) > 1e-9, axis=1)
            if keep.sum() < 3 or keep.all():
                continue
            qq, good = _inset(((p[keep] - (x0, y0) + 0.5) * S - 0.5)[None], 0.5)
            if not good[0]:
                continue
            q = qq[0]
        cv2.fillPoly(canvas, [np.round(q * scale).astype(np.int32)], values[i], cv2.LINE_8,
                     _SHIFT)


def coverage(poly: NDArray[np.float64], shape: tuple[int, ...]
             ) -> tuple[NDArray[np.float32] | None, tuple[int, int]]:
    """Fraction of each pixel covered by the convex polygon ``poly`` (n, 2) in pixel
    coordinates (integer = pixel centre): (coverage of the box, (x0, y0) of the box) or
    (None, (0, 0)) when it misses the image. Summed it equals the polygon's area (to the
    sub-pixel grid: mean error 0, each border pixel within 1/SUPERSAMPLE)."""
    box = _canvas([poly], shape)
    if box is None:
        return None, (0, 0)
    x0, y0, x1, y1 = box
    S = SUPERSAMPLE
    sub = np.zeros(((y1 - y0) * S, (x1 - x0) * S), np.float32)
    _fill_sub(sub, [np.asarray(poly, np.float64)], x0, y0, [(1.0,)])
    return cv2.resize(sub, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA), (x0, y0)


def composite_polygons(img: NDArray[np.uint8],
                       polys: Sequence[tuple[NDArray[np.float64], tuple[float, ...]]]) -> None:
    """Paint convex polygons (pixel coordinates, colour) into ``img`` in the given order as
    one layer of exact coverage: later polygons hide earlier ones sub-pixel by sub-pixel,
    and the layer is blended over ``img`` by its coverage (no seams where faces meet, no rim
    around the union)."""
    if not polys:
        return
    box = _canvas([p for p, _ in polys], img.shape)
    if box is None:
        return
    x0, y0, x1, y1 = box
    S, ch = SUPERSAMPLE, (img.shape[2] if img.ndim == 3 else 1)
    if ch > 3:
        raise ImageError(f"composite_polygons: image of {ch} channels; expected 1 or 3")
    # colour channels plus coverage in one canvas: one fill per polygon
    sub = np.zeros(((y1 - y0) * S, (x1 - x0) * S, ch + 1), np.float32)
    _fill_sub(sub, [np.asarray(p, np.float64) for p, _ in polys], x0, y0,
              [tuple(float(v) for v in c)[:ch] + (1.0,) for _, c in polys])
    size = (x1 - x0, y1 - y0)
    down = cv2.resize(sub, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0],
                                                                         ch + 1)
    roi = img[y0:y1, x0:x1]
    out = (roi.reshape(size[1], size[0], ch).astype(np.float32) * (1.0 - down[..., ch:])
           + down[..., :ch])
    roi[:] = np.clip(out + 0.5, 0, 255).astype(np.uint8).reshape(roi.shape)


class TopViewRenderer:
    """Draws nadir frames over the UAV texture."""

    def __init__(self, cfg: SceneConfig, lighting: Lighting, seed: int = 0,
                 half_extent_m: float | None = None, m_per_px: float = M0_PER_PX) -> None:
        """``half_extent_m``: cover [-h, h]^2 at ``m_per_px`` (default the finest texture
        scale) instead of the standard UAV image (the hover video needs a margin around its
        nominal view, and draws at the drone's ground resolution)."""
        self.tex = uav_texture(cfg) if half_extent_m is None else \
            ground_texture(cfg, float(m_per_px), float(half_extent_m))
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
        """Draw the objects' upward faces into ``img`` (texture pixels) with exact coverage:
        each object is composited once (its faces lowest first at :data:`SUPERSAMPLE` x the
        resolution, then area-averaged), so its footprint covers exactly the ground area of
        its box, no rim; objects in the order of their highest face (a crown over a car)."""
        per_obj = [sorted(self._faces(obj), key=lambda f: f[0]) for obj in objects]
        for faces in sorted((f for f in per_obj if f), key=lambda f: f[-1][0]):
            composite_polygons(img, [(pts, col) for _, pts, col in faces])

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
            px = self.tex.top_view.to_top(pts)
            hull = px[cv2.convexHull(px.astype(np.float32), returnPoints=False).ravel()]
            cov, (x0, y0) = coverage(hull, img.shape[:2])
            if cov is None:
                continue
            a = cov[..., None] * (k - 1.0) + 1.0
            roi = img[y0:y0 + cov.shape[0], x0:x0 + cov.shape[1]]
            roi[:] = np.clip(roi * a + 0.5, 0, 255).astype(np.uint8)

    def _faces(self, obj: SceneObject) -> list[tuple[float, NDArray[np.float64],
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
                if n[2] <= 1e-6:             # vertical or facing down: no area from above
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

    def _px(self, quad: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.tex.top_view.to_top(quad[:, :2])

    def _colour(self, obj: SceneObject, role: str, n: NDArray[np.float64]) -> tuple[float, ...]:
        base = np.asarray(obj.appearance.colour(role), np.float64)
        col = base * float(self.light.shade(n)) * np.asarray(self.light.exposure_bgr)
        return tuple(float(v) for v in np.clip(col, 0, 255))
