"""Pedestrian layouts of the site twin (issue 17): the first layout ("near") stays exactly as it
was; the "site" layout spreads walkers and groups over every sidewalk stretch out to the grid,
its crossers walk up, wait a few seconds at most and walk on, and it has more cyclists."""

from __future__ import annotations

import csv
import hashlib
import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from roadside_perception.cli.synth import camera_config
from roadside_perception.cli.synth import run as synth
from roadside_perception.errors import ConfigError
from roadside_perception.synth.recorder import RunConfig, run_complete
from roadside_perception.synth.scene import SceneConfig
from roadside_perception.synth.traffic import (
    CYCLISTS,
    Walker,
    build_traffic,
    kerbs,
    sidewalk_stretches,
    walkers,
)
from roadside_perception.synth.vehicles import Appearance

EXTENT = (-24.0, 40.0, -24.0, 40.0)          # the standard site's grid
T0, T1 = -4.0, 31.0                          # a 30 s twin run's time span
T = np.arange(T0, T1, 0.25)

# sha256 of a near-layout twin run (walkers, crossers, cyclists) rendered by the code before the
# layouts existed (commit b4794d0): the default layout must not change a byte
NEAR_GOLDEN = {
    "bag/bag.mcap": "02ff36ca7dcf14c6d008b2c47cc08061f6bccb1699b1eec16b723906dded50ca",
    "bag/metadata.yaml": "45679c0b04f4bd3da6235b83e8623f91de63c0a0491dfd6ffac6696ab42e91a3",
    "calibration.yaml": "17704e7c527a5ad4ca4bb38bbe790ad9e86f9296ef565a52fbc252570f16220c",
    "run.json": "c134cc3e499b66e44b48f5004e93ad6e0749f96efccdf1e3bcfdacf23ed98600",
    "truth.csv": "9b78abe89ff951505c2040baa89043c4f7ac49fec9077d5859c56c596a7a7835",
    "uav_tracks.csv": "8ae08e66048513f8b6df80828fb0946f9461874b0d115b94ca5027efb0ddd932",
}


def _people(layout: str, runs: range = range(1, 41)) -> list[list[Walker]]:
    return [walkers(SceneConfig(), np.random.default_rng([0, 10, r, 6]), T0, T1, layout=layout,
                    extent_m=EXTENT) for r in runs]


def _samples(layout: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, speed of every pedestrian at every time T inside the grid, over 40 runs."""
    tracks = [w.track(T) for run in _people(layout) for w in run]
    x = np.concatenate([t[0] for t in tracks])
    y = np.concatenate([t[1] for t in tracks])
    v = np.concatenate([np.hypot(t[3], t[4]) for t in tracks])
    inside = (x >= EXTENT[0]) & (x <= EXTENT[1]) & (y >= EXTENT[2]) & (y <= EXTENT[3])
    return x[inside], y[inside], v[inside]


def _on_stretch(x: np.ndarray, y: np.ndarray, leg: str, across: float) -> tuple[np.ndarray, ...]:
    """(on the sidewalk, distance out along the leg) of each sample (standard, unskewed site)."""
    sgn = 1.0 if leg in "NE" else -1.0
    along, off = (sgn * x, y) if leg in "EW" else (sgn * y, x)
    return np.abs(off - across) < 1.2, along


def test_stretches_reach_the_grid_on_every_sidewalk() -> None:
    got = {(leg, across): (lo, hi) for leg, across, lo, hi in
           sidewalk_stretches(SceneConfig(), EXTENT)}
    assert set(got) == {(leg, s * 9.4) for leg in "NESW" for s in (-1.0, 1.0)}
    for (leg, _), (lo, hi) in got.items():
        assert lo == pytest.approx(9.5)                         # from the crosswalk ...
        assert hi == pytest.approx(43.0 if leg in "NE" else 27.0)   # ... to the grid + 3 m
    t = sidewalk_stretches(SceneConfig(missing_leg="W"), EXTENT)
    assert {leg for leg, *_ in t} == {"N", "E", "S"}
    assert sidewalk_stretches(SceneConfig(), (100.0, 120.0, 100.0, 120.0)) == []


def test_site_layout_spreads_pedestrians_over_every_stretch() -> None:
    x, y, _ = _samples("site")
    for leg, across, lo, hi in sidewalk_stretches(SceneConfig(), EXTENT):
        on, along = _on_stretch(x, y, leg, across)
        edges = np.arange(lo, hi - 5.0 + 1e-9, 5.0)            # 5 m bins inside the grid
        counts = np.histogram(along[on], np.append(edges, edges[-1] + 5.0))[0]
        # every 5 m of every sidewalk, the far ones and those at the image sides too, gets
        # pedestrians, and no stretch is thin (the first layout: 3-10x fewer far out)
        assert counts.min() > 0.5 * counts.mean() > 100, (leg, across, counts)
    xn, yn, _ = _samples("near")
    on, along = _on_stretch(xn, yn, "E", -9.4)
    on_s, along_s = _on_stretch(x, y, "E", -9.4)
    far = ((along > 30) & (along < 40) & on).sum()
    far_s = ((along_s > 30) & (along_s < 40) & on_s).sum()
    assert far_s > 3 * far                                     # the far right-hand sidewalk


def test_site_layout_has_short_kerb_waits() -> None:
    _, _, v = _samples("site")
    _, _, v_near = _samples("near")
    assert np.mean(v_near < 0.1) > 0.2        # first layout: crossers stand for long
    assert np.mean(v < 0.1) < 0.03            # site: a wait of 0-4 s before a crossing
    for run in _people("site"):
        for w in run:
            parts = w.parts()
            waits = [b.t_start_s - a.t_stop_s for a, b in zip(parts, parts[1:], strict=False)]
            assert all(0.0 <= d <= 4.0 for d in waits)
            assert parts[0].t_start_s <= T0 and parts[-1].t_stop_s >= T1 - 1e-9


def test_site_layout_walks_continuously_and_crosses() -> None:
    crossed = 0
    dt = T[1] - T[0]
    for run in _people("site"):
        for w in run:
            x, y, yaw, vx, vy = w.track(T)
            step = np.hypot(np.diff(x), np.diff(y))
            speed = max(np.hypot(*p.vel_mps) for p in w.parts())
            assert np.all(step <= speed * dt + 1e-9)          # no jumps between the parts
            for k, t in enumerate(T):                         # track() == pose() == the renderer
                assert w.pose(float(t)) == pytest.approx((x[k], y[k], yaw[k]), abs=1e-9)
            if len(w.parts()) == 3:                           # a crosser: over the road
                crossed += 1
                over = w.parts()[1]
                end = over.end_m
                assert np.hypot(end[0] - over.p0_m[0], end[1] - over.p0_m[1]) == \
                    pytest.approx(18.8, abs=1e-6)
                assert max(abs(v) for v in over.p0_m) > 8.5   # at a crosswalk, 8.7-10.3 m out
    assert crossed >= 40


def test_site_layout_has_groups_walking_together() -> None:
    pairs = 0
    for run in _people("site"):
        for i, a in enumerate(run):
            for b in run[i + 1:]:
                if a.vel_mps != b.vel_mps or len(a.parts()) > 1:
                    continue
                d = np.hypot(a.p0_m[0] - b.p0_m[0], a.p0_m[1] - b.p0_m[1])
                assert d >= 0.79                              # never inside each other
                pairs += d < 1.5
    assert pairs >= 20


def test_site_layout_has_more_cyclists() -> None:
    n = {layout: [len(build_traffic(r, 0, 4.0, density="sparse", vru_layout=layout).others)
                  for r in range(1, 9)] for layout in ("near", "site")}
    assert min(n["site"]) >= 1 and max(n["site"]) <= CYCLISTS["site"][1]
    assert sum(n["site"]) > 1.8 * sum(n["near"])


def test_layout_and_walker_errors() -> None:
    with pytest.raises(ConfigError, match="vru_layout 'site'.*random traffic and distractors"):
        RunConfig(10, 1, traffic="random", vru_layout="site")
    with pytest.raises(ConfigError, match="vru_layout 'far'"):
        RunConfig(10, 1, traffic="random", distractors=True, vru_layout="far")
    with pytest.raises(ConfigError, match="needs extent_m"):
        walkers(SceneConfig(), np.random.default_rng(0), 0.0, 5.0, layout="site")
    with pytest.raises(ConfigError, match="vru_layout 'x'"):
        build_traffic(1, 0, 5.0, vru_layout="x")
    app = Appearance({"clothes": (1.0, 2.0, 3.0)})
    nxt = Walker((1.0, 0.5), (0.0, 1.0), 2.0, 3.0, app)
    with pytest.raises(ConfigError, match="expected where this part stops"):
        Walker((0.0, 0.0), (1.0, 0.0), 0.0, 1.0, app, then=nxt)      # ends at (1, 0)
    with pytest.raises(ConfigError, match="t >= 1.0"):
        Walker((0.0, 0.0), (1.0, 0.5), 0.0, 1.0, app,
               then=Walker((1.0, 0.5), (0.0, 1.0), 0.5, 3.0, app))
    assert "vru_layout" not in RunConfig(10, 1, traffic="random", distractors=True).to_dict()
    assert RunConfig(10, 1, traffic="random", distractors=True,
                     vru_layout="site").to_dict()["vru_layout"] == "site"


def test_near_layout_run_stays_byte_identical(tmp_path: Path) -> None:
    assert synth(out=tmp_path, traffic="random", look="random", distractors=True, runs=[3],
                 duration_s=2.0, fps=2.0, width=160, height=120) == 0
    d = tmp_path / "s10_r3"
    got = {p.relative_to(d).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
           for p in sorted(d.rglob("*")) if p.is_file()}
    assert got == NEAR_GOLDEN


@pytest.mark.parametrize("layout", ["site", "site_waits"])
def test_site_layout_run_has_pedestrian_truth(tmp_path: Path, layout: str) -> None:
    assert synth(out=tmp_path, traffic="random", look="random", distractors=True, runs=[3],
                 duration_s=2.0, fps=2.0, width=160, height=120, vru_layout=layout) == 0
    d = tmp_path / "s10_r3"
    meta = json.loads((d / "run.json").read_text())
    assert meta["generator"]["vru_layout"] == layout
    with (d / "truth.csv").open() as f:
        peds = [r for r in csv.DictReader(f) if r["class"] == "pedestrian"]
    n_walkers = len(walkers(SceneConfig(), np.random.default_rng([0, 10, 3, 6]), -4.0, 3.0,
                            layout=layout, extent_m=EXTENT))
    assert len({r["vehicle_id"] for r in peds}) == n_walkers
    assert {r["vehicle_id"] for r in peds} == \
        {str(u["vehicle_id"]) for u in meta["road_users"] if u["class"] == "pedestrian"}
    # a second run with the same settings is complete and skipped; 'near' is another run
    cfg = RunConfig(10, 3, duration_s=2.0, fps=2.0, traffic="random", look="random",
                    distractors=True, vru_layout=layout,
                    camera=camera_config(160, 120, False, 8.0, None))
    assert run_complete(d, cfg)
    assert not run_complete(d, RunConfig(10, 3, duration_s=2.0, fps=2.0, traffic="random",
                                         look="random", distractors=True,
                                         camera=cfg.camera))


def test_site_waits_layout_adds_long_kerb_waits_over_every_kerb() -> None:
    # the same run's site pedestrians first, unchanged: the site data stay reproducible
    site, waits = _people("site"), _people("site_waits")
    for a, b in zip(site, waits, strict=True):
        assert [(w.p0_m, w.vel_mps, w.t_start_s) for w in b[:len(a)]] == \
            [(w.p0_m, w.vel_mps, w.t_start_s) for w in a]
        assert 1 <= len(b) - len(a) <= 3
    _, _, v_site = _samples("site")
    _, _, v = _samples("site_waits")
    # standing people: site ~1 %, near ~30 % of the in-grid pedestrian time (above)
    assert np.mean(v_site < 0.1) < 0.03 < 0.05 < np.mean(v < 0.1) < 0.2
    at_kerb = Counter()
    for a, b in zip(site, waits, strict=True):
        for w in b[len(a):]:
            parts = w.parts()
            assert len(parts) == 3 and parts[0].t_start_s <= T0
            wait = parts[1].t_start_s - parts[0].t_stop_s
            assert 0.0 <= wait <= 30.0
            x, y = parts[1].p0_m                               # where it waits: a kerb
            on_line = [abs(abs(c) - 9.4) < 1e-6 for c in (x, y)]   # a sidewalk centre line
            along = abs(y) if on_line[0] else abs(x)                # ... at a crosswalk
            assert any(on_line) and 8.6 < along < 10.4, (x, y)
            at_kerb[(np.sign(x), np.sign(y), on_line[0])] += 1   # corner, which leg
            if wait >= 8.0:                                    # a long wait, in the run
                ts = T[(T > parts[0].t_stop_s) & (T < parts[1].t_start_s)]
                if len(ts):
                    assert np.all(np.hypot(*w.track(ts)[3:5]) == 0.0)
    # every crosswalk end of the four-way site gets waiters (2 per corner, 8 in all), none
    # a place prior: the least used has at least a third of the mean
    assert len(at_kerb) == 8 and min(at_kerb.values()) > np.mean(list(at_kerb.values())) / 3
    assert kerbs(SceneConfig(crosswalks=False)) == []
    assert len(kerbs(SceneConfig(missing_leg="W"))) == 6
