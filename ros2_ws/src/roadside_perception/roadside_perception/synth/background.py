"""Static roadside background: the ground texture seen through the camera, sky, tree line.

Every raw image pixel's viewing ray (``CameraModel.rays``, so pinhole and fisheye alike, with
distortion) is intersected with the ground plane z = 0; the hit point's top-view pixel in a
texture level is the ``cv2.remap`` source. Levels form a pyramid (``M0_PER_PX`` * 2^k metres
per pixel, each ``TEX_PX`` pixels across, so coarser levels reach further); each image pixel
samples the finest level whose texel is at least its own ground footprint (no aliasing).
Beyond ``TREE_RANGE_M`` (or above the horizon below the tree tops) a tree line is drawn, above
it a sky gradient; distant ground fades into haze.

The lighting-independent parts are cached per (camera, pose, scene); :func:`compose` applies
a run's :class:`~rp.synth.camera.Lighting` (cheap, once per run).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ..geometry import CameraModel, CameraPose
from .camera import Lighting, Look
from .scene import SceneConfig, ground_texture

__all__ = ["GroundMap", "ground_map", "compose", "M0_PER_PX", "TEX_PX"]

F32 = NDArray[np.float32]
M0_PER_PX = 0.05
TEX_PX = 1600
N_LEVELS = 6
SS = 2                  # supersampling factor of the background
TREE_RANGE_M = 420.0
HAZE_M = 700.0
HAZE_BGR = np.array([205.0, 198.0, 190.0], np.float32)
ZENITH_BGR = np.array([205.0, 150.0, 95.0], np.float32)
TREE_BGR = np.array([48.0, 82.0, 58.0], np.float32)


@dataclass(frozen=True, eq=False)
class GroundMap:
    """Per-pixel background layers of one camera, (H, W[, 3]) float32 unless noted."""

    ground_bgr: F32        # remapped texture (0 where no ground)
    ground_weight: F32     # 1 = ground visible (before haze), 0 = tree line / sky
    haze: F32              # haze weight of the ground
    tree_weight: F32       # tree line coverage
    sky_bgr: F32           # sky gradient
    ground_xy_m: F32       # (H, W, 2) ground hit point (NaN above the horizon)


def _pixel_grid(w: int, h: int) -> NDArray[np.float64]:
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.column_stack([u.ravel(), v.ravel()])


def _ground_hits(camera: CameraModel, pose: CameraPose) -> tuple[NDArray[np.float64], ...]:
    d = camera.rays(_pixel_grid(camera.width, camera.height)) @ pose.R_world_cam.T
    c = pose.position_m
    down = d[:, 2] < -1e-6
    t = np.where(down, -c[2] / np.where(down, d[:, 2], -1.0), np.nan)
    xy = c[:2] + t[:, None] * d[:, :2]
    rng = t * np.hypot(d[:, 0], d[:, 1])
    return d, xy, rng


def _footprint(xy: NDArray[np.float64], h: int, w: int) -> NDArray[np.float64]:
    g = xy.reshape(h, w, 2)
    du = np.linalg.norm(np.diff(g, axis=1, append=g[:, -1:] * 2 - g[:, -2:-1]), axis=2)
    dv = np.linalg.norm(np.diff(g, axis=0, append=g[-1:] * 2 - g[-2:-1]), axis=2)
    return np.maximum(du, dv).ravel()


def _levels(fp: NDArray[np.float64], xy: NDArray[np.float64]) -> NDArray[np.int64]:
    """Texture level per pixel (-1: none), the finest level with texel >= footprint (capped at
    the coarsest) that contains the point."""
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.ceil(np.log2(np.maximum(fp, 1e-9) / M0_PER_PX))
    k = np.where(np.isfinite(k), np.clip(k, 0, N_LEVELS - 1), N_LEVELS).astype(np.int64)
    reach = np.max(np.abs(xy), axis=1)
    for _ in range(N_LEVELS):
        half = M0_PER_PX * 2.0 ** k * TEX_PX / 2 - 2 * M0_PER_PX * 2.0 ** k
        with np.errstate(invalid="ignore"):
            k = np.where(reach > half, k + 1, k)
    return np.where((k < N_LEVELS) & np.isfinite(reach), k, -1)


def _sample(cfg: SceneConfig, xy: NDArray[np.float64], level: NDArray[np.int64],
            h: int, w: int) -> F32:
    out = np.empty((h * w, 3), np.float32)
    out[:] = HAZE_BGR
    for k in np.unique(level[level >= 0]):
        sel = level == k
        m = M0_PER_PX * 2.0 ** int(k)
        tex = ground_texture(cfg, m, m * TEX_PX / 2)
        uv = tex.top_view.to_top(xy[sel]).astype(np.float32)
        n = len(uv)
        uv = np.concatenate([uv, np.zeros((-n % 1024, 2), np.float32)]).reshape(-1, 1024, 2)
        got = cv2.remap(tex.image_bgr, uv[..., 0], uv[..., 1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        out[sel] = got.reshape(-1, 3)[:n]
    return out.reshape(h, w, 3)


def _treeline(d: NDArray[np.float64], cam_z: float, seed: int) -> NDArray[np.float64]:
    """Elevation angle (rad) of the tree tops in the direction of each ray."""
    az = np.arctan2(d[:, 1], d[:, 0])
    rng = np.random.default_rng([seed, 5])
    k = np.arange(1, 9)
    amp, ph = rng.uniform(0.5, 3.0, len(k)) / k, rng.uniform(0, 2 * np.pi, len(k))
    height = 14.0 + np.sum(amp[:, None] * np.sin(k[:, None] * 7 * az[None] + ph[:, None]),
                           axis=0)
    return np.arctan2(height - cam_z, TREE_RANGE_M)


_CACHE: dict[bytes, GroundMap] = {}


def _supersampled(camera: CameraModel) -> CameraModel:
    """The same camera at SS times the resolution (pixel centres stay consistent)."""
    K = camera.K.copy()
    K[:2] *= SS
    K[:2, 2] += (SS - 1) / 2.0
    return CameraModel(camera.kind, camera.width * SS, camera.height * SS, K, camera.dist)


def _build(camera: CameraModel, pose: CameraPose, cfg: SceneConfig) -> GroundMap:
    hi = _build_at(_supersampled(camera), pose, cfg)
    h, w = camera.height, camera.width

    def down(a: F32) -> F32:
        return np.asarray(cv2.resize(a, (w, h), interpolation=cv2.INTER_AREA), np.float32)

    g = hi.ground_xy_m.reshape(h, SS, w, SS, 2).mean(axis=(1, 3))
    return GroundMap(down(hi.ground_bgr), down(hi.ground_weight), down(hi.haze),
                     down(hi.tree_weight), down(hi.sky_bgr), g.astype(np.float32))


def _build_at(camera: CameraModel, pose: CameraPose, cfg: SceneConfig) -> GroundMap:
    h, w = camera.height, camera.width
    d, xy, rng = _ground_hits(camera, pose)
    level = _levels(_footprint(xy, h, w), xy)
    near = np.isfinite(rng) & (rng < TREE_RANGE_M)
    level = np.where(near, level, -1)
    ground = _sample(cfg, np.nan_to_num(xy), level, h, w)
    elev = np.arcsin(np.clip(d[:, 2], -1, 1))
    trees = (~near) & (elev < _treeline(d, pose.position_m[2], cfg.texture_seed))
    t_haze = np.where(near, rng, TREE_RANGE_M)
    haze = (1.0 - np.exp(-np.nan_to_num(t_haze, nan=TREE_RANGE_M) / HAZE_M))
    s = np.clip(elev, 0, None) / (np.pi / 2)
    sky = HAZE_BGR[None] * (1 - s[:, None] ** 0.45) + ZENITH_BGR[None] * s[:, None] ** 0.45
    gw = near.astype(np.float32)
    return GroundMap(ground, gw.reshape(h, w), haze.astype(np.float32).reshape(h, w),
                     trees.astype(np.float32).reshape(h, w),
                     sky.astype(np.float32).reshape(h, w, 3),
                     np.where(near[:, None], xy, np.nan).astype(np.float32).reshape(h, w, 2))


def ground_map(camera: CameraModel, pose: CameraPose, cfg: SceneConfig) -> GroundMap:
    """Background layers for this camera (cached per camera/pose/scene)."""
    key = b"".join(np.ascontiguousarray(a, dtype=np.float64).tobytes() for a in
                   (camera.K, camera.dist, pose.R_world_cam, pose.position_m,
                    [camera.width, camera.height, camera.kind == "fisheye"]))
    key += repr(cfg).encode()
    if key not in _CACHE:
        if len(_CACHE) >= 4:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = _build(camera, pose, cfg)
    return _CACHE[key]


def compose(gm: GroundMap, light: Lighting, rng: np.random.Generator,
            look: Look | None = None) -> NDArray[np.uint8]:
    """The run's background image (H, W, 3) uint8: lit ground, haze, trees, sky.

    ``look`` (randomised look only) scales the haze's optical depth and tints the ground."""
    exposure = np.asarray(light.exposure_bgr, np.float32)
    hz = gm.haze[..., None]
    ground_bgr = gm.ground_bgr
    if look is not None:
        hz = 1.0 - (1.0 - hz) ** np.float32(look.haze_gain)
        ground_bgr = ground_bgr * np.asarray(look.ground_gain_bgr, np.float32)
    ground = ground_bgr * (1 - hz) + HAZE_BGR * hz
    tree_tex = 1.0 + 0.12 * rng.standard_normal(gm.tree_weight.shape).astype(np.float32)
    trees = TREE_BGR * tree_tex[..., None] * 0.6 + HAZE_BGR * 0.4
    gw, tw = gm.ground_weight[..., None], gm.tree_weight[..., None]
    img = ground * gw + (1 - gw) * (trees * tw + gm.sky_bgr * (1 - tw))
    return np.clip(img * exposure, 0, 255).astype(np.uint8)
