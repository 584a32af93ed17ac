"""Training labels in the paper's parameterisation and their text files.

A label is ``(x_hat, y_hat, w_hat, l_hat, psi_hat)`` (DESIGN.md "Conventions"):

- ``x_hat, y_hat`` = :meth:`GridBounds.normalize` of the vehicle centre: x_hat = (x − x_min) /
  (x_max − x_min), y_hat = (y_max − y) / (y_max − y_min), raster coordinates of a north-up map.
  A centre outside the grid (any coordinate outside [0, 1]) is not labelled; the dataset builder
  counts it as ``outside_grid``.
- ``w_hat = width_m / size_norm_m``, ``l_hat = length_m / size_norm_m`` (``size_norm_m`` = 20 by
  default, stored in the manifest).
- ``psi_hat`` = :func:`~roadside_perception.geometry.yaw_to_unit` (yaw) = (wrap(ψ) + π) / (2π) ∈
  (0, 1]. Wrap-around: ψ = π (heading West) gives exactly 1 and ψ → −π⁺ (also West) gives values
  → 0⁺, so two labels for nearly the same heading can differ by almost 1; ψ̂ = 0.5 is East
  (ψ = 0), 0.75 North, 0.25 South. A plain MSE on ψ̂ jumps there (the paper's loss); the model
  offers a wrap-aware loss. Decoding: :func:`~roadside_perception.geometry.unit_to_yaw`.

Label file (``labels/*.txt``): one line per kept vehicle, space separated,
``vehicle_id x_hat y_hat w_hat l_hat psi_hat [object_class]`` (id an integer, values with 6
decimals); an image with no visible vehicle has an empty file. The optional seventh token is the
road-user class (``rp.road_users``: ``car``, ``truck``, ``bus``, ``motorcycle``, ``bicycle``,
``pedestrian``); a file without it is the paper's vehicle-only format, and a class head reads
its rows as unlabelled (class index −1: no class loss, objectness and box losses as usual).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DatasetError
from ..geometry import GridBounds, unit_to_yaw, yaw_to_unit
from ..road_users import HEAD_CLASSES, class_index, parse_class

__all__ = ["DEFAULT_SIZE_NORM_M", "encode_labels", "decode_labels", "in_grid", "format_labels",
           "write_label_file", "read_label_file", "read_label_classes"]

DEFAULT_SIZE_NORM_M = 20.0


def encode_labels(x_m: np.ndarray, y_m: np.ndarray, width_m: np.ndarray, length_m: np.ndarray,
                  yaw_rad: np.ndarray, grid: GridBounds,
                  size_norm_m: float = DEFAULT_SIZE_NORM_M) -> np.ndarray:
    """(N, 5) float64 ``[x_hat, y_hat, w_hat, l_hat, psi_hat]`` (no range check on x/y hat)."""
    x = np.atleast_1d(np.asarray(x_m, dtype=np.float64))
    if x.size == 0:
        return np.zeros((0, 5))
    xy_hat = grid.normalize(np.stack([x, np.atleast_1d(y_m)], axis=1))
    psi = np.atleast_1d(yaw_to_unit(np.asarray(yaw_rad, dtype=np.float64)))
    return np.column_stack([xy_hat, np.atleast_1d(width_m) / size_norm_m,
                            np.atleast_1d(length_m) / size_norm_m, psi])


def decode_labels(labels: np.ndarray, grid: GridBounds,
                  size_norm_m: float = DEFAULT_SIZE_NORM_M) -> np.ndarray:
    """Inverse of :func:`encode_labels`.

    (N, 5) ``[x_hat, y_hat, w_hat, l_hat, psi_hat]`` -> (N, 5) ``[x_m, y_m, width_m, length_m,
    yaw_rad]``.
    """
    lab = np.asarray(labels, dtype=np.float64).reshape(-1, 5)
    if len(lab) == 0:
        return np.zeros((0, 5))
    xy = grid.denormalize(lab[:, :2])
    return np.column_stack([xy, lab[:, 2] * size_norm_m, lab[:, 3] * size_norm_m,
                            np.atleast_1d(unit_to_yaw(lab[:, 4]))])


def in_grid(labels: np.ndarray) -> np.ndarray:
    """bool (N,): label centre inside the grid (x_hat and y_hat in [0, 1])."""
    lab = np.asarray(labels).reshape(-1, 5)
    return np.all((lab[:, :2] >= 0.0) & (lab[:, :2] <= 1.0), axis=1)


def format_labels(vehicle_ids: np.ndarray, labels: np.ndarray,
                  classes: list[str | None] | None = None) -> str:
    """Text of a label file (possibly empty); ``classes``: one class name per row (None for a
    row without a class token), or None (the vehicle-only format)."""
    rows = np.reshape(labels, (-1, 5))
    names = [""] * len(rows) if classes is None else \
        ["" if c is None else f" {parse_class(c).value}" for c in classes]
    if len(names) != len(rows):
        raise DatasetError(f"format_labels: {len(names)} classes for {len(rows)} label rows")
    return "".join(f"{int(v)} " + " ".join(f"{c:.6f}" for c in row) + name + "\n"
                   for v, row, name in zip(np.asarray(vehicle_ids).ravel(), rows, names,
                                           strict=True))


def write_label_file(path: Path, vehicle_ids: np.ndarray, labels: np.ndarray,
                     classes: list[str | None] | None = None) -> None:
    Path(path).write_text(format_labels(vehicle_ids, labels, classes), encoding="utf-8")


def read_label_file(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``(vehicle_ids (N,) int64, labels (N, 5) float64)``; DatasetError naming file and line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise DatasetError(f"cannot read label file {str(path)!r}: {err}") from err
    ids: list[int] = []
    rows: list[list[float]] = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        try:
            if len(parts) not in (6, 7):
                raise ValueError
            ids.append(int(parts[0]))
            rows.append([float(p) for p in parts[1:6]])
            if len(parts) == 7:
                parse_class(parts[6])
        except ValueError:
            raise DatasetError(f"{path}:{n}: {line!r}; expected 'vehicle_id x_hat y_hat w_hat "
                               "l_hat psi_hat [object_class]' (integer id, 5 numbers, a class "
                               f"of {[c.value for c in HEAD_CLASSES]})") from None
    return np.array(ids, dtype=np.int64), np.array(rows, dtype=np.float64).reshape(-1, 5)


def read_label_classes(path: str | Path) -> np.ndarray:
    """(N,) int64 class index per row (:data:`rp.road_users.HEAD_CLASSES`; −1 where a row has
    no class token); rows in the order of :func:`read_label_file`, which validates the file."""
    read_label_file(path)
    out = []
    for n, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        try:
            out.append(class_index(parts[6]) if len(parts) == 7 else -1)
        except ValueError as err:
            raise DatasetError(f"{path}:{n}: {err}") from None
    return np.array(out, dtype=np.int64)
