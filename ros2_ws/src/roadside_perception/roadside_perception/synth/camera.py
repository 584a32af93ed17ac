"""The synthetic roadside camera (lamppost at a corner) and the per-run lighting.

Conventions: the camera is a :class:`rp.geometry.CameraModel` + :class:`rp.geometry.CameraPose`
(OpenCV camera frame, pose in F); ``hfov_deg`` is the horizontal field of view of the ideal
lens (pinhole: tan model; fisheye: equidistant, r = f * theta, with ``dist_fisheye``; the
``synth --fisheye`` command sets all four cv2.fisheye coefficients to zero, the pure equidistant
lens of real fisheye cameras; the default here stays as it was, since ``run.json`` records the
whole config of every run). Lighting directions are in F:
the sun at ``sun_azimuth_rad`` (from +x, counter-clockwise) and ``sun_elevation_rad`` above
the horizon. Colours are BGR.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from ..geometry import CameraModel, CameraPose

__all__ = ["CameraConfig", "Lighting", "Look", "TEXTURE_POOL"]

#: ground-texture seeds of the randomised look (never the standard site's seed 7)
TEXTURE_POOL = (11, 23, 31, 47)


@dataclass(frozen=True)
class CameraConfig:
    """Roadside camera: a lamppost at the south-west corner looking north-east by default."""

    width: int = 640
    height: int = 480
    position_m: tuple[float, float, float] = (-16.0, -14.0, 8.0)
    look_at_m: tuple[float, float, float] = (3.0, 3.0, 0.0)
    hfov_deg: float = 75.0
    fisheye: bool = False
    fisheye_hfov_deg: float = 130.0
    fisheye_look_at_m: tuple[float, float, float] = (-2.0, -2.0, 0.0)
    dist_pinhole: tuple[float, ...] = (-0.05, 0.01, 0.0, 0.0, 0.0)
    dist_fisheye: tuple[float, float, float, float] = (0.02, -0.006, 0.001, 0.0)
    # a calibrated camera (site twin): these replace the hfov / look-at model when given
    K: tuple[tuple[float, float, float], ...] | None = None
    R_world_cam: tuple[tuple[float, float, float], ...] | None = None

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise ConfigError(f"CameraConfig: image size {self.width!r}x{self.height!r}; "
                              f"expected 16..8192 pixels per side")
        if not 5.0 <= self.position_m[2] <= 30.0:
            raise ConfigError(f"CameraConfig.position_m: height {self.position_m[2]!r} m; "
                              f"expected 5..30 m (a lamppost)")
        if not 10.0 <= self.hfov_deg <= 120.0 or not 60.0 <= self.fisheye_hfov_deg <= 170.0:
            raise ConfigError(f"CameraConfig: hfov_deg={self.hfov_deg!r} (10..120), "
                              f"fisheye_hfov_deg={self.fisheye_hfov_deg!r} (60..170)")

    def model(self) -> CameraModel:
        """Intrinsics; the principal point is the image centre (pixel centres at integers),
        or the given ``K``."""
        if self.K is not None:
            dist = self.dist_fisheye if self.fisheye else self.dist_pinhole
            return CameraModel("fisheye" if self.fisheye else "pinhole", self.width,
                               self.height, np.array(self.K, dtype=np.float64),
                               np.array(dist, dtype=np.float64))
        cx, cy = (self.width - 1) / 2.0, (self.height - 1) / 2.0
        if self.fisheye:
            f = (self.width / 2.0) / np.radians(self.fisheye_hfov_deg / 2.0)
            dist: tuple[float, ...] = self.dist_fisheye
        else:
            f = (self.width / 2.0) / np.tan(np.radians(self.hfov_deg / 2.0))
            dist = self.dist_pinhole
        K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
        return CameraModel("fisheye" if self.fisheye else "pinhole", self.width, self.height,
                           K, np.array(dist, dtype=np.float64))

    def pose(self) -> CameraPose:
        if self.R_world_cam is not None:
            return CameraPose(np.array(self.R_world_cam, dtype=np.float64),
                              np.array(self.position_m, dtype=np.float64))
        target = self.fisheye_look_at_m if self.fisheye else self.look_at_m
        return CameraPose.from_look_at(self.position_m, target)

    @property
    def edge_subdivisions(self) -> int:
        """Points per polygon edge when projecting 3-D faces (curved edges under distortion)."""
        if self.fisheye:
            return 4
        return 2 if any(self.dist_pinhole) else 1


@dataclass(frozen=True)
class Lighting:
    """Sun, ambient light, exposure and sensor noise of one run."""

    sun_azimuth_rad: float = 2.2
    sun_elevation_rad: float = 0.8
    ambient: float = 0.55
    diffuse: float = 0.6
    exposure_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    noise_sigma: float = 2.0          # grey levels, Gaussian, per pixel and channel
    blur_sigma_px: float = 0.6

    @staticmethod
    def sample(rng: np.random.Generator) -> Lighting:
        """A plausible daylight variation (runs of one experiment day)."""
        wb = rng.normal(0.0, 0.03, 3)
        gain = rng.uniform(0.88, 1.1)
        return Lighting(float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(0.45, 1.2)),
                        float(rng.uniform(0.45, 0.62)), float(rng.uniform(0.45, 0.7)),
                        tuple(float(gain * (1 + w)) for w in wb),  # type: ignore[arg-type]
                        float(rng.uniform(1.2, 3.0)), float(rng.uniform(0.4, 0.8)))

    @staticmethod
    def sample_wide(rng: np.random.Generator) -> Lighting:
        """The randomised look's lighting: low to high sun, overcast to harsh, under- to
        over-exposed, clean to noisy and soft sensors."""
        wb = rng.normal(0.0, 0.06, 3)
        gain = rng.uniform(0.7, 1.3)
        return Lighting(float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(0.25, 1.4)),
                        float(rng.uniform(0.35, 0.85)), float(rng.uniform(0.1, 0.9)),
                        tuple(float(gain * (1 + w)) for w in wb),  # type: ignore[arg-type]
                        float(rng.uniform(0.5, 6.0)), float(rng.uniform(0.3, 1.4)))

    @property
    def sun_dir(self) -> NDArray[np.float64]:
        """Unit vector in F pointing towards the sun."""
        ce = np.cos(self.sun_elevation_rad)
        return np.array([ce * np.cos(self.sun_azimuth_rad), ce * np.sin(self.sun_azimuth_rad),
                         np.sin(self.sun_elevation_rad)])

    def shade(self, normals: NDArray[np.float64]) -> NDArray[np.float64]:
        """Lambert factor per unit normal (..., 3), normalised so a sunlit road is ~1."""
        lam = np.maximum(normals @ self.sun_dir, 0.0)
        up = 0.5 * (1.0 + normals[..., 2])           # sky light from above
        norm = self.ambient + self.diffuse * np.sin(self.sun_elevation_rad)
        return np.asarray((self.ambient * (0.6 + 0.4 * up) + self.diffuse * lam) / norm)

    @property
    def shadow_factor(self) -> float:
        """Brightness of the ground in a cast shadow relative to sunlit ground."""
        return float(self.ambient / (self.ambient + self.diffuse * np.sin(self.sun_elevation_rad)))


@dataclass(frozen=True)
class Look:
    """Per-run appearance beyond the lighting (randomised look of the site twin).

    ``haze_gain`` multiplies the haze's optical depth (0.3 clear .. 4 hazy), ``ground_gain_bgr``
    tints the ground (asphalt age, paint, dirt), ``texture_seed`` picks the ground texture,
    ``jpeg_quality`` the stream's compression."""

    haze_gain: float = 1.0
    ground_gain_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    texture_seed: int = 7
    jpeg_quality: int = 90

    @staticmethod
    def sample(rng: np.random.Generator, run: int) -> Look:
        g = rng.uniform(0.8, 1.2)
        tint = rng.normal(0.0, 0.04, 3)
        return Look(float(np.exp(rng.uniform(np.log(0.3), np.log(4.0)))),
                    tuple(float(g * (1 + t)) for t in tint),  # type: ignore[arg-type]
                    TEXTURE_POOL[run % len(TEXTURE_POOL)], int(rng.integers(55, 96)))
