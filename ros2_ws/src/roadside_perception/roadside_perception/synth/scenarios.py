"""The paper's experiment: five vehicles, four scenarios, five runs each.

- Scenario 1: straight crossings (east-west first, then north-south after a stop).
- Scenario 2: left and right turns.
- Scenario 3: out-of-context set: turning movements that appear in no other scenario
  (S->W and N->E left turns, E->N right turn) plus two straight crossings.
- Scenario 4: following and standing: a truck-led platoon of three with a stop at the line,
  one vehicle standing for the whole run, one standing and then crossing.

Runs (1..5) vary the start timing (+-1 s), desired speeds (within 0..15 m/s), the lateral
position within the lane (+-0.4 m, plus a slow +-0.08 m sway) and the hold times; they are a
pure function of (seed, scenario, run). Times are on the roadside clock of the run (frame 0 at
t = 0); vehicles are placed so that moving ones start far outside the camera's view.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ConfigError
from .motion import V_MAX, Plan, Trajectory, simulate
from .paths import Movement, build_path
from .scene import SceneConfig
from .vehicles import FLEET, Appearance, VehicleClass, vehicle_class

__all__ = ["SCENARIOS", "RUNS", "Spec", "scenario_specs", "ScenarioRun", "build_scenario",
           "movements_of"]

SCENARIOS = (1, 2, 3, 4)
RUNS = (1, 2, 3, 4, 5)
STANDING = float("inf")
A_MAX = {"truck": 1.0, "van": 1.4, "suv": 1.8, "sedan": 2.0, "compact": 2.0}


@dataclass(frozen=True)
class Spec:
    """Nominal behaviour of one vehicle in a scenario (before the run's variation).

    ``arrive_s``: when the front would reach the stop line at ``v_mps`` (sets the start);
    ``hold_s``: wait at the stop line until then (``inf``: standing all run, starts there).
    """

    vehicle_id: int
    movement: Movement
    v_mps: float
    arrive_s: float
    hold_s: float | None = None


def _m(frm: str, to: str, lane_in: int = 0, lane_out: int | None = None) -> Movement:
    return Movement(frm, to, lane_in, lane_in if lane_out is None else lane_out)


def scenario_specs(scenario: int) -> tuple[Spec, ...]:
    """The nominal vehicle specs of ``scenario`` (1..4)."""
    table = {
        1: (Spec(1, _m("E", "W", 1), 9.0, 4.5), Spec(3, _m("W", "E", 0), 11.0, 5.0),
            Spec(5, _m("W", "E", 1), 10.0, 6.5), Spec(2, _m("S", "N", 0), 10.0, 7.5, 10.5),
            Spec(4, _m("N", "S", 0), 11.0, 8.5, 11.0)),
        2: (Spec(2, _m("W", "N", 0), 9.0, 4.5), Spec(3, _m("E", "S", 0), 10.0, 5.0),
            Spec(5, _m("W", "S", 1), 10.0, 6.5), Spec(1, _m("S", "E", 1), 8.0, 7.5, 11.0),
            Spec(4, _m("N", "W", 1), 10.0, 8.5, 11.5)),
        3: (Spec(1, _m("S", "W", 0), 8.0, 4.5), Spec(2, _m("N", "E", 0), 9.0, 5.0),
            Spec(3, _m("E", "N", 1), 10.0, 5.5), Spec(4, _m("W", "E", 1), 11.0, 8.5, 11.5),
            Spec(5, _m("E", "W", 0), 10.0, 9.0, 12.0)),
        4: (Spec(1, _m("S", "N", 0), 8.0, 3.0, 5.0), Spec(2, _m("S", "N", 0), 9.0, 4.5),
            Spec(3, _m("S", "N", 0), 10.0, 6.0), Spec(4, _m("N", "S", 1), 8.0, 0.0, STANDING),
            Spec(5, _m("E", "W", 1), 10.0, 0.0, 12.0)),
    }
    if scenario not in table:
        raise ConfigError(f"scenario {scenario!r} unknown; expected one of {SCENARIOS!r}")
    return table[scenario]


def movements_of(scenario: int) -> set[str]:
    """Names of the movements (``'S->W'``) driven in ``scenario`` by vehicles that move."""
    return {s.movement.name for s in scenario_specs(scenario) if s.hold_s != STANDING}


@dataclass(frozen=True, eq=False)
class ScenarioRun:
    """One simulated run: trajectories of the truth vehicles over [t0_s, t1_s].

    ``vehicles`` / ``appearances``: per vehicle id its class and paint when they are not the
    fleet's (random traffic, :mod:`.traffic`); ``others``: simulated road users that are not
    truth vehicles (cyclists); ``info``: how the run was drawn (density, control)."""

    scenario: int
    run: int
    seed: int
    trajectories: tuple[Trajectory, ...]
    t0_s: float
    t1_s: float
    vehicles: Mapping[int, VehicleClass] | None = None
    appearances: Mapping[int, Appearance] | None = None
    others: tuple[Trajectory, ...] = ()
    info: dict[str, Any] = field(default_factory=dict)

    def vehicle(self, vehicle_id: int, class_name: str) -> VehicleClass:
        """The class (box and mesh) of a truth vehicle."""
        if self.vehicles is not None and vehicle_id in self.vehicles:
            return self.vehicles[vehicle_id]
        return vehicle_class(class_name)


def _plan(cfg: SceneConfig, spec: Spec, rng: np.random.Generator, t0_s: float,
          t1_s: float) -> Plan:
    vc = vehicle_class(FLEET[spec.vehicle_id])
    v = float(np.clip(spec.v_mps * rng.uniform(0.8, 1.2), 4.0, V_MAX - 0.5))
    offset = float(rng.uniform(-0.4, 0.4))
    if vc.name == "truck":
        offset *= 0.3                       # a 2.5 m truck has little room in a 3.5 m lane
    path = build_path(cfg, spec.movement, offset, float(rng.uniform(0.0, 0.08)),
                      float(rng.uniform(0, 2 * np.pi)), exit_m=60.0 + V_MAX * (t1_s - t0_s))
    arrive = spec.arrive_s + float(rng.uniform(-1.0, 1.0))
    hold = spec.hold_s
    if hold is not None and np.isfinite(hold):
        hold += float(rng.uniform(-0.7, 0.7))
    standing = spec.arrive_s <= 0.0 and hold is not None
    front_stop = path.stop_s_m - 0.8
    if standing:
        s0, v0 = front_stop - vc.length_m / 2, 0.0
    else:
        s0 = max(vc.length_m, front_stop - vc.length_m / 2 - v * (arrive - t0_s))
        v0 = float(np.clip(v * rng.uniform(0.85, 1.1), 3.0, V_MAX - 0.5))
    return Plan(spec.vehicle_id, vc.name, vc.length_m, vc.width_m, path, v, s0, v0,
                A_MAX[vc.name], hold)


def _spread_queue(plans: list[Plan]) -> list[Plan]:
    """Keep vehicles that start in the same lane at least a safe gap apart."""
    out = list(plans)
    order = sorted(range(len(out)), key=lambda i: -out[i].s0_m)
    for a_i, b_i in zip(order, order[1:], strict=False):
        a, b = out[a_i], out[b_i]
        if (a.path.movement.frm, a.path.movement.lane_in) != \
                (b.path.movement.frm, b.path.movement.lane_in):
            continue
        need = (a.length_m + b.length_m) / 2 + 4.0 + 1.5 * b.v0_mps
        if a.s0_m - b.s0_m < need:
            out[b_i] = Plan(b.vehicle_id, b.class_name, b.length_m, b.width_m, b.path,
                            b.v_des_mps, max(0.0, a.s0_m - need), b.v0_mps, b.a_max_mps2,
                            b.hold_until_s)
    return out


def build_scenario(scenario: int, run: int, seed: int, duration_s: float,
                   cfg: SceneConfig | None = None, lead_s: float = 4.0) -> ScenarioRun:
    """Plans and simulates one run over [-lead_s, duration_s + 1] seconds."""
    if run < 1:
        raise ConfigError(f"run {run!r}; expected >= 1")
    if not 0 < duration_s <= 600:
        raise ConfigError(f"duration_s {duration_s!r}; expected in (0, 600]")
    cfg = cfg or SceneConfig()
    rng = np.random.default_rng([seed, scenario, run, 1])
    t0, t1 = -float(lead_s), float(duration_s) + 1.0
    plans = [_plan(cfg, spec, rng, t0, t1) for spec in scenario_specs(scenario)]
    plans = _spread_queue(sorted(plans, key=lambda p: p.vehicle_id))
    trajs = simulate(plans, t0, t1, box_half_m=cfg.box_half_m + 0.5)
    return ScenarioRun(scenario, run, seed, tuple(trajs), t0, t1)


def footprints_overlap(run: ScenarioRun, t_s: Sequence[float]) -> list[tuple[float, int, int]]:
    """(t, id_a, id_b) for every pair of vehicles whose footprints intersect at a time in t_s
    (separating-axis test on the oriented rectangles); used by the tests."""
    hits = []
    states = [tr.states(np.asarray(t_s)) for tr in run.trajectories]
    for k, t in enumerate(t_s):
        rects = []
        for tr, st in zip(run.trajectories, states, strict=True):
            c, s = np.cos(st.yaw_rad[k]), np.sin(st.yaw_rad[k])
            rects.append((np.array([st.x_m[k], st.y_m[k]]), np.array([[c, s], [-s, c]]),
                          np.array([tr.plan.length_m / 2, tr.plan.width_m / 2])))
        for i in range(len(rects)):
            for j in range(i + 1, len(rects)):
                if _sat(rects[i], rects[j]):
                    hits.append((float(t), run.trajectories[i].plan.vehicle_id,
                                 run.trajectories[j].plan.vehicle_id))
    return hits


def _sat(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> bool:
    d = b[0] - a[0]
    for axes in (a[1], b[1]):
        for ax in axes:
            ra = np.sum(a[2] * np.abs(a[1] @ ax))
            rb = np.sum(b[2] * np.abs(b[1] @ ax))
            if abs(d @ ax) > ra + rb:
                return False
    return True
