"""Accuracy gate of the bundled model: ``models/default.pt`` on the committed held-out clips.

The clips (run directories in ``bags/``, never seen in training or model selection):

- ``bags/sample``: scenario 1 run 5 (straight crossings), 6 s, 60 frames;
- ``bags/turns``: scenario 2 run 5 (left and right turns: every heading), 4 s, 40 frames.

Each clip goes through exactly what ``bag_tool eval CLIP --model MODEL`` runs
(:func:`rp.evaluation.offline.run_eval`: detector + tracker from ``pipeline.build_perception``,
UAV ground truth with the training rules, Hungarian matching with one truth per prediction, 2 m
gate). :data:`FLOORS` bounds, per clip, both the tracked states and the detector's own output
before tracking (the tracker takes yaw from the direction of motion, so only the detector rows
measure the model's heading): precision, recall, position error median / p95 and its ungated
median (misses counted at the gate), size error, |Δψ| median / p95, tracked |Δv|.

The floors sit just below what today's ``models/default.pt`` reaches (the ``today`` column;
about 10 % of margin, so float noise between CPUs and a better model pass) and far above what
a broken model gives: :func:`test_accuracy_gate_fails_broken_models` builds four broken copies
of the model under test (objectness bias +3, 30 % noise on every convolution weight, constant
sizes, constant yaw) and proves that each fails the gate on the floors that measure its defect.

Run the gate alone against any checkpoint (a retrained model must pass it too; lowering a floor
needs a reason in the commit)::

    cp runs/new/best.pt models/default.pt            # or: export RP_TEST_MODEL=runs/new/best.pt
    python -m pytest -q tests/test_accuracy_gate.py -k test_accuracy_gate

The failure message lists every figure beside its floor.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import pytest
import torch
from roadside_perception.evaluation.offline import EvalConfig, run_eval
from roadside_perception.model.weights import Checkpoint, load_checkpoint, save_checkpoint

REPO = Path(__file__).resolve().parents[1]
CLIPS = {"sample": REPO / "bags" / "sample", "turns": REPO / "bags" / "turns"}
DEFAULT_MODEL = REPO / "models" / "default.pt"


class Floor(NamedTuple):
    clip: str
    metric: str  # path into bag_tool eval's metrics.json; "detector." = before tracking
    op: str  # ">=" or "<="
    value: float
    today: float  # models/default.pt + today's tracker when the floor was set


_F = Floor
FLOORS: tuple[Floor, ...] = (
    # bags/sample (scenario 1 run 5): tracked states
    _F("sample", "precision", ">=", 0.70, 0.765),
    _F("sample", "recall", ">=", 0.80, 0.864),
    _F("sample", "position_error_m.median", "<=", 0.31, 0.275),
    _F("sample", "position_error_m.p95", "<=", 1.40, 1.235),
    _F("sample", "position_error_m_ungated.median", "<=", 0.37, 0.327),
    _F("sample", "size_error_m.median", "<=", 0.34, 0.302),
    _F("sample", "yaw_error_deg.median", "<=", 1.5, 1.31),
    _F("sample", "yaw_error_deg.p95", "<=", 7.6, 6.80),
    _F("sample", "speed_error_mps.median", "<=", 0.51, 0.451),
    # bags/sample: the detector alone
    _F("sample", "detector.precision", ">=", 0.84, 0.903),
    _F("sample", "detector.recall", ">=", 0.86, 0.920),
    _F("sample", "detector.position_error_m.median", "<=", 0.33, 0.284),
    _F("sample", "detector.position_error_m_ungated.median", "<=", 0.38, 0.327),
    _F("sample", "detector.size_error_m.median", "<=", 0.56, 0.489),
    _F("sample", "detector.yaw_error_deg.median", "<=", 3.1, 2.69),
    _F("sample", "detector.yaw_error_deg.p95", "<=", 22.0, 19.04),
    # bags/turns (scenario 2 run 5): tracked states
    _F("turns", "precision", ">=", 0.73, 0.801),
    _F("turns", "recall", ">=", 0.88, 0.935),
    _F("turns", "position_error_m.median", "<=", 0.43, 0.381),
    _F("turns", "position_error_m.p95", "<=", 1.52, 1.361),
    _F("turns", "position_error_m_ungated.median", "<=", 0.44, 0.393),
    _F("turns", "size_error_m.median", "<=", 0.37, 0.325),
    _F("turns", "yaw_error_deg.median", "<=", 3.4, 2.99),
    _F("turns", "yaw_error_deg.p95", "<=", 28.5, 25.3),
    _F("turns", "speed_error_mps.median", "<=", 0.46, 0.406),
    # bags/turns: the detector alone
    _F("turns", "detector.precision", ">=", 0.76, 0.829),
    _F("turns", "detector.recall", ">=", 0.93, 0.986),
    _F("turns", "detector.position_error_m.median", "<=", 0.37, 0.316),
    _F("turns", "detector.position_error_m_ungated.median", "<=", 0.37, 0.318),
    _F("turns", "detector.size_error_m.median", "<=", 0.47, 0.409),
    _F("turns", "detector.yaw_error_deg.median", "<=", 4.2, 3.60),
    _F("turns", "detector.yaw_error_deg.p95", "<=", 35.0, 30.8),
)


def _value(metrics: dict[str, Any], path: str) -> float | None:
    v: Any = metrics
    for key in path.split("."):
        v = v[key]
    return None if v is None else float(v)


def gate(figures: dict[str, dict[str, Any]]) -> list[tuple[Floor, float | None, bool]]:
    """``(floor, value, passed)`` for every floor; an undefined value fails."""
    out = []
    for f in FLOORS:
        v = _value(figures[f.clip], f.metric)
        ok = v is not None and (v >= f.value if f.op == ">=" else v <= f.value)
        out.append((f, v, ok))
    return out


def _table(checks: list[tuple[Floor, float | None, bool]]) -> str:
    return "\n".join(f"  {'ok  ' if ok else 'FAIL'} {f.clip:7s} {f.metric:42s} "
                     f"{'-' if v is None else f'{v:8.3f}'} {f.op} {f.value:<6g} (today {f.today})"
                     for f, v, ok in checks)


@pytest.fixture(autouse=True)
def _restore_torch_threads() -> Iterator[None]:
    """The gate infers with one CPU thread (``bag_tool eval --threads 1``: deterministic and
    not slowed down by a busy machine); torch's thread count is process-wide, so put it back."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def evaluate(model: Path, out: Path) -> dict[str, dict[str, Any]]:
    """``bag_tool eval CLIP --model MODEL --threads 1 --no-figures`` metrics per clip."""
    cfg = EvalConfig(figures=False, num_threads=1)
    return {name: run_eval(clip, out / name, model=model, cfg=cfg)
            for name, clip in CLIPS.items()}


def _model_under_test() -> Path:
    path = Path(os.environ.get("RP_TEST_MODEL") or DEFAULT_MODEL)
    assert path.is_file(), (f"{path} is missing: the bundled model is part of the repository "
                            "(RP_TEST_MODEL=PATH tests another checkpoint)")
    return path


def test_accuracy_gate_bundled_model(tmp_path: Path) -> None:
    checks = gate(evaluate(_model_under_test(), tmp_path))
    assert all(ok for _, _, ok in checks), "accuracy gate failed:\n" + _table(checks)


# ----------------------------------------------------------------------- broken copies
NA, NO = 3, 6  # anchors per layer, outputs per anchor [p, x, y, w, l, yaw] (rp.model.heads)


def _edit_head(sd: dict[str, torch.Tensor], edit: Callable[[torch.Tensor, torch.Tensor], None]
               ) -> dict[str, torch.Tensor]:
    """Copy of ``sd`` with ``edit(weight (na, no, c), bias (na, no))`` applied to the three
    1x1 output convolutions of the head (layer 24) in place."""
    out = dict(sd)
    for i in range(3):
        w, b = sd[f"model.24.m.{i}.weight"].clone(), sd[f"model.24.m.{i}.bias"].clone()
        edit(w.view(NA, NO, -1), b.view(NA, NO))
        out[f"model.24.m.{i}.weight"], out[f"model.24.m.{i}.bias"] = w, b
    return out


def _objectness_plus_3(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    def edit(w: torch.Tensor, b: torch.Tensor) -> None:
        b[:, 0] += 3.0
    return _edit_head(sd, edit)


def _weight_noise_30(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {k: v * (1.0 + 0.3 * torch.randn(v.shape, generator=g)) if v.ndim == 4 else v
            for k, v in sd.items()}


def _constant_sizes(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    def edit(w: torch.Tensor, b: torch.Tensor) -> None:
        w[:, 3:5] = 0.0  # width, length = the bias's value per anchor, whatever the image
    return _edit_head(sd, edit)


def _constant_yaw(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    def edit(w: torch.Tensor, b: torch.Tensor) -> None:
        w[:, 5], b[:, 5] = 0.0, 0.0  # psi_hat = 0.5: every vehicle heads East
    return _edit_head(sd, edit)


# broken copy -> floors that must fail (at least these; others may fail too)
BROKEN: dict[str, tuple[Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]],
                        set[str]]] = {
    "objectness_plus_3": (_objectness_plus_3, {"sample:precision", "sample:detector.precision",
                                               "turns:precision", "turns:detector.precision"}),
    "weight_noise_30pct": (_weight_noise_30, {"sample:recall", "sample:detector.recall",
                                              "sample:precision", "turns:recall"}),
    "constant_sizes": (_constant_sizes, {"sample:size_error_m.median",
                                         "sample:detector.size_error_m.median",
                                         "turns:size_error_m.median"}),
    "constant_yaw": (_constant_yaw, {"sample:detector.yaw_error_deg.p95",
                                     "turns:detector.yaw_error_deg.median",
                                     "turns:yaw_error_deg.median"}),
}


def _save_copy(ckpt: Checkpoint, state_dict: dict[str, torch.Tensor], path: Path) -> Path:
    model = dataclasses.replace(ckpt, state_dict=state_dict).build_model()
    assert ckpt.imgsz is not None and ckpt.grid is not None
    return save_checkpoint(path, model, imgsz=ckpt.imgsz, grid=ckpt.grid,
                           train_config=ckpt.train_config)


@pytest.mark.parametrize("name", list(BROKEN))
def test_accuracy_gate_fails_broken_models(name: str, tmp_path: Path) -> None:
    ckpt = load_checkpoint(_model_under_test())
    breaker, must_fail = BROKEN[name]
    broken = _save_copy(ckpt, breaker(ckpt.state_dict), tmp_path / f"{name}.pt")
    checks = gate(evaluate(broken, tmp_path / "eval"))
    failed = {f"{f.clip}:{f.metric}" for f, _, ok in checks if not ok}
    assert must_fail <= failed, (f"{name}: expected {sorted(must_fail - failed)} to fail "
                                 "too:\n" + _table(checks))
