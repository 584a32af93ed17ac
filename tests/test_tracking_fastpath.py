"""The tracker's fast paths give the reference implementation's outputs.

Pinned on recorded detection sequences: the bundled model's detections of ``bags/sample`` and
``bags/turns`` (``tests/data/detections/*.csv``: the detection CSV plus an ``object_class``
column), replayed through the tracker as ``build_perception`` builds it (the bag's calibration:
field of view and per-detection noise). The IMM's stacked predict / update
(``InteractingMultipleModelFilter.stacked``: all tracks and modes of a frame in one array pass,
``motion.predict_filters`` / ``update_filters``) must give the per-mode filterpy path's tracks
(each track on its own, each mode through filterpy): the same ids and statuses in every frame,
every state to 1e-9. The one-pass functions must give what each filter gives alone, whatever
mix of configs and motion models they get.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from roadside_perception.calibration import load_calibration
from roadside_perception.detection import DETECTION_CSV_COLUMNS, Detection
from roadside_perception.tracking import TrackerConfig, build_tracker
from roadside_perception.tracking import motion as motion_mod
from roadside_perception.tracking.motion import (
    InteractingMultipleModelFilter,
    make_motion_filter,
    predict_filters,
    update_filters,
)

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data" / "detections"
CONFIGS = {
    "default": TrackerConfig(on_time_backwards="reset"),
    "with ct": TrackerConfig(on_time_backwards="reset",
                             imm_modes=("stationary", "cv", "ca", "ct")),
    "with nca": TrackerConfig(on_time_backwards="reset",
                              imm_modes=("stationary", "cv", "nca", "ca")),
    "path-aligned": TrackerConfig(on_time_backwards="reset",
                                  imm_modes=("stationary", "cv", "lnca", "nctra", "ctra")),
}


def _frames(name: str) -> list[tuple[int, list[Detection]]]:
    frames: dict[int, list[Detection]] = {}
    with open(DATA / f"{name}.csv", newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            dets = frames.setdefault(int(row["stamp_ns"]), [])
            if row["x_m"]:
                dets.append(Detection(*(float(row[c]) for c in DETECTION_CSV_COLUMNS[1:]),
                                      object_class=row["object_class"]))
    return sorted(frames.items())


def _replay(name: str, cfg: TrackerConfig, stacked: bool,
            monkeypatch: pytest.MonkeyPatch) -> list[list[tuple[Any, ...]]]:
    monkeypatch.setattr(InteractingMultipleModelFilter, "stacked", stacked)
    tracker = build_tracker(cfg, load_calibration(ROOT / "bags" / name / "calibration.yaml"))
    return [[dataclasses.astuple(t) for t in tracker.update(s, d)] for s, d in _frames(name)]


def _assert_same(out: list[list[tuple[Any, ...]]], ref: list[list[tuple[Any, ...]]]) -> None:
    assert len(out) == len(ref)
    for k, (a, b) in enumerate(zip(out, ref, strict=True)):
        assert [t[:2] for t in a] == [t[:2] for t in b], f"frame {k}: ids / statuses differ"
        for ta, tb in zip(a, b, strict=True):
            for va, vb in zip(ta, tb, strict=True):
                if isinstance(va, float):
                    assert math.isclose(va, vb, rel_tol=0.0, abs_tol=1e-9), \
                        f"frame {k}, track {ta[0]}: {va!r} vs {vb!r}"
                else:
                    assert va == vb, f"frame {k}, track {ta[0]}: {va!r} vs {vb!r}"


@pytest.mark.parametrize("config", sorted(CONFIGS))
@pytest.mark.parametrize("name", ["sample", "turns"])
def test_stacked_imm_gives_the_per_mode_filterpy_tracks(name: str, config: str,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    ref = _replay(name, CONFIGS[config], False, monkeypatch)
    out = _replay(name, CONFIGS[config], True, monkeypatch)
    # not vacuous: several confirmed vehicles, tracked for many frames
    confirmed = {t[0] for frame in ref for t in frame if t[1] == "confirmed"}
    assert len(confirmed) >= 3 and sum(len(f) for f in ref) >= 100
    _assert_same(out, ref)


def test_the_pin_fails_for_a_wrong_covariance_update(monkeypatch: pytest.MonkeyPatch) -> None:
    """The comparison sees a plausible slip in the stacked update: the Joseph form without
    its ``K R Kᵀ`` term. (The textbook ``P = (I − K H) P`` is the same update to rounding and
    passes, as it should.)"""
    ref = _replay("sample", CONFIGS["default"], False, monkeypatch)
    original = motion_mod._update_imm

    def slipped(fs: list[Any], z: np.ndarray, R: np.ndarray) -> None:
        Ps0 = [[f.P.copy() for f in m.imm.filters] for m in fs]
        original(fs, z, R)
        for m, P0 in zip(fs, Ps0, strict=True):
            for f, P in zip(m.imm.filters, P0, strict=True):
                I_KH = np.eye(7)
                I_KH[:, :2] -= f.K
                f.P = I_KH @ P @ I_KH.T

    monkeypatch.setattr(motion_mod, "_update_imm", slipped)
    out = _replay("sample", CONFIGS["default"], True, monkeypatch)
    with pytest.raises(AssertionError):
        _assert_same(out, ref)


def _filters(rng: np.random.Generator) -> list[Any]:
    """Motion filters of four IMM configs (three mode sets, other noise) and the VRU settings
    (cv), interleaved, with different states (a few steps of their own)."""
    cfgs = [CONFIGS["default"], CONFIGS["with ct"], CONFIGS["default"].for_vru(),
            TrackerConfig(accel_std_mps2=3.0, stationary_entry_speed_mps=2.0),
            CONFIGS["path-aligned"]]
    out = []
    for k in range(14):
        f = make_motion_filter(cfgs[k % 5], rng.normal(0.0, 20.0, 2), 0.3 * k)
        for _ in range(3 + k % 3):
            f.predict(0.1)
            f.update(f.xy_m + rng.normal(0.0, 0.5, 2) + [0.8, 0.1 * k],
                     np.diag(rng.uniform(0.05, 0.4, 2)))
        out.append(f)
    return out


def _state(f: Any) -> list[np.ndarray]:
    if hasattr(f, "imm"):
        imm = f.imm
        return [imm.x, imm.P, imm.mu, imm.cbar, imm.omega, imm.likelihood,
                *(a for kf in imm.filters for a in (kf.x, kf.P))]
    return [f.kf.x, f.kf.P]


def test_one_pass_over_all_tracks_is_each_filter_alone() -> None:
    """``predict_filters`` / ``update_filters`` on a mix of configs and models = each filter's
    own ``predict`` / ``update``, exactly; a wrong row of z or R (the grouping) would show."""
    rng = np.random.default_rng(11)
    batch, alone = _filters(rng), _filters(np.random.default_rng(11))
    for step in range(6):
        dt = 0.1 + 0.003 * step  # a jittering frame interval: F, Q of every frame its own
        predict_filters(batch, dt)
        for f in alone:
            f.predict(dt)
        z = np.array([f.xy_m for f in alone]) + rng.normal(0.0, 0.4, (len(alone), 2))
        R = np.array([np.diag(rng.uniform(0.05, 0.5, 2)) for _ in alone])
        update_filters(batch, z, R)
        for f, zk, Rk in zip(alone, z, R, strict=True):
            f.update(zk, Rk)
        for fb, fa in zip(batch, alone, strict=True):
            for a, b in zip(_state(fb), _state(fa), strict=True):
                assert np.array_equal(a, b), f"step {step}: {type(fb).__name__}"
    assert len({id(f._cfg) for f in batch if hasattr(f, "imm")}) == 4  # four IMM groups


def test_mix_is_filterpys_loops_bit_for_bit() -> None:
    """``_mix`` (one reduction over the modes) = filterpy ``IMMEstimator.predict``'s mixing
    loops, exactly."""
    rng = np.random.default_rng(5)
    for n in (3, 4):
        xs = rng.normal(0.0, 5.0, (n, 7, 1))
        A = rng.normal(0.0, 1.0, (n, 7, 7))
        Ps = A @ A.transpose(0, 2, 1)
        w = rng.uniform(0.0, 1.0, (n, n))
        w /= w.sum(axis=0)
        x, P = motion_mod._mix(xs, Ps, w)
        for k in range(n):
            xk = np.zeros((7, 1))
            for j in range(n):
                xk += xs[j] * w[j, k]
            Pk = np.zeros((7, 7))
            for j in range(n):
                y = xs[j] - xk
                Pk += w[j, k] * (np.outer(y, y) + Ps[j])
            assert np.array_equal(x[k], xk) and np.array_equal(P[k], Pk)
