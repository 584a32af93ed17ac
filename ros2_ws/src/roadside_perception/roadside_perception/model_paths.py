"""Where the detector node finds its default model and calibration (no rclpy here).

Default model (parameter ``model_path`` empty): the first ``models/`` directory among
1. ``$RP_ROOT/models`` (``RP_ROOT`` is exported by ``env.sh``: the checkout root),
2. ``models/`` of the checkout this source file lives in (``ros2_ws/src/...`` -> repo root),
3. ``<share>/roadside_perception/models`` of an installed package (ament index),
that holds a model; in it ``default.pt`` if present, else the only ``*.pt``. Several ``*.pt``
and no ``default.pt`` is an error that lists them.

Mode ``two_stage`` (2-D detector + homography): the default model is ``coco_yolov5n.pt`` in the
first of those directories that holds it (:func:`find_default_2d_model`).

Default calibration (parameter ``calibration`` empty): beside the model,
``<model stem>.calibration.yaml``, else ``calibration.yaml`` in the model's directory — the site
calibration the model was trained for (the training run writes it there).
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import ConfigError

PACKAGE = "roadside_perception"
DEFAULT_MODEL_NAME = "default.pt"
DEFAULT_2D_MODEL_NAME = "coco_yolov5n.pt"  # mode two_stage: the bundled COCO 2-D weights


def model_dirs() -> list[Path]:
    """Candidate ``models/`` directories in search order (existing or not)."""
    dirs: list[Path] = []
    root = os.environ.get("RP_ROOT")
    if root:
        dirs.append(Path(root) / "models")
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "ros2_ws").is_dir():
            dirs.append(parent / "models")
            break
    share = _share_dir()
    if share is not None:
        dirs.append(share / "models")
    unique: list[Path] = []
    for d in dirs:
        if d not in unique:
            unique.append(d)
    return unique


def _share_dir() -> Path | None:
    """``<prefix>/share/roadside_perception`` of the installed package, looked up in the ament
    index along ``AMENT_PREFIX_PATH`` exactly as ament_index_python does (kept ROS-free)."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        index = Path(prefix) / "share/ament_index/resource_index/packages"
        if prefix and (index / PACKAGE).is_file():
            return Path(prefix) / "share" / PACKAGE
    return None


def _model_in(directory: Path) -> Path | None:
    if not directory.is_dir():
        return None
    default = directory / DEFAULT_MODEL_NAME
    if default.is_file():
        return default
    candidates = sorted(directory.glob("*.pt"))
    if len(candidates) > 1:
        names = [c.name for c in candidates]
        raise ConfigError(f"{directory} holds several models {names!r} and no"
                          f" {DEFAULT_MODEL_NAME!r}; pass -p model_path:=PATH")
    return candidates[0] if candidates else None


def find_default_model(search: list[Path] | None = None) -> Path | None:
    """The default model (see module doc), or None when no ``models/`` directory holds one."""
    for directory in model_dirs() if search is None else search:
        found = _model_in(directory)
        if found is not None:
            return found
    return None


def find_default_2d_model(search: list[Path] | None = None) -> Path | None:
    """``coco_yolov5n.pt`` in the first ``models/`` directory holding it, else None."""
    for directory in model_dirs() if search is None else search:
        if (directory / DEFAULT_2D_MODEL_NAME).is_file():
            return directory / DEFAULT_2D_MODEL_NAME
    return None


def resolve_model_path(value: str, search: list[Path] | None = None,
                       mode: str = "one_stage") -> Path:
    """``value`` if given (must be a file), else the default model of ``mode`` (module doc)."""
    if not value and mode == "two_stage":
        dirs = model_dirs() if search is None else search
        found = find_default_2d_model(dirs)
        if found is None:
            looked = ", ".join(str(d) for d in dirs) or "<nowhere>"
            raise ConfigError(f"parameter 'model_path' is empty and no {DEFAULT_2D_MODEL_NAME}"
                              f" was found (looked in {looked}); pass -p model_path:=PATH to a"
                              " 2-D YOLOv5 checkpoint")
        return found
    if value:
        path = Path(value).expanduser()
        if not path.is_file():
            raise ConfigError(f"parameter 'model_path' = {value!r}: no such file;"
                              " expected a detector checkpoint (.pt)")
        return path
    dirs = model_dirs() if search is None else search
    found = find_default_model(dirs)
    if found is not None:
        return found
    looked = ", ".join(str(d) for d in dirs) or "<nowhere>"
    raise ConfigError(f"parameter 'model_path' is empty and no default model was found (looked"
                      f" in {looked}); train one (see README) or pass -p model_path:=PATH")


def resolve_calibration_path(value: str, model_path: Path) -> Path:
    """``value`` if given (must be a file), else the calibration beside ``model_path``."""
    if value:
        path = Path(value).expanduser()
        if not path.is_file():
            raise ConfigError(f"parameter 'calibration' = {value!r}: no such file;"
                              " expected a site calibration YAML")
        return path
    candidates = [model_path.with_name(f"{model_path.stem}.calibration.yaml"),
                  model_path.with_name("calibration.yaml")]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    looked = ", ".join(str(c) for c in candidates)
    raise ConfigError(f"parameter 'calibration' is empty and no calibration was found beside"
                      f" the model (looked for {looked}); pass -p calibration:=PATH")
