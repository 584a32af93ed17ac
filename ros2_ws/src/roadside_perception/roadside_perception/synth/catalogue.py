"""A randomised vehicle catalogue for the site twin: sizes, body shapes, classes and paint.

The twin stands for a simulator that never matches the flown vehicles exactly, so every draw
of :func:`random_vehicle` is a new vehicle: dimensions are uniform within a class's range and
the body proportions (bonnet, windscreen rake, boot, wheel size) vary with them. A draw whose
box is within :data:`FLEET_TOLERANCE_M` of one of the five vehicles of the paper's scenarios
(:data:`rp.synth.vehicles.FLEET`) on every side is redrawn, and the paint is never a fleet base
colour (:func:`random_paint` draws from a palette of common car colours with per-vehicle
jitter), so a gain on the standard scenarios' test runs cannot come from having rendered the
flown vehicles.

Classes (``CLASS_RANGES``): compact, sedan, suv, pickup, van, bus, truck; each
:class:`CatalogueVehicle` is a :class:`~rp.synth.vehicles.VehicleClass` (``name`` = class,
truth width/length/height = the drawn box) plus its :class:`~rp.synth.vehicles.Appearance`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .vehicles import (
    BACK,
    FLEET,
    FRONT,
    LEFT,
    RIGHT,
    Appearance,
    Decal,
    Mesh,
    Part,
    VehicleClass,
    _car,
    _truck,
    _van,
    _wheels,
    hexahedron,
    vehicle_class,
)

__all__ = ["CLASS_RANGES", "CLASS_WEIGHTS", "CatalogueVehicle", "random_vehicle",
           "random_paint", "FLEET_TOLERANCE_M", "A_MAX_CLASS", "is_fleet_like",
           "cyclist_mesh", "CYCLIST_SIZE_M", "CYCLIST_HEIGHT_M"]

#: (width, length) of a cyclist's footprint, metres
CYCLIST_SIZE_M = (0.6, 1.8)
#: height of the cyclist mesh (rider's head), metres
CYCLIST_HEIGHT_M = 1.78

#: class -> ((w_min, w_max), (l_min, l_max), (h_min, h_max)) metres
CLASS_RANGES: dict[str, tuple[tuple[float, float], ...]] = {
    "compact": ((1.62, 1.80), (3.55, 4.30), (1.40, 1.60)),
    "sedan": ((1.74, 1.92), (4.40, 5.05), (1.38, 1.52)),
    "suv": ((1.80, 2.02), (4.30, 5.15), (1.62, 1.92)),
    "pickup": ((1.85, 2.05), (5.00, 5.90), (1.72, 1.95)),
    "van": ((1.85, 2.10), (4.70, 6.60), (1.90, 2.75)),
    "bus": ((2.45, 2.55), (9.00, 12.50), (2.90, 3.30)),
    "truck": ((2.25, 2.55), (6.50, 10.00), (2.80, 3.60)),
}
#: relative frequency of each class in the traffic
CLASS_WEIGHTS: dict[str, float] = {"compact": 0.2, "sedan": 0.25, "suv": 0.2, "pickup": 0.08,
                                   "van": 0.12, "bus": 0.05, "truck": 0.10}
#: maximum acceleration per class (m/s^2)
A_MAX_CLASS: dict[str, float] = {"compact": 2.0, "sedan": 2.0, "suv": 1.8, "pickup": 1.8,
                                 "van": 1.4, "bus": 1.0, "truck": 1.0}
#: a draw this close to a fleet vehicle in width and length (the label's size) is redrawn
FLEET_TOLERANCE_M = (0.06, 0.2)
#: common car paints (BGR): white, silver, grey, black, blue, red, dark red, green, beige,
#: yellow, orange, dark blue
PALETTE: tuple[tuple[float, float, float], ...] = (
    (238.0, 238.0, 235.0), (185.0, 186.0, 188.0), (110.0, 112.0, 115.0), (22.0, 22.0, 24.0),
    (150.0, 80.0, 30.0), (35.0, 35.0, 190.0), (35.0, 30.0, 110.0), (60.0, 95.0, 40.0),
    (150.0, 185.0, 205.0), (30.0, 200.0, 235.0), (20.0, 110.0, 225.0), (80.0, 40.0, 25.0),
)


@dataclass(frozen=True, eq=False)
class CatalogueVehicle:
    """One drawn vehicle: its class (box + mesh) and paint."""

    vclass: VehicleClass
    appearance: Appearance


def is_fleet_like(width_m: float, length_m: float) -> bool:
    """True when the footprint is within :data:`FLEET_TOLERANCE_M` of a fleet vehicle's."""
    tw, tl = FLEET_TOLERANCE_M
    for name in FLEET.values():
        vc = vehicle_class(name)
        if abs(vc.width_m - width_m) < tw and abs(vc.length_m - length_m) < tl:
            return True
    return False


def random_paint(rng: np.random.Generator) -> tuple[float, float, float]:
    """A palette colour with a per-vehicle tint (never exactly a palette or fleet colour)."""
    base = np.asarray(PALETTE[int(rng.integers(len(PALETTE)))])
    col = base * rng.uniform(0.8, 1.15) + rng.normal(0.0, 8.0, 3)
    return tuple(float(c) for c in np.clip(col, 5.0, 250.0))  # type: ignore[return-value]


def _bus(length: float, width: float, height: float, rng: np.random.Generator) -> Mesh:
    """City bus: one tall box, a window band along both sides, windscreen and rear window."""
    hl = length / 2
    parts = _wheels(length, width - 0.05, 0.5, 0.3, (hl - 2.6, -hl + 3.0))
    nw = len(parts)
    parts.append(Part(hexahedron(-hl, hl, width, 0.35, height, x1_top=hl - 0.1,
                                 w_top=width - 0.06), "body", 1))
    body = nw
    lo = float(rng.uniform(0.42, 0.52))
    decals = [Decal(body, FRONT, (0.05, 0.95, lo, 0.93), "glass"),
              Decal(body, FRONT, (0.05, 0.2, 0.1, 0.2), "headlight"),
              Decal(body, FRONT, (0.8, 0.95, 0.1, 0.2), "headlight"),
              Decal(body, BACK, (0.1, 0.9, 0.55, 0.88), "glass"),
              Decal(body, BACK, (0.03, 0.15, 0.12, 0.3), "taillight"),
              Decal(body, BACK, (0.85, 0.97, 0.12, 0.3), "taillight")]
    n_win = int(rng.integers(4, 7))
    for face in (LEFT, RIGHT):
        for k in range(n_win):
            s0 = 0.04 + k * 0.92 / n_win
            decals.append(Decal(body, face, (s0 + 0.01, s0 + 0.92 / n_win - 0.01, lo, 0.9),
                                "glass"))
    return Mesh(tuple(parts), tuple(decals))


def _mesh(cls: str, w: float, ln: float, h: float, rng: np.random.Generator) -> Mesh:
    u = rng.uniform
    if cls == "bus":
        return _bus(ln, w, h, rng)
    if cls == "truck":
        return _truck(ln, w, h)
    if cls == "van":
        return _van(ln, w, h)
    if cls == "pickup":
        return _car(ln, w, h, shoulder=u(0.95, 1.1), hood=u(1.0, 1.3), rake=u(0.45, 0.65),
                    trunk=u(0.38, 0.46) * ln, rear_rake=u(0.0, 0.08), wheel_r=u(0.36, 0.41))
    shoulder = {"compact": (0.85, 0.95), "sedan": (0.88, 0.98), "suv": (1.0, 1.12)}[cls]
    hood = {"compact": (0.9, 1.2), "sedan": (1.15, 1.45), "suv": (0.95, 1.2)}[cls]
    trunk = {"compact": (0.15, 0.6), "sedan": (0.7, 1.0), "suv": (0.12, 0.3)}[cls]
    wheel = {"compact": (0.29, 0.33), "sedan": (0.31, 0.35), "suv": (0.35, 0.4)}[cls]
    return _car(ln, w, h, shoulder=u(*shoulder), hood=u(*hood), rake=u(0.6, 0.85),
                trunk=u(*trunk), rear_rake=u(0.1, 0.6), wheel_r=u(*wheel))


def random_vehicle(rng: np.random.Generator, cls: str | None = None) -> CatalogueVehicle:
    """A new vehicle of class ``cls`` (drawn by :data:`CLASS_WEIGHTS` when None)."""
    if cls is None:
        names = sorted(CLASS_WEIGHTS)
        p = np.array([CLASS_WEIGHTS[n] for n in names])
        cls = names[int(rng.choice(len(names), p=p / p.sum()))]
    if cls not in CLASS_RANGES:
        raise ConfigError(f"vehicle class {cls!r} unknown; expected one of "
                          f"{sorted(CLASS_RANGES)!r}")
    (w0, w1), (l0, l1), (h0, h1) = CLASS_RANGES[cls]
    for _ in range(100):
        w, ln, h = (round(float(rng.uniform(a, b)), 3) for a, b in ((w0, w1), (l0, l1),
                                                                    (h0, h1)))
        if not is_fleet_like(w, ln):
            break
    mesh = _mesh(cls, w, ln, h, rng)
    colours = {"body": random_paint(rng)}
    if cls == "truck":
        colours["cargo"] = random_paint(rng)
    vc = VehicleClass(cls, w, ln, round(mesh.height_m, 3), mesh)
    return CatalogueVehicle(vc, Appearance(colours))


@functools.cache
def cyclist_mesh() -> Mesh:
    """Bicycle (two thin wheels, frame) and rider (legs, torso in role 'clothes', head)."""
    w = 0.06
    parts = (Part(hexahedron(0.2, 0.9, w, 0.0, 0.68, x0_top=0.35, x1_top=0.75), "tyre", 0),
             Part(hexahedron(-0.9, -0.2, w, 0.0, 0.68, x0_top=-0.75, x1_top=-0.35), "tyre", 0),
             Part(hexahedron(-0.55, 0.6, 0.08, 0.35, 0.8), "dark", 1),
             Part(hexahedron(-0.25, 0.15, 0.34, 0.5, 1.1), "trousers", 1),
             Part(hexahedron(-0.25, 0.2, 0.42, 1.1, 1.55, x1_top=0.05, w_top=0.36), "clothes", 2),
             Part(hexahedron(-0.05, 0.17, 0.2, 1.55, 1.78), "skin", 2))
    return Mesh(parts)
