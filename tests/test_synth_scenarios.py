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



def _two_in_a_lane(car_following: str, gap_m: float, v_lead: float,
                   lead_held: bool) -> list:  # type: ignore[type-arg]
    """A leader ``gap_m`` (bumper to bumper) ahead of a follower at 10 m/s in one lane."""
    from roadside_perception.synth.motion import Plan, simulate

    cfg = SceneConfig()
    path = build_path(cfg, Movement("W", "E", 0, 0))
    s_lead = path.stop_s_m - 0.8 - 2.25 - 2.0 if lead_held else 100.0
    lead = Plan(1, "sedan", 4.5, 1.8, path, max(v_lead, 1.0), s_lead, v_lead, 2.0,
                float("inf") if lead_held else None)
    follow = Plan(2, "sedan", 4.5, 1.8, path, 10.0, s_lead - 4.5 - gap_m, 10.0, 2.0)
    return simulate([lead, follow], 0.0, 15.0, car_following=car_following)


def test_acc_brakes_like_a_driver_where_the_idm_brakes_in_an_emergency() -> None:
    """Treiber & Kesting's ACC model vs the IDM: toward a standing queue seen from afar both
    stop without touching it within AASHTO's 3.4 m/s²; when a slower vehicle appears 8 m
    ahead (a cut-in, or crossing traffic entering the lane) the IDM brakes at the emergency
    clip, the ACC within the comfortable range."""
    hardest = {}
    for model in ("idm", "acc"):
        for case, args in (("queue", (60.0, 0.0, True)), ("cut-in", (8.0, 7.0, False))):
            lead, follow = _two_in_a_lane(model, *args)
            gap = lead.s_m - follow.s_m - 4.5  # bumper to bumper (one path, one length)
            assert gap.min() > 1.0, (model, case, gap.min())  # no crash
            hardest[model, case] = float(-follow.a_mps2.min())
        assert _two_in_a_lane(model, 60.0, 0.0, True)[1].v_mps[-1] < 0.05  # queued: stands
    assert max(hardest["idm", "queue"], hardest["acc", "queue"]) < 3.4, hardest
    assert hardest["acc", "cut-in"] < 3.4 < 5.0 < hardest["idm", "cut-in"], hardest


def test_car_following_model_is_checked_and_idm_stays_the_default() -> None:
    from roadside_perception.synth import motion

    with pytest.raises(ConfigError, match="car_following"):
        motion.simulate([], 0.0, 1.0, car_following="gipps")
    a = _two_in_a_lane("idm", 8.0, 7.0, False)
    b = motion.simulate([a[0].plan, a[1].plan], 0.0, 15.0)  # the rendered runs' default
    np.testing.assert_array_equal(a[1].s_m, b[1].s_m)
