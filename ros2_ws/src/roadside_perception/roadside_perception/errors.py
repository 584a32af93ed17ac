"""The project's exceptions: one base class, one subclass per boundary.

Messages name what failed (file, line, key, topic, field), show the offending value with ``!r``
and say what was expected. CLIs catch :class:`RoadsideError`, print one line and exit 1; nodes
catch it per frame, log (throttled), count and skip.
"""

from __future__ import annotations


class RoadsideError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(RoadsideError):
    """Invalid configuration value or parameter."""


class CalibrationError(RoadsideError):
    """Site calibration file missing, malformed or geometrically unusable."""


class GeometryError(RoadsideError):
    """A geometric operation has no valid answer (point behind the camera, singular matrix)."""


class GroundTruthError(RoadsideError):
    """UAV track input (CSV) malformed or inconsistent."""


class DatasetError(RoadsideError):
    """Dataset directory or manifest missing or malformed."""


class WeightsError(RoadsideError):
    """Checkpoint file refused: unsafe, truncated, or for another architecture/head."""


class ModelError(RoadsideError):
    """Model construction or inference input error."""


class ImageError(RoadsideError):
    """An image (array or ROS message) that cannot be used as detector input."""


class BagError(RoadsideError):
    """rosbag2 / MCAP file missing, corrupt, or without the expected topic or type."""


class TrackingError(RoadsideError):
    """Tracker input error (time going backwards, bad detection)."""


class EvaluationError(RoadsideError):
    """Evaluation inputs that cannot be compared (no time overlap, empty ground truth)."""
