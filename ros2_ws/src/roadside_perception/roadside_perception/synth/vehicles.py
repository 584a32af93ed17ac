"""Vehicle, pedestrian and prop meshes for the renderer: hexahedron parts with decals.

Conventions
- Mesh frame: x forward (towards the vehicle's front), y left, z up, metres; origin at the
  centre of the footprint on the ground. A pose (x_m, y_m, yaw_rad) in F places it (yaw as in
  DESIGN.md: the front points at yaw from +x, counter-clockwise).
- A :class:`Part` is a convex hexahedron given by 8 corners in the order of
  :func:`rp.geometry.box_corners_3d`: bottom front-left, rear-left, rear-right, front-right,
  then the same four on top. Faces (``FRONT``, ``BACK``, ``LEFT``, ``RIGHT``, ``TOP``; the
  bottom is never seen from a camera above the ground) are corner quads ``[b0, b1, t1, t0]``.
- A :class:`Decal` is a quad on one face in face coordinates (s along the bottom edge from b0
  to b1, t upwards, both in [0, 1]): windows, lights, grille. Side faces run s = 0 at the front.
- Parts are drawn by ``layer`` (wheels 0, lower body 1, upper body 2), then within a layer by
  their distance along the vehicle axis from the camera (see ``rp.synth.renderer``).
- Colours are OpenCV BGR, per colour ``role`` (:class:`Appearance`).

Fleet (paper: five vehicles incl. a truck): :data:`FLEET` maps vehicle ids 1..5 to classes.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError

__all__ = ["Part", "Decal", "Mesh", "VehicleClass", "Appearance", "FRONT", "BACK", "LEFT",
           "RIGHT", "TOP", "hexahedron", "vehicle_class", "FLEET", "BASE_COLOURS",
           "fleet_appearance", "pedestrian_mesh", "pole_mesh", "tree_mesh", "FIXED_COLOURS",
           "PEDESTRIAN_SIZE_M", "ROAD_USER_CLASS", "road_user_class"]

Array = NDArray[np.float64]
FRONT, BACK, LEFT, RIGHT, TOP = range(5)
FACES = np.array([[3, 0, 4, 7], [1, 2, 6, 5], [0, 1, 5, 4], [3, 2, 6, 7], [4, 5, 6, 7]])


@dataclass(frozen=True, eq=False)
class Part:
    """One convex hexahedron: ``corners_m`` (8, 3) float64 in the mesh frame."""

    corners_m: Array
    role: str
    layer: int


@dataclass(frozen=True)
class Decal:
    """A quad ``st = (s0, s1, t0, t1)`` on face ``face`` of part ``part``."""

    part: int
    face: int
    st: tuple[float, float, float, float]
    role: str


def hexahedron(x0: float, x1: float, w: float, z0: float, z1: float, *,
               x0_top: float | None = None, x1_top: float | None = None,
               w_top: float | None = None, y_c: float = 0.0) -> Array:
    """(8, 3) corners of a box from x0 (rear) to x1 (front), width w, z0..z1; the top face may
    be shorter/narrower (a raked windscreen, a tapered roof)."""
    xt0 = x0 if x0_top is None else x0_top
    xt1 = x1 if x1_top is None else x1_top
    wt = w if w_top is None else w_top
    b = [(x1, y_c + w / 2, z0), (x0, y_c + w / 2, z0), (x0, y_c - w / 2, z0),
         (x1, y_c - w / 2, z0)]
    t = [(xt1, y_c + wt / 2, z1), (xt0, y_c + wt / 2, z1), (xt0, y_c - wt / 2, z1),
         (xt1, y_c - wt / 2, z1)]
    return np.array(b + t, dtype=np.float64)


def _bilinear(q: Array, s: float, t: float) -> Array:
    """Point at (s, t) of quad q = [b0, b1, t1, t0] (4, 3)."""
    return ((1 - s) * (1 - t) * q[0] + s * (1 - t) * q[1] + s * t * q[2] + (1 - s) * t * q[3])


def _outline(quads: Array, n_sub: int) -> Array:
    """(..., 4, 3) quads -> (..., 4 n_sub, 3) points along their edges (for distortion)."""
    if n_sub <= 1:
        return quads
    t = (np.arange(n_sub) / n_sub)[:, None]
    edges = [quads[..., i, None, :] * (1 - t) + quads[..., (i + 1) % 4, None, :] * t
             for i in range(4)]
    return np.concatenate(edges, axis=-2)


@dataclass(frozen=True, eq=False)
class Mesh:
    """Parts and decals, with derived face geometry (all in the mesh frame)."""

    parts: tuple[Part, ...]
    decals: tuple[Decal, ...] = ()
    corners: Array = field(init=False, repr=False)          # (P, 8, 3)
    face_quads: Array = field(init=False, repr=False)       # (P, 5, 4, 3)
    face_centres: Array = field(init=False, repr=False)     # (P, 5, 3)
    face_normals: Array = field(init=False, repr=False)     # (P, 5, 3) outward, unit
    decal_quads: Array = field(init=False, repr=False)      # (D, 4, 3)
    x_range: Array = field(init=False, repr=False)          # (P, 2) min/max x of each part

    def __post_init__(self) -> None:
        corners = np.stack([p.corners_m for p in self.parts])
        quads = corners[:, FACES]
        centres = quads.mean(axis=2)
        n = np.cross(quads[:, :, 2] - quads[:, :, 0], quads[:, :, 3] - quads[:, :, 1])
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        outward = np.einsum("pfk,pfk->pf", n, centres - corners.mean(axis=1)[:, None, :])
        n = np.where(outward[..., None] < 0, -n, n)
        dq = [np.array([_bilinear(quads[d.part, d.face], s, t) for s, t in
                        ((d.st[0], d.st[2]), (d.st[1], d.st[2]), (d.st[1], d.st[3]),
                         (d.st[0], d.st[3]))]) for d in self.decals]
        for name, val in (("corners", corners), ("face_quads", quads), ("face_centres", centres),
                          ("face_normals", n),
                          ("decal_quads", np.array(dq).reshape(-1, 4, 3)),
                          ("x_range", np.stack([corners[..., 0].min(1), corners[..., 0].max(1)],
                                               axis=1))):
            object.__setattr__(self, name, val)

    @functools.lru_cache(maxsize=4)  # noqa: B019  (meshes live for the whole process)
    def outlines(self, n_sub: int) -> tuple[Array, Array]:
        """(face outlines (P, 5, M, 3), decal outlines (D, M, 3)), M = 4 n_sub points."""
        return _outline(self.face_quads, n_sub), _outline(self.decal_quads, n_sub)

    @property
    def height_m(self) -> float:
        return float(self.corners[..., 2].max())


@dataclass(frozen=True, eq=False)
class VehicleClass:
    """A vehicle class: nominal box size (the truth values) and its mesh."""

    name: str
    width_m: float
    length_m: float
    height_m: float
    mesh: Mesh


@dataclass(frozen=True, eq=False)
class Appearance:
    """Colour per role (BGR 0..255) of one object in one run."""

    colours: Mapping[str, tuple[float, float, float]]

    def colour(self, role: str) -> tuple[float, float, float]:
        if role in self.colours:
            return self.colours[role]
        if role in FIXED_COLOURS:
            return FIXED_COLOURS[role]
        raise ConfigError(f"Appearance: no colour for role {role!r}; have "
                          f"{sorted(self.colours)!r} and {sorted(FIXED_COLOURS)!r}")


FIXED_COLOURS: dict[str, tuple[float, float, float]] = {
    "glass": (52.0, 44.0, 38.0), "tyre": (28.0, 28.0, 30.0), "dark": (38.0, 38.0, 40.0),
    "headlight": (215.0, 222.0, 228.0), "taillight": (40.0, 35.0, 170.0),
    "pole": (120.0, 122.0, 125.0), "signal": (30.0, 150.0, 180.0), "bark": (40.0, 60.0, 85.0),
    "foliage": (45.0, 100.0, 55.0), "skin": (120.0, 150.0, 190.0),
    "trousers": (70.0, 50.0, 40.0),
}


# ---------------------------------------------------------------------------- builders
def _wheels(length: float, width: float, radius: float, tyre_w: float,
            axles_x: tuple[float, ...]) -> list[Part]:
    out = []
    for x in axles_x:
        for side in (1.0, -1.0):
            y = side * (width / 2 - tyre_w / 2 - 0.03)
            out.append(Part(hexahedron(x - radius, x + radius, tyre_w, 0.0, 2 * radius, y_c=y,
                                       x0_top=x - 0.6 * radius, x1_top=x + 0.6 * radius),
                            "tyre", 0))
    return out


def _car(length: float, width: float, height: float, *, shoulder: float, hood: float,
         rake: float, trunk: float, rear_rake: float, wheel_r: float) -> Mesh:
    """Sedan / SUV: lower body box plus a tapered greenhouse set back by ``hood``."""
    hl = length / 2
    parts = _wheels(length, width, wheel_r, 0.22, (hl - 0.2 * length, -hl + 0.2 * length))
    nw = len(parts)
    parts.append(Part(hexahedron(-hl, hl, width, 0.28, shoulder, x0_top=-hl + 0.1,
                                 x1_top=hl - 0.15, w_top=width - 0.04), "body", 1))
    xf, xr = hl - hood, -hl + trunk
    parts.append(Part(hexahedron(xr, xf, width - 0.1, shoulder, height, x0_top=xr + rear_rake,
                                 x1_top=xf - rake, w_top=width - 0.36), "body", 2))
    body, cab = nw, nw + 1
    decals = [Decal(cab, FRONT, (0.04, 0.96, 0.05, 0.95), "glass"),
              Decal(cab, BACK, (0.06, 0.94, 0.08, 0.9), "glass"),
              Decal(body, FRONT, (0.04, 0.22, 0.45, 0.8), "headlight"),
              Decal(body, FRONT, (0.78, 0.96, 0.45, 0.8), "headlight"),
              Decal(body, FRONT, (0.3, 0.7, 0.3, 0.7), "dark"),
              Decal(body, BACK, (0.03, 0.2, 0.55, 0.85), "taillight"),
              Decal(body, BACK, (0.8, 0.97, 0.55, 0.85), "taillight")]
    for face in (LEFT, RIGHT):
        decals += [Decal(cab, face, (0.07, 0.47, 0.1, 0.9), "glass"),
                   Decal(cab, face, (0.53, 0.93, 0.1, 0.9), "glass")]
    return Mesh(tuple(parts), tuple(decals))


def _van(length: float, width: float, height: float) -> Mesh:
    """Cargo van: short hood, tall box body, windows only in the cab."""
    hl = length / 2
    parts = _wheels(length, width, 0.34, 0.22, (hl - 0.75, -hl + 1.0))
    nw = len(parts)
    parts.append(Part(hexahedron(-hl, hl, width, 0.3, 1.05, x1_top=hl - 0.1), "body", 1))
    xf = hl - 0.85
    parts.append(Part(hexahedron(-hl + 0.02, xf, width - 0.06, 1.05, height, x1_top=xf - 0.75,
                                 w_top=width - 0.16), "body", 2))
    body, cab = nw, nw + 1
    decals = [Decal(cab, FRONT, (0.05, 0.95, 0.05, 0.9), "glass"),
              Decal(cab, BACK, (0.1, 0.46, 0.4, 0.85), "glass"),
              Decal(cab, BACK, (0.54, 0.9, 0.4, 0.85), "glass"),
              Decal(body, FRONT, (0.04, 0.22, 0.5, 0.85), "headlight"),
              Decal(body, FRONT, (0.78, 0.96, 0.5, 0.85), "headlight"),
              Decal(body, FRONT, (0.3, 0.7, 0.35, 0.75), "dark"),
              Decal(body, BACK, (0.02, 0.14, 0.5, 0.95), "taillight"),
              Decal(body, BACK, (0.86, 0.98, 0.5, 0.95), "taillight")]
    for face in (LEFT, RIGHT):
        decals.append(Decal(cab, face, (0.02, 0.2, 0.1, 0.85), "glass"))
    return Mesh(tuple(parts), tuple(decals))


def _truck(length: float, width: float, height: float) -> Mesh:
    """Box truck: cab at the front (windscreen, grille), taller cargo box behind."""
    hl = length / 2
    parts = _wheels(length, width - 0.1, 0.5, 0.3, (hl - 1.3, -hl + 1.6, -hl + 2.7))
    nw = len(parts)
    parts.append(Part(hexahedron(-hl + 0.3, hl - 0.1, 2.0, 0.5, 1.05), "dark", 1))
    cab_x0 = hl - 2.2
    parts.append(Part(hexahedron(cab_x0, hl, width - 0.15, 0.45, height - 0.3,
                                 x1_top=hl - 0.2, w_top=width - 0.3), "body", 2))
    parts.append(Part(hexahedron(-hl, cab_x0 - 0.12, width, 1.05, height), "cargo", 2))
    chassis, cab, box = nw, nw + 1, nw + 2
    decals = [Decal(cab, FRONT, (0.06, 0.94, 0.56, 0.93), "glass"),
              Decal(cab, FRONT, (0.28, 0.72, 0.1, 0.42), "dark"),
              Decal(cab, FRONT, (0.04, 0.2, 0.1, 0.24), "headlight"),
              Decal(cab, FRONT, (0.8, 0.96, 0.1, 0.24), "headlight"),
              Decal(box, BACK, (0.495, 0.505, 0.03, 0.97), "dark"),
              Decal(chassis, BACK, (0.0, 0.18, 0.2, 0.8), "taillight"),
              Decal(chassis, BACK, (0.82, 1.0, 0.2, 0.8), "taillight")]
    for face in (LEFT, RIGHT):
        decals.append(Decal(cab, face, (0.06, 0.55, 0.55, 0.9), "glass"))
    return Mesh(tuple(parts), tuple(decals))


@functools.cache
def vehicle_class(name: str) -> VehicleClass:
    """The built-in classes: truck, van, suv, sedan, compact."""
    specs = {
        "truck": (2.5, 8.0, 3.2, lambda w, ln, h: _truck(ln, w, h)),
        "van": (2.0, 5.2, 2.3, lambda w, ln, h: _van(ln, w, h)),
        "suv": (1.9, 4.7, 1.75, lambda w, ln, h: _car(ln, w, h, shoulder=1.05, hood=1.05,
                                                      rake=0.7, trunk=0.2, rear_rake=0.15,
                                                      wheel_r=0.37)),
        "sedan": (1.8, 4.5, 1.45, lambda w, ln, h: _car(ln, w, h, shoulder=0.92, hood=1.3,
                                                        rake=0.75, trunk=0.85, rear_rake=0.55,
                                                        wheel_r=0.32)),
        "compact": (1.75, 4.2, 1.45, lambda w, ln, h: _car(ln, w, h, shoulder=0.9, hood=1.1,
                                                           rake=0.7, trunk=0.55,
                                                           rear_rake=0.45, wheel_r=0.31)),
    }
    if name not in specs:
        raise ConfigError(f"vehicle class {name!r} unknown; expected one of {sorted(specs)!r}")
    w, ln, h, build = specs[name]
    mesh = build(w, ln, h)
    return VehicleClass(name, w, ln, round(mesh.height_m, 3), mesh)


#: vehicle_id -> class name (the paper's five vehicles; vehicle 1 is the truck, 5 a gray car)
FLEET: dict[int, str] = {1: "truck", 2: "van", 3: "suv", 4: "sedan", 5: "compact"}
#: vehicle_id -> base body colour (and cargo-box colour for the truck), BGR
BASE_COLOURS: dict[int, dict[str, tuple[float, float, float]]] = {
    1: {"body": (45.0, 45.0, 175.0), "cargo": (228.0, 230.0, 232.0)},
    2: {"body": (232.0, 234.0, 236.0)},
    3: {"body": (110.0, 60.0, 25.0)},
    4: {"body": (30.0, 30.0, 32.0)},
    5: {"body": (140.0, 140.0, 142.0)},
}


def fleet_appearance(vehicle_id: int, rng: np.random.Generator) -> Appearance:
    """The vehicle's colours with a small per-run variation (dirt, paint, exposure)."""
    if vehicle_id not in BASE_COLOURS:
        raise ConfigError(f"vehicle_id {vehicle_id!r}; expected one of {sorted(BASE_COLOURS)!r}")
    out = {}
    for role, bgr in BASE_COLOURS[vehicle_id].items():
        jitter = 1.0 + rng.normal(0.0, 0.04, 3)
        out[role] = tuple(float(np.clip(c * j, 0, 255))
                          for c, j in zip(bgr, jitter, strict=True))
    return Appearance(out)


#: synthetic class name (fleet, catalogue, distractors) -> road-user class (rp.road_users):
#: the value written to the ``class`` column of ``uav_tracks.csv``
ROAD_USER_CLASS: dict[str, str] = {
    "compact": "car", "sedan": "car", "suv": "car", "pickup": "car", "van": "car",
    "bus": "bus", "truck": "truck", "pedestrian": "pedestrian", "bicycle": "bicycle"}


def road_user_class(name: str) -> str:
    """The road-user class of a synthetic class name (:data:`ROAD_USER_CLASS`)."""
    if name not in ROAD_USER_CLASS:
        raise ConfigError(f"synthetic class {name!r} has no road-user class; expected one of "
                          f"{sorted(ROAD_USER_CLASS)!r}")
    return ROAD_USER_CLASS[name]


# ------------------------------------------------------------------------ other objects
#: (width, length, height) of the pedestrian mesh's footprint box, metres (torso 0.5 wide,
#: 0.3 deep along the walking direction)
PEDESTRIAN_SIZE_M = (0.5, 0.3, 1.75)


@functools.cache
def pedestrian_mesh() -> Mesh:
    """0.5 x 0.3 x 1.75 m: legs, torso (role 'clothes'), head."""
    return Mesh((Part(hexahedron(-0.13, 0.13, 0.34, 0.0, 0.85), "trousers", 1),
                 Part(hexahedron(-0.15, 0.15, 0.5, 0.85, 1.5, w_top=0.42), "clothes", 2),
                 Part(hexahedron(-0.1, 0.1, 0.2, 1.52, 1.75), "skin", 2)))


@functools.cache
def pole_mesh(height_m: float = 6.0) -> Mesh:
    """Traffic-signal pole with a signal head on top."""
    return Mesh((Part(hexahedron(-0.13, 0.13, 0.26, 0.0, height_m), "pole", 1),
                 Part(hexahedron(0.13, 0.5, 0.36, height_m - 1.3, height_m - 0.2), "signal", 2)))


@functools.cache
def tree_mesh(height_m: float = 7.0, crown_m: float = 3.6) -> Mesh:
    """Trunk and a tapered crown."""
    c = crown_m / 2
    return Mesh((Part(hexahedron(-0.2, 0.2, 0.4, 0.0, 2.4), "bark", 1),
                 Part(hexahedron(-c, c, crown_m, 2.0, 0.55 * height_m, x0_top=-1.1 * c,
                                 x1_top=1.1 * c, w_top=1.1 * crown_m), "foliage", 2),
                 Part(hexahedron(-1.1 * c, 1.1 * c, 1.1 * crown_m, 0.55 * height_m, height_m,
                                 x0_top=-0.35 * c, x1_top=0.35 * c, w_top=0.35 * crown_m),
                      "foliage", 3)))
