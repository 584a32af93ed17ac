"""Multi-vehicle tracking on the ground plane (ROS-free).

- :mod:`.tracker`: :class:`Tracker` (``update(stamp_ns, detections) -> list[Track]``), the
  :class:`Track` snapshot and the life cycle (tentative -> confirmed -> coasting -> deleted).
- :mod:`.config`: :class:`TrackerConfig` (frozen, validated).
- :mod:`.motion`: the one Kalman factory :func:`make_motion_filter` (cv: filterpy
  KalmanFilter; ctrv: filterpy UnscentedKalmanFilter), speed uncertainty from P.
- :mod:`.association`: Mahalanobis gating + Hungarian assignment.
- :mod:`.heading`: how a box's π-ambiguous yaw is resolved against the direction of motion.
- :mod:`.scenarios`: synthetic trajectories / noisy detections for tests and benchmarks.

Frame F: x East, y North, metres; yaw CCW from East in (−π, π] (``rp.geometry``); stamps are
integer nanoseconds.
"""

from __future__ import annotations

from .config import TrackerConfig
from .motion import make_motion_filter
from .tracker import DetectionLike, Track, Tracker, TrackStatus

__all__ = ["DetectionLike", "Track", "Tracker", "TrackerConfig", "TrackStatus",
           "make_motion_filter"]
