"""What the tracker knows about its camera: where it sees, and how noisy a detection is there.

:class:`SensorModel` answers two questions for the tracker (ROS-free, no torch):

- ``contains(xy_m)``: is a ground point inside the camera's field of view *and* the detector's
  grid? A track whose *prediction* leaves this region is deleted at once (it cannot be
  observed any more; publishing its extrapolation would be a ghost).
- ``measurement_cov(xy_m, score)``: the (2, 2) covariance R of a detection at ``xy_m``. A
  ground-plane detector's error grows with the ground footprint of one image pixel, which
  grows with range and with grazing viewing angles, elongated along the line of sight. With
  ``J = ∂(ground)/∂(pixel)`` of the calibration at the detection, the inverse of
  ``∂(pixel)/∂(ground)`` (central differences of ``Calibration.ground_to_pixel``, ±1 mm on the
  ground: one projection of four points per detection, all detections of a frame at once;
  the step's truncation error is ~1e-8 relative at 10 m, below the ±0.5 px differences of
  the pixel -> ground mapping it replaced, which needed an undistortion per probe)::

      R = (σ_px · (1 + g · (1 − score)))² · J Jᵀ + σ_floor² · I

  with ``σ_px = meas_pixel_std_px``, ``g = meas_score_gain`` and ``σ_floor = meas_std_m``
  (the error that does not scale with the pixel footprint) from :class:`TrackerConfig`.
  Without a calibration (``SensorModel(region=...)`` only, or no sensor model at all) R is
  ``meas_std_m² I``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ConfigError
from ..geometry import point_in_polygon
from .config import TrackerConfig

__all__ = ["SensorModel"]

Array = NDArray[np.float64]
_GROUND_STEP_M = 1e-3  # central-difference step of ∂(pixel)/∂(ground)
_PROBE = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])  # ±x, ±y


class SensorModel:
    """Field of view and per-detection measurement covariance (see the module docstring).

    ``region``: callable (N, 2) -> (N,) bool, the observable area (None: everywhere).
    ``pixel_jacobian``: callable (N, 2) -> (N, 2, 2) ``∂(ground)/∂(pixel)`` at N ground points,
    NaN where the calibration cannot give one (None: constant R). Batched: the tracker asks for
    all detections of a frame in one call (one projection of N points instead of N calls).
    """

    def __init__(self, config: TrackerConfig, *,
                 region: Callable[[Array], NDArray[np.bool_]] | None = None,
                 pixel_jacobian: Callable[[Array], Array] | None = None) -> None:
        self.config = config
        self._region = region
        self._jacobian = pixel_jacobian

    @classmethod
    def from_polygon(cls, config: TrackerConfig, polygon_m: ArrayLike) -> SensorModel:
        poly = np.asarray(polygon_m, dtype=np.float64)
        if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 \
                or not np.all(np.isfinite(poly)):
            raise ConfigError(f"SensorModel polygon: expected (K >= 3, 2) finite metres, got "
                              f"shape {poly.shape}")
        return cls(config, region=lambda xy: point_in_polygon(xy, poly))

    @classmethod
    def from_calibration(cls, config: TrackerConfig, calibration: Any,
                         grid: Any | None = None) -> SensorModel:
        """Region = the calibration's FoV ∩ ``grid`` (default: the calibration's grid)."""
        cal = calibration
        grid = grid if grid is not None else getattr(cal, "grid", None)

        def region(xy: Array) -> NDArray[np.bool_]:
            inside = np.asarray(cal.in_fov(xy), dtype=bool)
            if grid is not None:
                inside &= np.asarray(grid.contains(xy), dtype=bool)
            return inside

        def jacobian(xy: Array) -> Array:
            xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
            J = np.full((len(xy), 2, 2), np.nan)
            if len(xy) == 0:
                return J
            probe = (xy[:, None, :] + _GROUND_STEP_M * _PROBE[None]).reshape(-1, 2)  # (4n, 2)
            uv = np.asarray(cal.ground_to_pixel(probe, strict=False),
                            dtype=np.float64).reshape(-1, 4, 2)
            D = np.stack([(uv[:, 0] - uv[:, 1]) / (2 * _GROUND_STEP_M),
                          (uv[:, 2] - uv[:, 3]) / (2 * _GROUND_STEP_M)], axis=-1)  # ∂uv/∂xy
            det = D[:, 0, 0] * D[:, 1, 1] - D[:, 0, 1] * D[:, 1, 0]
            ok = np.isfinite(det) & (np.abs(det) > 0.0)
            J[ok] = np.linalg.inv(D[ok])  # unseen probes (behind, beyond the lens): NaN
            return J

        return cls(config, region=region, pixel_jacobian=jacobian)

    def contains(self, xy_m: ArrayLike) -> NDArray[np.bool_]:
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        if self._region is None:
            return np.ones(len(xy), dtype=bool)
        return np.asarray(self._region(xy), dtype=bool).reshape(len(xy))

    def measurement_cov(self, xy_m: ArrayLike, score: float) -> Array:
        """(2, 2) R of one detection at ``xy_m`` with ``score`` (module docstring)."""
        return self.measurement_covs(np.asarray(xy_m, dtype=np.float64).reshape(1, 2),
                                     np.array([score], dtype=np.float64))[0]

    def measurement_covs(self, xy_m: ArrayLike, scores: ArrayLike) -> Array:
        """(N, 2, 2) R of N detections at ``xy_m`` (N, 2) with ``scores`` (N,), in one
        projection; a detection without a Jacobian (off the lens model) gets
        ``meas_std_m² I``."""
        cfg = self.config
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        R = np.repeat((cfg.meas_std_m**2 * np.eye(2))[None], len(xy), axis=0)
        if self._jacobian is None or cfg.meas_pixel_std_px == 0 or len(xy) == 0:
            return R
        J = np.asarray(self._jacobian(xy), dtype=np.float64).reshape(len(xy), 2, 2)
        ok = np.isfinite(J).all(axis=(1, 2))
        s = cfg.meas_pixel_std_px * (1.0 + cfg.meas_score_gain
                                     * (1.0 - np.asarray(scores, dtype=np.float64).reshape(-1)))
        JJt = np.einsum("nij,nkj->nik", J[ok], J[ok])
        R[ok] = (s[ok] ** 2)[:, None, None] * JJt + cfg.meas_floor_std_m**2 * np.eye(2)
        return R
