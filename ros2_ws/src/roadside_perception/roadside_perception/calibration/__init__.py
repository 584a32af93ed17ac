"""Site calibration: the public façade of three modules, one job each.

- :mod:`.schema`: the YAML file (format in its docstring), validated against a declarative JSON
  Schema; :func:`load_calibration`, :func:`save_calibration`, ``Calibration.from_dict``.
- :mod:`.site`: the :class:`Calibration` value object (camera, H, pose, grid, FoV, WGS84).
- :mod:`.fit`: the homography fit in raw pixels through the lens model, the leave-one-out
  :class:`FitReport` over all points, and the usability checks that name the likely cause.

Import from here (``from roadside_perception.calibration import load_calibration``).
"""

from __future__ import annotations

from .fit import METHODS, FitOptions, FitReport, check_usable, evaluate, fit_homography
from .schema import SCHEMA, check_calibration, load_calibration, parse, save_calibration
from .site import FORMAT, VERSION, Calibration, ControlPoint

__all__ = ["ControlPoint", "FitReport", "FitOptions", "Calibration", "load_calibration",
           "save_calibration", "parse", "check_calibration", "fit_homography", "evaluate",
           "check_usable", "SCHEMA", "METHODS", "FORMAT", "VERSION"]
