"""Synthetic scenarios: kinematic plausibility, scenario content, determinism, paths."""

from __future__ import annotations

import numpy as np
import pytest
from roadside_perception.errors import ConfigError
from roadside_perception.geometry import angle_diff
from roadside_perception.synth.paths import Movement, build_path, turn_kind
from roadside_perception.synth.scenarios import (
    STANDING,
    build_scenario,
    footprints_overlap,
    movements_of,
    scenario_specs,
)
from roadside_perception.synth.scene import SceneConfig, lane_offset_m

DURATION_S = 20.0
DT = 0.1


@pytest.fixture(scope="module", params=[(1, 1), (2, 3), (3, 5), (4, 2), (4, 5)],
                ids=lambda p: f"s{p[0]}_r{p[1]}")
def sim(request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    scenario, run = request.param
    return build_scenario(scenario, run, seed=0, duration_s=DURATION_S)


def test_speed_and_acceleration_bounded(sim) -> None:  # type: ignore[no-untyped-def]
    t = np.arange(0.0, DURATION_S, DT)
    for tr in sim.trajectories:
        st = tr.states(t)
        assert st.speed_mps.max() <= 15.0 and st.speed_mps.min() >= 0.0
        accel = np.diff(st.speed_mps) / DT
        assert np.abs(accel).max() < 4.0, (tr.plan.vehicle_id, np.abs(accel).max())
        jerk = np.diff(tr.a_mps2) / (tr.t_s[1] - tr.t_s[0])
        assert np.abs(jerk).max() <= 20.0 + 1e-9


def test_yaw_follows_velocity_direction(sim) -> None:  # type: ignore[no-untyped-def]
    t = np.arange(0.0, DURATION_S, DT)
    for tr in sim.trajectories:
        st = tr.states(t)
        dx, dy = np.diff(st.x_m), np.diff(st.y_m)
        moving = np.hypot(dx, dy) / DT > 0.5
        if not moving.any():
            continue
        heading = np.arctan2(dy, dx)[moving]
        mid_yaw = st.yaw_rad[:-1][moving] + 0.5 * angle_diff(st.yaw_rad[1:], st.yaw_rad[:-1])[
            moving]
        assert np.degrees(np.abs(angle_diff(heading, mid_yaw))).max() < 2.0
        # velocity components and yaw rate are consistent with the pose track too
        assert np.allclose(st.vx_mps, st.speed_mps * np.cos(st.yaw_rad), atol=1e-9)
        rate = angle_diff(st.yaw_rad[2:], st.yaw_rad[:-2]) / (2 * DT)
        assert np.abs(rate - st.yaw_rate_rps[1:-1]).max() < 0.05


def test_no_two_vehicles_overlap(sim) -> None:  # type: ignore[no-untyped-def]
    hits = footprints_overlap(sim, np.arange(-3.0, DURATION_S, 0.1))
    assert hits == []


def test_moving_vehicles_enter_and_leave(sim) -> None:  # type: ignore[no-untyped-def]
    specs = {s.vehicle_id: s for s in scenario_specs(sim.scenario)}
    for tr in sim.trajectories:
        st = tr.states(np.arange(0.0, DURATION_S, DT))
        r = np.hypot(st.x_m, st.y_m)
        if specs[tr.plan.vehicle_id].arrive_s > 0:        # not standing at the start
            assert r[0] > 30.0, (tr.plan.vehicle_id, r[0])
            assert r.min() < 12.0                         # crosses the intersection
            assert st.speed_mps.max() > 3.0
        if specs[tr.plan.vehicle_id].hold_s == STANDING:
            assert st.speed_mps.max() == 0.0


def test_scenario_structure() -> None:
    assert {turn_kind(s.movement) for s in scenario_specs(1)} == {"straight"}
    assert {turn_kind(s.movement) for s in scenario_specs(2)} == {"left", "right"}
    s4 = scenario_specs(4)
    assert any(s.hold_s == STANDING for s in s4)
    assert len({s.movement.name for s in s4 if s.movement.frm == "S"}) == 1   # a platoon
    new = movements_of(3) - (movements_of(1) | movements_of(2) | movements_of(4))
    assert len(new) >= 3 and all(turn_kind(Movement(*m.split("->"))) != "straight" for m in new)
    for s in (1, 2, 3, 4):
        specs = scenario_specs(s)
        assert sorted(x.vehicle_id for x in specs) == [1, 2, 3, 4, 5]


def test_runs_differ_and_repeat() -> None:
    a = build_scenario(2, 1, seed=3, duration_s=5.0)
    b = build_scenario(2, 1, seed=3, duration_s=5.0)
    c = build_scenario(2, 2, seed=3, duration_s=5.0)
    for ta, tb, tc in zip(a.trajectories, b.trajectories, c.trajectories,
                          strict=True):
        assert np.array_equal(ta.s_m, tb.s_m) and np.array_equal(ta.plan.path.xy_m,
                                                                   tb.plan.path.xy_m)
        assert not np.allclose(ta.plan.path.xy_m[:100], tc.plan.path.xy_m[:100])


@pytest.mark.parametrize("m", [Movement("W", "E", 1, 1), Movement("S", "W", 0, 0),
                               Movement("E", "N", 1, 1)], ids=lambda m: m.name)
def test_path_follows_lane_centres(m: Movement) -> None:
    cfg = SceneConfig()
    p = build_path(cfg, m, offset_m=0.3)
    x, y, psi, _ = p.at(np.array([50.0, p.length_m - 50.0]))
    entry = {"W": -y[0], "E": y[0], "S": x[0], "N": -x[0]}[m.frm]     # right of travel
    assert entry == pytest.approx(lane_offset_m(cfg, m.lane_in) - 0.3, abs=0.02)
    turn = np.degrees(psi[1] - psi[0])
    assert turn == pytest.approx({"straight": 0, "left": 90, "right": -90}[turn_kind(m)],
                                 abs=1.0)
    kappa = np.abs(p.kappa_per_m)
    assert kappa.max() < 1 / 6.0 and np.abs(np.diff(p.kappa_per_m)).max() < 0.01


def test_bad_inputs_raise() -> None:
    with pytest.raises(ConfigError, match="legs must be"):
        Movement("N", "X")
    with pytest.raises(ConfigError, match="scenario 7"):
        scenario_specs(7)
    with pytest.raises(ConfigError, match="duration_s"):
        build_scenario(1, 1, 0, duration_s=-1.0)
