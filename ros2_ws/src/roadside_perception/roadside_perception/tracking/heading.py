"""How a track's yaw is resolved and smoothed (a box's yaw is ambiguous by π).

Per matched frame, with the track's yaw already predicted by ``yaw += yaw_rate * dt``:

1. Reference direction. If the track is *moving* — Kalman speed above ``heading_min_speed_mps``
   and above ``heading_min_speed_sigmas`` times its standard deviation — the reference is the
   direction of the Kalman velocity, ``atan2(vy, vx)``; if the track's own yaw is more than 90°
   from it, the track's yaw is flipped by π first (the vehicle's front is where it drives;
   reversing vehicles are reported as driving forward). Otherwise the reference is the track's
   current yaw (at birth: the first detection's yaw, as the detector decoded it).
2. The detection's yaw is flipped by π if ``|angle_diff(det_yaw, reference)| > 90°``.
3. Exponential smoothing on the circle: ``yaw += yaw_alpha * angle_diff(det_yaw, yaw)``,
   wrapped by ``rp.geometry.wrap_angle``.
4. Motion fusion (every frame, matched or coasting, while moving): a vehicle that drives points
   along its velocity up to a small sideslip angle (a few degrees at the centre in tight turns), so
   the smoothed yaw is pulled toward the Kalman velocity direction with the inverse-variance
   weight ``w = σ_yaw² / (σ_yaw² + σ_heading² + σ_slip²)``, ``σ_heading = σ_speed / speed``
   (:func:`fuse_motion_heading`). This removes the detector's occasional large yaw errors (a
   vehicle half hidden behind a truck) and stops a coasting track from rotating on a stale yaw
   rate. While moving, a detection yaw more than ``yaw_gate_rad`` from the velocity direction
   (after the π alignment) is treated as an outlier and skipped in step 3, so it neither turns the
   track nor pollutes the yaw-rate estimate. ``motion_yaw_fusion=False`` turns both off.

All angle arithmetic goes through ``rp.geometry.wrap_angle`` / ``angle_diff``.
"""

from __future__ import annotations

import math

from ..geometry import angle_diff, wrap_angle

__all__ = ["is_moving", "align_to", "resolve_yaw", "fuse_motion_heading"]

_HALF_PI = 0.5 * math.pi


def is_moving(speed_mps: float, speed_std_mps: float, min_speed_mps: float,
              min_sigmas: float) -> bool:
    """True when the speed is both large and significant (its direction can be trusted)."""
    return speed_mps > min_speed_mps and speed_mps > min_sigmas * speed_std_mps


def align_to(yaw_rad: float, reference_rad: float) -> float:
    """``yaw_rad`` or ``yaw_rad + π``, whichever is within 90° of ``reference_rad``."""
    if abs(angle_diff(yaw_rad, reference_rad)) > _HALF_PI:
        return float(wrap_angle(yaw_rad + math.pi))
    return float(wrap_angle(yaw_rad))


def resolve_yaw(track_yaw_rad: float, det_yaw_rad: float, motion_heading_rad: float | None,
                alpha: float) -> float:
    """The track's new yaw after one matched detection (steps 1–3 of the module docstring).

    ``motion_heading_rad`` is None when the track is not moving.
    """
    if motion_heading_rad is not None:
        track_yaw_rad = align_to(track_yaw_rad, motion_heading_rad)
    reference = track_yaw_rad if motion_heading_rad is None else motion_heading_rad
    det = align_to(det_yaw_rad, reference)
    return float(wrap_angle(track_yaw_rad + alpha * angle_diff(det, track_yaw_rad)))


def fuse_motion_heading(yaw_rad: float, heading_rad: float, heading_std_rad: float,
                        yaw_std_rad: float, sideslip_std_rad: float) -> float:
    """Step 4: ``yaw_rad`` pulled toward the motion heading by inverse-variance weighting."""
    yaw_var = yaw_std_rad * yaw_std_rad
    w = yaw_var / (yaw_var + heading_std_rad * heading_std_rad
                   + sideslip_std_rad * sideslip_std_rad)
    return float(wrap_angle(yaw_rad + w * angle_diff(heading_rad, yaw_rad)))
