"""Pedestrian figures of ``bag_tool eval`` for detector / tracker settings (issue 17).

Each setting is ``NAME`` followed by ``det:ARG=VALUE`` (``GroundPlaneDetector`` arguments) and
``trk:FIELD=VALUE`` (``TrackerConfig`` fields) items; every run is evaluated by
:func:`rp.evaluation.offline.run_eval` (the code of ``bag_tool eval``, default ``EvalConfig``,
no figures) with a perception built from them, and the pedestrian and vehicle figures are
printed and written to ``OUT/sweep.json``. The settings are run interleaved per run. Settings
with the same ``det:`` items share one detector per run, whose detections are computed once per
frame and reused (the detector is deterministic; a tracker-only sweep then costs one model pass
per run).

    python benchmarks/road_users/sweep_vru.py --model best.pt --out DIR --runs RUN... \\
        --setting base --setting nms05 det:vru_nms_radius_m=0.5
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

from roadside_perception.calibration import load_calibration
from roadside_perception.detector import GroundPlaneDetector
from roadside_perception.evaluation.offline import EvalConfig, run_eval
from roadside_perception.model.weights import load_checkpoint
from roadside_perception.pipeline import VRU_CONTINUE_SCORE, Perception
from roadside_perception.tracking import TrackerConfig, build_tracker


def _value(v: str) -> Any:
    if v in ("True", "False"):
        return v == "True"
    if v == "None":
        return None
    if v.lstrip("-").isdigit():
        return int(v)
    try:
        return float(v)
    except ValueError:
        return v  # a word, e.g. det:cross_category=score


class CachedDetector:
    """``detector`` with its detections kept per input image (keyed by the image's bytes), so
    that several tracker settings replay one model pass; every other attribute is the
    detector's. Detections are immutable ``NamedTuple`` rows, so the lists are shared."""

    def __init__(self, detector: Any) -> None:
        self.detector = detector
        self.cache: dict[bytes, list[Any]] = {}
        self.hits = self.misses = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["detector"], name)

    def _cached(self, fn: Any, images: Any) -> list[list[Any]]:
        keys = [hashlib.blake2b(memoryview(im).cast("B"), digest_size=16).digest()
                + repr(im.shape).encode() for im in images]
        todo = [i for i, k in enumerate(keys) if k not in self.cache]
        if todo:
            batch = [images[i] for i in todo]
            if not isinstance(images, list):  # a (B, S, S, 3) canvas batch stays an array
                batch = images[todo]
            for i, dets in zip(todo, fn(batch), strict=True):
                self.cache[keys[i]] = list(dets)
        self.misses += len(todo)
        self.hits += len(keys) - len(todo)
        return [self.cache[k] for k in keys]

    def detect(self, images: Any, *args: Any, **kw: Any) -> list[list[Any]]:
        return self._cached(lambda b: self.detector.detect(b, *args, **kw), list(images))

    def detect_canvases(self, canvases: Any) -> list[list[Any]]:
        return self._cached(self.detector.detect_canvases, canvases)


def parse_setting(items: list[str]) -> tuple[str, dict[str, Any], dict[str, Any]]:
    name, det, trk = items[0], {}, {}
    for item in items[1:]:
        kind, _, kv = item.partition(":")
        k, _, v = kv.partition("=")
        if kind not in ("det", "trk") or not k or not v:
            raise SystemExit(f"setting {name!r}: bad item {item!r}; expected det:ARG=VALUE or "
                             "trk:FIELD=VALUE")
        (det if kind == "det" else trk)[k] = _value(v)
    return name, det, trk


def figures(m: dict[str, Any]) -> dict[str, Any]:
    ped = m.get("road_users", {}).get("classes", {}).get("pedestrian", {})
    bike = m.get("road_users", {}).get("classes", {}).get("bicycle", {})
    d = ped.get("detector", {})
    return {
        "vehicle_precision": m["precision"], "vehicle_recall": m["recall"],
        "vehicle_pos_median_m": m["position_error_m"]["median"],
        "ped_recall": ped.get("recall"), "ped_precision": ped.get("precision"),
        "ped_speed_median_mps": ped.get("speed_error_mps", {}).get("median"),
        "ped_pos_median_m": ped.get("position_error_m", {}).get("median"),
        "ped_id_switches": ped.get("id_switches"),
        "ped_det_recall": d.get("recall"), "ped_det_precision": d.get("precision"),
        "bicycle_recall": bike.get("recall"), "bicycle_precision": bike.get("precision"),
        "bicycle_speed_median_mps": bike.get("speed_error_mps", {}).get("median"),
        "bicycle_id_switches": bike.get("id_switches"),
        "bicycle_tp": bike.get("counts", {}).get("tp"),
        "bicycle_fn": bike.get("counts", {}).get("fn"),
        "bicycle_fp": bike.get("counts", {}).get("fp"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--runs", type=Path, nargs="+", required=True)
    ap.add_argument("--setting", nargs="+", action="append", required=True,
                    metavar="NAME [det:ARG=V] [trk:FIELD=V]")
    a = ap.parse_args(argv)
    settings = [parse_setting(s) for s in a.setting]
    ckpt = load_checkpoint(a.model)
    results: dict[str, dict[str, Any]] = {}
    out_json = a.out / "sweep.json"
    if out_json.exists():
        results = json.loads(out_json.read_text())
    for run in a.runs:
        cal = load_calibration(run / "calibration.yaml")
        detectors: dict[str, CachedDetector] = {}  # one per distinct det: items, this run
        for name, det_kw, trk_kw in settings:
            key = f"{run.name}/{name}"
            if key in results:
                continue
            # as build_perception (bag_tool eval, the node): VRUs down to VRU_CONTINUE_SCORE
            det_key = json.dumps(det_kw, sort_keys=True)
            if det_key not in detectors:
                detectors[det_key] = CachedDetector(GroundPlaneDetector(
                    ckpt, **{"vru_conf_threshold": VRU_CONTINUE_SCORE, **det_kw}))
            det = detectors[det_key]
            tracker = build_tracker(TrackerConfig(on_time_backwards="reset", **trk_kw), cal,
                                    grid=det.grid)
            perception = Perception(det, tracker, site_id=cal.site_id, sensor_id="sweep",
                                    frame_id=cal.frame_id)
            m = run_eval(run, a.out / run.name / name, model=a.model, perception=perception,
                         cfg=EvalConfig(figures=False))
            results[key] = {"detector": det_kw, "tracker": trk_kw, **figures(m)}
            a.out.mkdir(parents=True, exist_ok=True)
            out_json.write_text(json.dumps(results, indent=1))
            f = results[key]
            print(f"{key:28s} veh P {f['vehicle_precision']:.3f} R {f['vehicle_recall']:.3f} | "
                  f"ped tracked R {f['ped_recall'] or 0:.3f} P {f['ped_precision'] or 0:.3f} "
                  f"|dv| {f['ped_speed_median_mps'] or float('nan'):.3f} idsw "
                  f"{f['ped_id_switches']} | det R {f['ped_det_recall'] or 0:.3f} P "
                  f"{f['ped_det_precision'] or 0:.3f} | bicycle R {f['bicycle_recall'] or 0:.3f} "
                  f"P {f['bicycle_precision'] or 0:.3f} |dv| "
                  f"{f['bicycle_speed_median_mps'] or float('nan'):.3f} idsw "
                  f"{f['bicycle_id_switches']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
