"""Multi-vehicle tracking on the ground plane (ROS-free).

- :mod:`.tracker`: :class:`Tracker` (``update(stamp_ns, detections) -> list[Track]``), the
  :class:`Track` snapshot and the life cycle (tentative -> confirmed -> coasting -> deleted).
- :mod:`.config`: :class:`TrackerConfig` (frozen, validated).
- :mod:`.motion`: the one Kalman factory :func:`make_motion_filter` (cv: filterpy
  KalmanFilter; ctrv: filterpy UnscentedKalmanFilter), speed uncertainty from P.
- :mod:`.association`: Mahalanobis gating + Hungarian assignment.
- :mod:`.sensor`: :class:`SensorModel` (field of view, per-detection measurement covariance
  from the calibration); :func:`build_tracker` assembles a tracker for a site.
- :mod:`.heading`: how a box's π-ambiguous yaw is resolved against the direction of motion.
- :mod:`.flow`: :class:`~.flow.FlowPrior`, the site's velocity field learned online, the prior
  of a new vehicle track's velocity.
- :mod:`.scenarios`: synthetic trajectories / noisy detections for tests and benchmarks.

Frame F: x East, y North, metres; yaw CCW from East in (−π, π] (``rp.geometry``); stamps are
integer nanoseconds.
"""

from __future__ import annotations

from typing import Any

from .config import TrackerConfig
from .motion import make_motion_filter
from .sensor import SensorModel
from .tracker import DetectionLike, Track, Tracker, TrackStatus

__all__ = ["DetectionLike", "SensorModel", "Track", "Tracker", "TrackerConfig", "TrackStatus",
           "build_tracker", "make_motion_filter"]


def build_tracker(config: TrackerConfig | None = None, calibration: Any | None = None,
                  grid: Any | None = None) -> Tracker:
    """The tracker as the node and the bag tool run it (no torch, no model needed).

    ``calibration`` (:class:`rp.calibration.Calibration`): tracks end when their prediction
    leaves its field of view ∩ ``grid`` (default: the calibration's grid), and each detection's
    R follows its pixel footprint (:mod:`.sensor`). Without it: no view limit, R =
    ``meas_std_m² I``. For replaying detections see ``bag_tool track`` and the detection CSV
    in the README.
    """
    config = config if config is not None else TrackerConfig()
    sensor = None if calibration is None else SensorModel.from_calibration(config, calibration,
                                                                           grid)
    return Tracker(config, sensor)
