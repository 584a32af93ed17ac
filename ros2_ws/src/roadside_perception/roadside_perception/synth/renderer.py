"""Roadside frames: static background + depth-ordered shaded 3-D objects, and visibility truth.

Per frame only the objects are drawn (the background is composed once per run, see
``background``): every object (vehicle, pedestrian, prop) is a :class:`SceneObject`: a
:class:`~rp.synth.vehicles.Mesh` at a ground pose. Projection goes through
``CameraPose.world_to_cam`` and ``CameraModel.project`` (distortion included; polygon edges are
subdivided so they bend under distortion).

Painter's algorithm: objects far to near by the distance from the camera centre to their
centre; inside an object, parts by layer, then by their distance along the object's axis from
the camera; back faces culled (each part is convex, so its visible faces never overlap).
Faces touching the near plane (z_cam < ``NEAR_M``) are skipped.

Visibility truth comes from the same painter order: an id image receives each object's part
silhouettes (convex hulls of the projected parts) with its ``object_id``; an object's full
silhouette is drawn alone into a mask; ``visible_fraction = (id image == id) pixels /
silhouette pixels``, both counted inside the image (truncation by the image border is not
occlusion; 0 when no silhouette pixel is inside the image).

Ids: 1..99 truth vehicles, 100..254 props and distractors, 0 background.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from ..geometry import CameraModel, CameraPose, image_border_px
from .background import compose, ground_map
from .camera import Lighting, Look
from .scene import SceneConfig, curb_distance_m, road_of
from .vehicles import FIXED_COLOURS, Appearance, Mesh, pole_mesh, tree_mesh

__all__ = ["SceneObject", "RenderResult", "RoadsideRenderer", "NEAR_M", "default_props"]

Array = NDArray[np.float64]
NEAR_M = 0.3
SHIFT = 4
SCALE = float(1 << SHIFT)
GLASS_SKY = np.array([70.0, 60.0, 50.0])


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One object at a ground pose (yaw as in DESIGN.md)."""

    object_id: int
    mesh: Mesh
    appearance: Appearance
    x_m: float
    y_m: float
    yaw_rad: float
    casts_shadow: bool = True

    def __post_init__(self) -> None:
        if not 1 <= self.object_id <= 254:
            raise ConfigError(f"SceneObject.object_id {self.object_id!r}; expected 1..254")


@dataclass(frozen=True, eq=False)
class RenderResult:
    """A frame: ``image_bgr`` (H, W, 3) uint8, ``id_image`` (H, W) uint8 and per truth object
    id the silhouette and visible pixel counts."""

    image_bgr: NDArray[np.uint8]
    id_image: NDArray[np.uint8]
    silhouette_px: dict[int, int]
    visible_px: dict[int, int]

    def visible_fraction(self, object_id: int) -> float:
        full = self.silhouette_px.get(object_id, 0)
        return self.visible_px.get(object_id, 0) / full if full else 0.0


@functools.lru_cache(maxsize=64)
def _decals_by_face(mesh: Mesh) -> dict[tuple[int, int], list[int]]:
    out: dict[tuple[int, int], list[int]] = {}
    for k, d in enumerate(mesh.decals):
        out.setdefault((d.part, d.face), []).append(k)
    return out


class _Placed:
    """An object's geometry in F for one frame, and its clipped projected polygons."""

    def __init__(self, obj: SceneObject, n_sub: int, cam_c: Array) -> None:
        c, s = np.cos(obj.yaw_rad), np.sin(obj.yaw_rad)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        T = np.array([obj.x_m, obj.y_m, 0.0])
        faces, decals = obj.mesh.outlines(n_sub)
        self.obj = obj
        self.faces_w = faces @ R.T + T                                   # (P, 5, M, 3)
        self.decals_w = decals @ R.T + T                                 # (D, M, 3)
        self.normals = obj.mesh.face_normals @ R.T                       # (P, 5, 3)
        self.facing = np.einsum("pfk,pfk->pf", self.normals,
                                cam_c - (obj.mesh.face_centres @ R.T + T)) > 0
        local_cam = (cam_c - T) @ R
        lo, hi = obj.mesh.x_range[:, 0], obj.mesh.x_range[:, 1]
        along = np.maximum(np.maximum(lo - local_cam[0], local_cam[0] - hi), 0.0)
        layers = np.array([p.layer for p in obj.mesh.parts])
        self.order = np.lexsort((-along, layers))
        centre = T + np.array([0.0, 0.0, obj.mesh.height_m / 2])
        self.distance = float(np.linalg.norm(centre - cam_c))
        # filled by RoadsideRenderer._project: per part, per face / decal, (K, 2) raw pixels
        self.face_uv: list[list[Array | None]] = []
        self.decal_uv: list[Array | None] = []

    def points(self) -> Array:
        return np.concatenate([self.faces_w.reshape(-1, 3), self.decals_w.reshape(-1, 3)])

    def part_points(self, part: int) -> Array | None:
        """All projected points of a part's faces (for its silhouette hull), None if unseen."""
        polys = [q for q in self.face_uv[part] if q is not None]
        return np.concatenate(polys) if polys else None


def _fixed(uv: Array) -> NDArray[np.int32]:
    return np.round(uv * SCALE).astype(np.int32)


def _clip(poly: Array, tx: float, ty: float) -> Array:
    """Sutherland-Hodgman: a convex polygon (K, 3) in the camera frame clipped to the frustum
    z >= NEAR_M, |x| <= tx z, |y| <= ty z."""
    planes = ((0.0, 0.0, 1.0, -NEAR_M), (-1.0, 0.0, tx, 0.0), (1.0, 0.0, tx, 0.0),
              (0.0, -1.0, ty, 0.0), (0.0, 1.0, ty, 0.0))
    for a, b, c, d in planes:
        if len(poly) == 0:
            break
        f = poly @ np.array([a, b, c]) + d
        if np.all(f >= 0):
            continue
        out = []
        for i in range(len(poly)):
            j = (i + 1) % len(poly)
            if f[i] >= 0:
                out.append(poly[i])
            if (f[i] >= 0) != (f[j] >= 0):
                t = f[i] / (f[i] - f[j])
                out.append(poly[i] + t * (poly[j] - poly[i]))
        poly = np.array(out).reshape(-1, 3)
    return poly


class RoadsideRenderer:
    """Renders frames of one run (fixed camera, scene, lighting and static props)."""

    def __init__(self, camera: CameraModel, pose: CameraPose, scene: SceneConfig,
                 lighting: Lighting, *, n_sub: int = 1, props: Sequence[SceneObject] = (),
                 seed: int = 0, look: Look | None = None) -> None:
        self.camera, self.pose, self.light, self.n_sub = camera, pose, lighting, int(n_sub)
        self.props = tuple(props)
        h, w = camera.height, camera.width
        rays = camera.rays(image_border_px(w, h, 25))
        self._tx = float(np.max(np.abs(rays[:, 0] / rays[:, 2]))) * 1.15 + 0.02
        self._ty = float(np.max(np.abs(rays[:, 1] / rays[:, 2]))) * 1.15 + 0.02
        rng = np.random.default_rng([seed, 77])
        bg = compose(ground_map(camera, pose, scene), lighting, rng, look)
        for p in self.props:
            self._shadow(bg, p)
        self.background = bg
        self.background.setflags(write=False)
        pad = 16
        bank = rng.normal(0.0, lighting.noise_sigma, (h + pad, w + pad, 3))
        self._noise = np.round(bank).astype(np.int16)
        self._pad = pad
        self._id = np.zeros((h, w), np.uint8)
        self._exposure = np.asarray(lighting.exposure_bgr)

    # ------------------------------------------------------------------------- public
    def render(self, objects: Sequence[SceneObject], rng: np.random.Generator | None = None,
               *, sensor: bool = True) -> RenderResult:
        """Draw ``objects`` (and the static props) over the background.

        ``rng`` drives the per-frame sensor noise offset; ``sensor=False`` returns the clean
        image (no blur/noise), e.g. for tests.
        """
        img = self.background.copy()
        cam_c = self.pose.position_m
        placed = [_Placed(o, self.n_sub, cam_c) for o in (*self.props, *objects)]
        self._project(placed)
        for p in placed[len(self.props):]:
            if p.obj.casts_shadow:
                self._shadow(img, p.obj)
        self._id.fill(0)
        for p in sorted(placed, key=lambda q: -q.distance):
            self._draw(img, p)
        sil, vis = self._visibility(placed[len(self.props):])
        if sensor:
            img = self._sensor(img, rng or np.random.default_rng(0))
        return RenderResult(img, self._id.copy(), sil, vis)

    def in_image(self, xy_m: Array) -> NDArray[np.bool_]:
        """bool (N,): ground points (N, 2) whose projection lies inside the image."""
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        cam = self.pose.world_to_cam(np.column_stack([xy, np.zeros(len(xy))]))
        z = cam[:, 2]
        ok = (z >= NEAR_M) & (np.abs(cam[:, 0]) <= self._tx * z) \
            & (np.abs(cam[:, 1]) <= self._ty * z)
        out = np.zeros(len(xy), bool)
        if np.any(ok):
            uv = self.camera.project(cam[ok])
            out[ok] = (uv[:, 0] >= -0.5) & (uv[:, 0] <= self.camera.width - 0.5) \
                & (uv[:, 1] >= -0.5) & (uv[:, 1] <= self.camera.height - 0.5)
        return out

    # ----------------------------------------------------------------------- internals
    def _project(self, placed: Sequence[_Placed]) -> None:
        pts = [p.points() for p in placed]
        cam = self.pose.world_to_cam(np.concatenate(pts) if pts else np.zeros((0, 3)))
        z = cam[:, 2]
        inside = (z >= NEAR_M) & (np.abs(cam[:, 0]) <= self._tx * z) \
            & (np.abs(cam[:, 1]) <= self._ty * z)
        uv = np.full((len(cam), 2), np.nan)
        if np.any(inside):
            uv[inside] = self.camera.project(cam[inside])
        k = 0
        for p, a in zip(placed, pts, strict=True):
            n = len(a)
            self._split(p, cam[k:k + n], uv[k:k + n], inside[k:k + n])
            k += n

    def _poly(self, cam: Array, uv: Array, inside: NDArray[np.bool_]) -> Array | None:
        if inside.all():
            return uv
        if not inside.any() and np.all(cam[:, 2] < NEAR_M):
            return None
        q = _clip(cam, self._tx, self._ty)
        return self.camera.project(q) if len(q) >= 3 else None

    def _split(self, p: _Placed, cam: Array, uv: Array, inside: NDArray[np.bool_]) -> None:
        P, _, M = p.faces_w.shape[:3]
        nf = P * 5 * M
        cf, uf, inf = (a[:nf].reshape((P, 5, M) + a.shape[1:]) for a in (cam, uv, inside))
        p.face_uv = [[self._poly(cf[i, f], uf[i, f], inf[i, f]) for f in range(5)]
                     for i in range(P)]
        D = p.decals_w.shape[0]
        cd, ud, ind = (a[nf:].reshape((D, M) + a.shape[1:]) for a in (cam, uv, inside))
        p.decal_uv = [self._poly(cd[i], ud[i], ind[i]) for i in range(D)]

    def _colour(self, app: Appearance, role: str, normal: Array) -> tuple[float, ...]:
        base = np.asarray(app.colour(role), dtype=np.float64)
        f = float(self.light.shade(normal))
        if role == "glass":
            col = base * f + GLASS_SKY * (0.3 + 0.7 * max(normal[2], 0.0))
        elif role in ("headlight", "taillight"):
            col = base * max(f, 0.9)
        else:
            col = base * f
        return tuple(float(c) for c in np.clip(col * self._exposure, 0, 255))

    def _draw(self, img: NDArray[np.uint8], p: _Placed) -> None:
        mesh, app = p.obj.mesh, p.obj.appearance
        decals = _decals_by_face(mesh)
        for part in p.order:
            allp = p.part_points(part)
            if allp is None:
                continue
            hull = cv2.convexHull(_fixed(allp))
            cv2.fillConvexPoly(self._id, hull, p.obj.object_id, cv2.LINE_8, SHIFT)
            role = mesh.parts[part].role
            for f in np.flatnonzero(p.facing[part]):
                uv = p.face_uv[part][f]
                if uv is None:
                    continue
                col = self._colour(app, role, p.normals[part, f])
                cv2.fillPoly(img, [_fixed(uv)], col, cv2.LINE_AA, SHIFT)
                for k in decals.get((int(part), int(f)), ()):
                    duv = p.decal_uv[k]
                    if duv is not None:
                        dcol = self._colour(app, mesh.decals[k].role, p.normals[part, f])
                        cv2.fillPoly(img, [_fixed(duv)], dcol, cv2.LINE_AA, SHIFT)

    def _shadow(self, img: NDArray[np.uint8], obj: SceneObject) -> None:
        sun = self.light.sun_dir
        c, s = np.cos(obj.yaw_rad), np.sin(obj.yaw_rad)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        pts = obj.mesh.corners.reshape(-1, 3) @ R.T + np.array([obj.x_m, obj.y_m, 0.0])
        ground = pts[:, :2] - pts[:, 2:3] * (sun[:2] / max(sun[2], 0.2))
        hull = cv2.convexHull(ground.astype(np.float32)).reshape(-1, 2).astype(np.float64)
        n = max(self.n_sub, 1)
        t = (np.arange(n) / n)[:, None]
        poly = np.concatenate([hull[i] * (1 - t) + hull[(i + 1) % len(hull)] * t
                               for i in range(len(hull))])
        cam = _clip(self.pose.world_to_cam(np.column_stack([poly, np.zeros(len(poly))])),
                    self._tx, self._ty)
        if len(cam) < 3:
            return
        uv = self.camera.project(cam)
        lo = np.floor(np.maximum(uv.min(axis=0), 0)).astype(int)
        hi = np.ceil(np.minimum(uv.max(axis=0) + 1, [img.shape[1], img.shape[0]])).astype(int)
        if np.any(hi <= lo):
            return
        mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
        cv2.fillPoly(mask, [_fixed(uv - lo)], 255, cv2.LINE_AA, SHIFT)
        roi = img[lo[1]:hi[1], lo[0]:hi[0]]
        k = (1.0 - self.light.shadow_factor) / 255.0
        gain = 1.0 - mask.astype(np.float32) * np.float32(k)
        roi[:] = np.clip(roi * gain[..., None], 0, 255).astype(np.uint8)

    def _visibility(self, placed: Sequence[_Placed]) -> tuple[dict[int, int], dict[int, int]]:
        h, w = self._id.shape
        sil: dict[int, int] = {}
        vis: dict[int, int] = {}
        for p in placed:           # every moving object: vehicles, pedestrians, cyclists
            oid = p.obj.object_id
            pts = [p.part_points(k) for k in range(len(p.face_uv))]
            hulls = [_fixed(q) for q in pts if q is not None]
            sil[oid], vis[oid] = 0, 0
            if not hulls:
                continue
            allp = np.concatenate(hulls) / SCALE
            lo = np.floor(np.maximum(allp.min(axis=0), 0)).astype(int)
            hi = np.ceil(np.minimum(allp.max(axis=0) + 1, [w, h])).astype(int)
            if np.any(hi <= lo):
                continue
            mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
            off = (lo * SCALE).astype(np.int32)
            for hp in hulls:
                cv2.fillConvexPoly(mask, cv2.convexHull(hp - off), 1, cv2.LINE_8, SHIFT)
            sil[oid] = int(np.count_nonzero(mask))
            vis[oid] = int(np.count_nonzero(self._id[lo[1]:hi[1], lo[0]:hi[0]] == oid))
        return sil, vis

    def _sensor(self, img: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
        if self.light.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (3, 3), self.light.blur_sigma_px)
        dy, dx = (int(v) for v in rng.integers(0, self._pad, 2))
        h, w = img.shape[:2]
        noise = self._noise[dy:dy + h, dx:dx + w]
        return np.asarray(cv2.add(img, noise, dtype=cv2.CV_8U), np.uint8)


def default_props(cfg: SceneConfig, camera_xy_m: Sequence[float] = (-16.0, -14.0)
                  ) -> tuple[SceneObject, ...]:
    """Signal poles at the corners (not at the camera's corner) and a few trees (ids 100+);
    on other layouts the poles stand at the corners between the legs that exist and trees
    closer than 4 m to the road are left out."""
    app = Appearance(dict(FIXED_COLOURS))
    r = cfg.curb_radius_m
    out: list[SceneObject] = []
    if cfg.is_standard_layout:
        corner = cfg.half_width_m + r - (r - 0.6) / np.sqrt(2.0)
        cx, cy = np.sign(camera_xy_m[0]), np.sign(camera_xy_m[1])
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                if (sx, sy) == (cx, cy):
                    continue
                yaw = float(np.arctan2(-sy, -sx))          # signal head faces the centre
                out.append(SceneObject(100 + len(out), pole_mesh(), app, sx * corner,
                                       sy * corner, yaw))
    else:
        off = r - (r - 0.6) / np.sqrt(2.0)
        ns = road_of(cfg, "N")
        n_ew, n_ns = np.array([0.0, 1.0]), np.array([np.sin(ns.axis_rad), -np.cos(ns.axis_rad)])
        cam = np.asarray(camera_xy_m[:2], dtype=np.float64)
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                p = np.linalg.solve(np.stack([n_ns, n_ew]),
                                    [sx * (ns.half_width_m + off), sy * (cfg.half_width_m + off)])
                if np.hypot(*(p - cam)) < 6.0 or curb_distance_m(cfg, p[0], p[1]) < 0.3:
                    continue
                yaw = float(np.arctan2(-p[1], -p[0]))
                out.append(SceneObject(100 + len(out), pole_mesh(), app, float(p[0]),
                                       float(p[1]), yaw))
    for k, (x, y, hgt) in enumerate(((20.0, 18.0, 7.5), (29.0, 25.0, 9.0), (-22.0, 19.0, 8.0),
                                     (-31.0, 27.0, 6.5), (23.0, -20.0, 8.5),
                                     (31.0, -27.0, 7.0))):
        if not cfg.is_standard_layout and curb_distance_m(cfg, x, y) < 4.0:
            continue
        out.append(SceneObject(110 + k, tree_mesh(hgt, 0.45 * hgt), app, x, y, 0.3 * k))
    return tuple(out)
