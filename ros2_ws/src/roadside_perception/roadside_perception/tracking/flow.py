"""A site's velocity field, learned online: the prior of a new track's velocity (ROS-free).

A new track knows its position from one detection but nothing of its velocity: the filter
starts at v = 0 with ``init_speed_std_mps`` (8 m/s) per axis, and the velocity is then bounded
by what a few noisy positions can tell (at σ 0.3 m and 10 Hz the least-squares slope of 3
positions has σ ≈ 2 m/s per axis, of 10 positions 0.33 m/s): a track's first second carried
~30 % of the tracker's squared speed error on the benchmark traffic. At a fixed camera,
vehicles appear where the lanes enter the view and drive along them, at the speeds of that
site: the site itself is the prior.

:class:`FlowPrior` keeps, per cell of a regular grid over the ground plane (``flow_cell_m``),
the mean and covariance of the velocity that the vehicles *born* in that cell had: once a
track is ``flow_learn_age_s`` old, the least-squares line through its matched detections of
that first interval gives its mean velocity (from the detections alone, so the filter's lag
does not enter), and that sample goes to its birth cell. Statistics are running moments with
a bounded memory (weight ``1 / min(n, flow_memory)``: after ``flow_memory`` samples an
exponential average, so the prior follows a site whose traffic changes, e.g. signal phases).
A birth in a cell with at least ``flow_min_samples`` samples starts with that cell's mean
velocity and covariance (plus ``flow_std_floor_mps²`` I: a queue that reaches into an entry
cell for the first time must not be ruled out), unless the mean direction disagrees with the
detection's yaw axis (π-ambiguous) by more than ``flow_yaw_tol_rad`` (a vehicle crossing the
cell another way). Cells (3 m by default) are narrower than a lane (~3.5 m) and never pooled
with their neighbours: the opposite lane is 3–4 m away and drives the other way. A cell that
straddles two opposite lanes holds both flows; its moments then average to a slow mean with a
covariance as wide as the speeds, which is about the uninformed start (harmless, not wrong).
On the benchmark traffic 2 m cells learned more slowly for the same steady state (σ 0.3 m,
10 Hz, prior learned on another draw: speed RMSE 0.564 vs 0.553 m/s with 3 m).

The stationary mode of the IMM keeps a standing newborn cheap: its prediction does not move,
whatever the prior, so its likelihood wins within a few frames if the vehicle stands.

Persistence (:func:`save_flow` / :func:`load_flow`, the detector node's ``flow_prior_file``):
a JSON document of the per-cell moments, so a restarted node starts with the site's flow
instead of relearning it (a few vehicles per lane)::

    {"format": "roadside_perception/flow_prior", "version": 1, "cell_m": 3.0,
     "cells": [{"cell": [ix, iy], "n": 12, "mean": [vx, vy],
                "second_moment": [[E vx², E vx vy], [E vx vy, E vy²]]}, ...]}

``cell_m`` must equal the loading tracker's ``flow_cell_m`` (the cells would not map); the
other settings (``flow_min_samples``, memory, floor, yaw tolerance) are the loader's. Written
atomically (a temporary file renamed over the old one), so a crash mid-write keeps the last
good file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..atomic import atomic_open
from ..errors import ConfigError
from ..geometry import angle_diff

__all__ = ["FLOW_FORMAT", "FlowPrior", "least_squares_velocity", "load_flow", "save_flow"]

FLOW_FORMAT = "roadside_perception/flow_prior"
FLOW_VERSION = 1

Array = NDArray[np.float64]


def least_squares_velocity(t_s: Array, xy_m: Array) -> Array | None:
    """Slope (vx, vy) of the least-squares line through positions ``xy_m`` (N, 2) at times
    ``t_s`` (N,); None with fewer than 3 positions or no spread in time."""
    t = np.asarray(t_s, dtype=np.float64)
    if len(t) < 3:
        return None
    tc = t - t.mean()
    den = float(tc @ tc)
    if den <= 0:
        return None
    xy = np.asarray(xy_m, dtype=np.float64)
    return np.asarray(tc @ (xy - xy.mean(axis=0)) / den)


class FlowPrior:
    """Per-cell running velocity moments (module docstring)."""

    def __init__(self, cell_m: float, min_samples: int, memory: int, std_floor_mps: float,
                 yaw_tol_rad: float) -> None:
        self.cell_m = float(cell_m)
        self.min_samples = int(min_samples)
        self.memory = int(memory)
        self.std_floor_mps = float(std_floor_mps)
        self.yaw_tol_rad = float(yaw_tol_rad)
        # cell -> [n, mean (2,), second moment E[v vᵀ] (2, 2)]
        self._cells: dict[tuple[int, int], list] = {}  # type: ignore[type-arg]

    def _key(self, xy_m: Array) -> tuple[int, int]:
        return (math.floor(float(xy_m[0]) / self.cell_m),
                math.floor(float(xy_m[1]) / self.cell_m))

    def __len__(self) -> int:
        """Number of samples over all cells."""
        return int(sum(c[0] for c in self._cells.values()))

    def add(self, xy_m: Array, velocity_mps: Array) -> None:
        """One vehicle born at ``xy_m`` drove at ``velocity_mps``."""
        v = np.asarray(velocity_mps, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(v)):
            return
        cell = self._cells.setdefault(self._key(xy_m), [0, np.zeros(2), np.zeros((2, 2))])
        cell[0] += 1
        w = 1.0 / min(cell[0], self.memory)
        cell[1] += w * (v - cell[1])
        cell[2] += w * (np.outer(v, v) - cell[2])

    def prior(self, xy_m: Array, yaw_rad: float) -> tuple[Array, Array] | None:
        """(mean velocity, its 2x2 covariance) for a vehicle born at ``xy_m`` with detector
        yaw ``yaw_rad``, or None (too few samples in the cell, or a direction that disagrees
        with the yaw axis)."""
        cell = self._cells.get(self._key(xy_m))
        if cell is None or cell[0] < self.min_samples:
            return None
        n, mean, second = cell
        n_eff = min(n, self.memory)
        cov = (second - np.outer(mean, mean)) * (n_eff / max(n_eff - 1, 1))
        cov = 0.5 * (cov + cov.T) + self.std_floor_mps**2 * np.eye(2)
        speed = float(np.hypot(*mean))
        if speed > self.std_floor_mps:
            off = abs(float(angle_diff(math.atan2(mean[1], mean[0]), yaw_rad)))
            if min(off, math.pi - off) > self.yaw_tol_rad:
                return None
        return mean.copy(), cov

    def to_json_dict(self) -> dict[str, Any]:
        """The cells' moments as a JSON-ready dict (module docstring)."""
        cells = [{"cell": [int(k[0]), int(k[1])], "n": int(c[0]),
                  "mean": [float(v) for v in c[1]],
                  "second_moment": [[float(v) for v in row] for row in c[2]]}
                 for k, c in sorted(self._cells.items())]
        return {"format": FLOW_FORMAT, "version": FLOW_VERSION, "cell_m": self.cell_m,
                "cells": cells}

    def load_json_dict(self, doc: Any, source: str = "flow prior") -> None:
        """Replace the cells by those of ``doc`` (:meth:`to_json_dict`'s form); ConfigError
        naming ``source`` and the field if it is not that form or its ``cell_m`` differs."""
        def bad(field: str, value: Any, expected: str) -> ConfigError:
            return ConfigError(f"{source}: {field}: expected {expected}, got {value!r}")

        if not isinstance(doc, dict):
            raise bad("document", type(doc).__name__, "a JSON object")
        if doc.get("format") != FLOW_FORMAT:
            raise bad("format", doc.get("format"), repr(FLOW_FORMAT))
        if doc.get("version") != FLOW_VERSION:
            raise bad("version", doc.get("version"), str(FLOW_VERSION))
        cell_m = doc.get("cell_m")
        if isinstance(cell_m, bool) or not isinstance(cell_m, (int, float)) \
                or not math.isclose(float(cell_m), self.cell_m, rel_tol=1e-9):
            raise bad("cell_m", cell_m, f"{self.cell_m} (the tracker's flow_cell_m)")
        raw = doc.get("cells")
        if not isinstance(raw, list):
            raise bad("cells", type(raw).__name__, "a list")
        cells: dict[tuple[int, int], list] = {}  # type: ignore[type-arg]
        for i, c in enumerate(raw):
            where = f"cells[{i}]"
            if not isinstance(c, dict):
                raise bad(where, c, "an object with cell, n, mean, second_moment")
            key, n = c.get("cell"), c.get("n")
            if not (isinstance(key, list) and len(key) == 2
                    and all(isinstance(v, int) and not isinstance(v, bool) for v in key)):
                raise bad(f"{where}.cell", key, "[ix, iy] integers")
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise bad(f"{where}.n", n, "an integer >= 1")
            try:
                mean = np.asarray(c.get("mean"), dtype=np.float64)
                second = np.asarray(c.get("second_moment"), dtype=np.float64)
            except (TypeError, ValueError) as err:
                raise bad(f"{where}.mean / second_moment", c.get("mean"), "numbers") from err
            if mean.shape != (2,) or not np.all(np.isfinite(mean)):
                raise bad(f"{where}.mean", c.get("mean"), "[vx, vy] finite m/s")
            if second.shape != (2, 2) or not np.all(np.isfinite(second)) \
                    or not np.allclose(second, second.T):
                raise bad(f"{where}.second_moment", c.get("second_moment"),
                          "a symmetric 2x2 of finite numbers")
            if (tuple(key)) in cells:
                raise bad(f"{where}.cell", key, "each cell once")
            cells[(key[0], key[1])] = [n, mean, second]
        self._cells = cells


def save_flow(flow: FlowPrior, path: str | os.PathLike[str]) -> None:
    """Write ``flow`` to ``path`` as JSON, atomically (module docstring)."""
    with atomic_open(path, "w") as f:
        json.dump(flow.to_json_dict(), f, indent=1)
        f.write("\n")


def load_flow(flow: FlowPrior, path: str | os.PathLike[str]) -> None:
    """Replace ``flow``'s cells by those saved in ``path`` (:func:`save_flow`); ConfigError
    naming the file if it cannot be read, is not JSON or not a flow prior of this cell size."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the flow prior: {err.strerror or err}") from err
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path}: not JSON (line {err.lineno}: {err.msg})") from err
    flow.load_json_dict(doc, str(path))
