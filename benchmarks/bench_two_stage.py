"""Benchmark: the paper's one-stage ground-plane detector vs today's two-stage pipeline.

Methods (rows), every one scored by ``bag_tool eval``'s code
(:func:`rp.evaluation.offline.run_eval`, 2 m gate, UAV Savitzky-Golay ground truth, don't-care
rules of the training labels) on the same frames, with the same tracker and messages
(:func:`rp.pipeline.build_perception`):

* ``one_stage``      the bundled default model (``models/default.pt``);
* ``coco (a)/(b)``   two_stage with the bundled COCO YOLOv5n as shipped
                     (``models/coco_yolov5n.pt``, 640 px), ground position (a)
                     ``bottom_center`` / (b) ``ray_corrected``;
* ``ft (a)/(b)``     two_stage with the 2-D model fine-tuned by ``train --head 2d`` (``--ft``);
* ``oracle (a)/(b)`` two_stage fed with the renderer's exact boxes (``--oracle-boxes``): the floor
                     of the two-stage geometry with a perfect detector.

Columns: recall within 1 m and 2 m (tracked vehicles matched within the 2 m gate, and those of
them within 1 m, over all evaluated truth), precision, position error median / p95 of the matched,
|Δψ| median / p95, size error (|Δw|, |Δl| medians), |Δv| median / p95, id switches; per distance of
the truth vehicle from the camera's ground point (0-20, 20-40, > 40 m): recall within 2 m and the
median position error; per-frame latency. In-context test = runs 5 of scenarios 1, 2, 4 pooled;
out-of-context = scenario 3 run 1 (the model card's runs). Nothing is tuned on these runs: every
method runs with its defaults (conf 0.25, class priors, tracker defaults).

Latency: after the accuracy runs, each method's ``Perception.process(stamp, image)`` (detector +
lifting + tracker; the oracle: lifting + tracker only) on the same pre-decoded frames, one thread
each, the methods interleaved frame by frame; reported as per-frame process CPU ms and wall ms
(median), with the load average (the machine is shared: compare side by side only).

The 2-D detector's boxes of a run are computed once per model and reused by (a) and (b) (they
differ only after the boxes). Usage, from the repository root after ``source env.sh``::

    python benchmarks/bench_two_stage.py --runs data/runs --ft runs/coco_ft/best.pt \\
        --out benchmarks/results/bench_two_stage

The committed ``ft`` rows (CPU-only, shared machine): a head-only fine-tune of the bundled COCO
model on the make_dataset set of runs 1-4 of s1, s2, s4 (labels2d/)::

    ros2 run roadside_perception train --data data/dataset --head 2d \\
        --weights models/coco_yolov5n.pt --freeze 24 --epochs 4 --batch 8 --nominal-batch 8 \\
        --lr0 0.003 --warmup-epochs 0 --imgsz 640 --max-train-images 120 \\
        --max-val-images 16 --out data/coco_ft        # stopped after epoch 2 (time), best.pt

(240 image presentations, 30 SGD steps: a minimal fine-tune, not a converged one; resume it
with ``train --resume --out data/coco_ft``.)
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from roadside_perception.calibration import load_calibration
from roadside_perception.evaluation.metrics import ungated
from roadside_perception.evaluation.offline import EvalConfig, run_eval
from roadside_perception.pipeline import build_perception

REPO = Path(__file__).resolve().parents[1]
IN_CONTEXT = ("s1_r5", "s2_r5", "s4_r5")
OUT_OF_CONTEXT = ("s3_r1",)
DIST_BINS = ((0.0, 20.0), (20.0, 40.0), (40.0, float("inf")))
GATE_M = 2.0
CHECK_GATE_M = 5.0  # geometry check: a gate wide enough to match (a)'s near-edge points


class CachedBoxes:
    """Two-stage perception whose image boxes are computed once per (model, stamp)."""

    def __init__(self, perception: Any, cache: dict[int, list[Any]]) -> None:
        self.perception, self.cache = perception, cache

    def process_batch(self, stamps: list[int], images: list[np.ndarray]) -> list[Any]:
        todo = [i for i, s in enumerate(stamps) if s not in self.cache]
        if todo:
            boxes = self.perception.detector.detect([images[i] for i in todo])
            for i, b in zip(todo, boxes, strict=True):
                self.cache[stamps[i]] = b
        return [self.perception.process_detections(s, self.cache[s]) for s in stamps]


def methods(ft: Path | None) -> list[dict[str, Any]]:
    out = [{"name": "one_stage", "mode": "one_stage", "model": REPO / "models" / "default.pt"}]
    for tag, model in (("coco", REPO / "models" / "coco_yolov5n.pt"), ("ft", ft)):
        if model is None:
            continue
        for m, letter in (("bottom_center", "a"), ("ray_corrected", "b")):
            out.append({"name": f"{tag} ({letter})", "mode": "two_stage", "model": Path(model),
                        "ground_method": m, "boxes": tag})
    for m, letter in (("bottom_center", "a"), ("ray_corrected", "b")):
        out.append({"name": f"oracle ({letter})", "mode": "two_stage", "model": None,
                    "ground_method": m, "oracle": True})
    for m, letter in (("bottom_center", "a"), ("ray_corrected", "b")):  # geometry check
        out.append({"name": f"oracle5 ({letter})", "mode": "two_stage", "model": None,
                    "ground_method": m, "oracle": True, "gate_m": CHECK_GATE_M})
    return out


def _perception(meth: dict[str, Any], cal: Any, threads: int | None = None) -> Any:
    return build_perception(meth["model"], site_id=cal.site_id, sensor_id="bench",
                            frame_id=cal.frame_id, mode=meth["mode"], calibration=cal,
                            ground_method=meth.get("ground_method", "ray_corrected"),
                            num_threads=threads)


def evaluate(meth: dict[str, Any], run_dir: Path, out: Path,
             caches: dict[tuple[str, str], dict[int, list[Any]]],
             max_frames: int | None = None) -> dict[str, Any]:
    cal = load_calibration(run_dir / "calibration.yaml")
    cfg = EvalConfig(gate_m=meth.get("gate_m", GATE_M), figures=False, mode=meth["mode"],
                     max_frames=max_frames,
                     ground_method=meth.get("ground_method", "ray_corrected"),
                     oracle_boxes=bool(meth.get("oracle")))
    perception = None
    if not meth.get("oracle"):
        perception = _perception(meth, cal)
        if meth["mode"] == "two_stage":
            perception = CachedBoxes(perception, caches.setdefault((meth["boxes"],
                                                                    run_dir.name), {}))
    return run_eval(run_dir, out, cfg=cfg, perception=perception)


def _read_matches(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return [r for r in csv.DictReader(f) if r["kind"] in ("tp", "fp", "fn")]


def _stat(v: list[float]) -> tuple[float, float]:
    a = np.asarray(v, float)
    a = a[np.isfinite(a)]
    return (float(np.median(a)), float(np.percentile(a, 95))) if len(a) else (np.nan, np.nan)


def summarize(rows: list[dict[str, str]], id_switches: int, cam_xy: np.ndarray,
              gate_m: float) -> dict[str, Any]:
    tp = [r for r in rows if r["kind"] == "tp"]
    n_fp = sum(r["kind"] == "fp" for r in rows)
    n_fn = sum(r["kind"] == "fn" for r in rows)
    n_truth = len(tp) + n_fn
    pos = [float(r["position_error_m"]) for r in tp]
    yaw = [abs(np.degrees(float(r["yaw_error_rad"]))) for r in tp]
    dv = [abs(float(r["speed_error_mps"])) for r in tp]
    dw = [abs(float(r["width_m"]) - float(r["gt_width_m"])) for r in tp]
    dl = [abs(float(r["length_m"]) - float(r["gt_length_m"])) for r in tp]
    out: dict[str, Any] = {
        "truth": n_truth, "tp": len(tp), "fp": n_fp, "fn": n_fn,
        "recall_1m": sum(p <= 1.0 for p in pos) / n_truth if n_truth else np.nan,
        "recall_2m": len(tp) / n_truth if n_truth else np.nan,  # within the gate
        "precision": len(tp) / (len(tp) + n_fp) if tp or n_fp else np.nan,
        "pos": _stat(pos), "yaw": _stat(yaw), "speed": _stat(dv),
        "width_median": _stat(dw)[0], "length_median": _stat(dl)[0],
        "id_switches": id_switches, "by_distance": [],
        # issue 14's ungated form: every truth counts, a miss at the gate distance
        "pos_p95_all_truth": ungated(pos, n_fn, gate_m)["p95"],
    }
    truth_rows = [r for r in rows if r["kind"] in ("tp", "fn")]
    for lo, hi in DIST_BINS:
        sel = [r for r in truth_rows if lo <= float(np.hypot(float(r["gt_x_m"]) - cam_xy[0],
                                                             float(r["gt_y_m"]) - cam_xy[1])) < hi]
        sel_tp = [float(r["position_error_m"]) for r in sel if r["kind"] == "tp"]
        out["by_distance"].append({"range_m": [lo, hi], "truth": len(sel),
                                   "recall_2m": len(sel_tp) / len(sel) if sel else np.nan,
                                   "pos_median": _stat(sel_tp)[0]})
    return out


def latency(meths: list[dict[str, Any]], run_dir: Path, n_frames: int) -> dict[str, Any]:
    """Per-frame CPU and wall ms of each method's Perception.process, interleaved."""
    import cv2
    from roadside_perception.bag.reader import open_bag
    from roadside_perception.ground_truth.boxes2d import OracleBoxes

    cal = load_calibration(run_dir / "calibration.yaml")
    bag = open_bag(run_dir / "bag")
    topic = next(t for t, i in bag.topics().items() if i.msgtype.endswith("CompressedImage"))
    frames = []
    for m in bag.messages([topic]):
        st = m.msg.header.stamp
        img = cv2.imdecode(np.frombuffer(bytes(m.msg.data), np.uint8), cv2.IMREAD_COLOR)
        frames.append((st.sec * 10**9 + st.nanosec, img))
        if len(frames) == n_frames + 3:
            break
    oracle = OracleBoxes(run_dir / "truth.csv", cal)
    runners = []
    for meth in meths:
        if meth.get("oracle"):
            from roadside_perception.ground_lift import GroundLifter
            from roadside_perception.pipeline import Perception
            from roadside_perception.tracking import Tracker

            p = Perception(oracle, Tracker(), site_id="s", sensor_id="b",
                           lifter=GroundLifter(cal, meth["ground_method"]))
            runners.append(lambda s, im, p=p: p.process_detections(s, oracle.boxes_at(s)))
        else:
            p = _perception(meth, cal, threads=1)
            runners.append(p.process)
    cpu: list[list[float]] = [[] for _ in meths]
    wall: list[list[float]] = [[] for _ in meths]
    for k, (stamp, img) in enumerate(frames):
        for i, fn in enumerate(runners):
            c0, w0 = time.process_time(), time.perf_counter()
            fn(stamp, img)
            if k >= 3:  # warm-up frames
                cpu[i].append((time.process_time() - c0) * 1e3)
                wall[i].append((time.perf_counter() - w0) * 1e3)
    return {m["name"]: {"cpu_ms_median": float(np.median(c)),
                        "wall_ms_median": float(np.median(w)), "frames": len(c)}
            for m, c, w in zip(meths, cpu, wall, strict=True)}


def ft_recipe(path: Path) -> str:
    """One line on how the ``--ft`` checkpoint was trained (from its stored train_config)."""
    from roadside_perception.model.weights import load_checkpoint

    ck = load_checkpoint(path)
    c = ck.train_config
    n = c.get("max_train_images") or "all"
    return (f"ft = `train --head 2d` from {Path(str(c.get('weights'))).name}: {n} train "
            f"images, {c.get('epochs')} epochs (best epoch {ck.epoch}), freeze "
            f"{c.get('freeze')}, {c.get('imgsz')} px, lr0 {c.get('lr0')}, batch "
            f"{c.get('batch')} (nominal {c.get('nominal_batch')}), seed {c.get('seed')}; "
            f"dataset `{c.get('data')}`.")


def _f(v: Any, d: int = 2) -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{d}f}"


def table(results: dict[str, dict[str, Any]], lat: dict[str, Any], split: str) -> list[str]:
    head = ("| method | recall 1 m | recall 2 m | precision | pos. median / p95 [m] | "
            "pos. p95 all truth [m] | \\|Δψ\\| median / p95 [°] | "
            "\\|Δw\\| / \\|Δl\\| median [m] | "
            "\\|Δv\\| median / p95 [m/s] | id sw. | CPU ms/frame |")
    lines = [head, "|" + "---|" * 11]
    for name, res in results.items():
        s = res[split]
        lines.append(
            f"| {name} | {_f(s['recall_1m'], 3)} | {_f(s['recall_2m'], 3)} | "
            f"{_f(s['precision'], 3)} | {_f(s['pos'][0])} / {_f(s['pos'][1])} | "
            f"{_f(s['pos_p95_all_truth'])} | {_f(s['yaw'][0], 1)} / {_f(s['yaw'][1], 1)} | "
            f"{_f(s['width_median'])} / {_f(s['length_median'])} | "
            f"{_f(s['speed'][0])} / {_f(s['speed'][1])} | {s['id_switches']} | "
            f"{_f(lat.get(name, {}).get('cpu_ms_median'), 1)} |")
    return lines


def distance_table(results: dict[str, dict[str, Any]], split: str) -> list[str]:
    bins = [f"{int(lo)}–{'' if hi == float('inf') else int(hi)} m: recall 2 m / pos. median"
            for lo, hi in DIST_BINS]
    lines = ["| method | " + " | ".join(bins) + " |", "|" + "---|" * (1 + len(DIST_BINS))]
    for name, res in results.items():
        cells = [f"{_f(b['recall_2m'], 3)} / {_f(b['pos_median'])} m ({b['truth']})"
                 for b in res[split]["by_distance"]]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def figure(results: dict[str, dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    labels = [f"{int(lo)}–{'' if hi == float('inf') else int(hi)} m" for lo, hi in DIST_BINS]
    x = np.arange(len(DIST_BINS))
    width = 0.8 / len(results)
    for k, (name, res) in enumerate(results.items()):
        bins = res["in_context"]["by_distance"]
        axes[0].bar(x + k * width, [b["pos_median"] for b in bins], width, label=name)
        axes[1].bar(x + k * width, [b["recall_2m"] for b in bins], width, label=name)
    for ax, title in ((axes[0], "median position error [m] (matched, in-context)"),
                      (axes[1], "recall within 2 m (in-context)")):
        ax.set_xticks(x + 0.4 - width / 2, labels)
        ax.set_xlabel("distance of the vehicle from the camera")
        ax.set_title(title, fontsize=10)
    axes[0].legend(fontsize=8)
    names = list(results)
    for j, split in enumerate(("in_context", "out_of_context")):
        axes[2].bar(np.arange(len(names)) + j * 0.4, [results[n][split]["recall_1m"]
                                                      for n in names], 0.4,
                    label={"in_context": "in-context (s1/s2/s4 run 5)",
                           "out_of_context": "out-of-context (s3_r1)"}[split])
    axes[2].set_xticks(np.arange(len(names)) + 0.2, names, rotation=30, ha="right", fontsize=8)
    axes[2].set_title("recall within 1 m", fontsize=10)
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=REPO / "data" / "runs")
    ap.add_argument("--ft", type=Path, help="2-D checkpoint from train --head 2d")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks/results/bench_two_stage")
    ap.add_argument("--work", type=Path, default=REPO / "data" / "bench_two_stage",
                    help="bag_tool eval outputs per method and run (not committed)")
    ap.add_argument("--max-frames", type=int, help="smoke runs: frames per run")
    ap.add_argument("--latency-frames", type=int, default=30)
    ap.add_argument("--reuse", action="store_true",
                    help="keep a method's run whose metrics.json is already in --work")
    ap.add_argument("--skip-latency", action="store_true")
    ap.add_argument("--latency-only", action="store_true",
                    help="only the latency comparison, into --work/latency.json")
    ap.add_argument("--aggregate-only", action="store_true",
                    help="tables from the runs already in --work (with --reuse)")
    ap.add_argument("--only", nargs="+", help="evaluate only these runs (then stop; combine "
                    "later with --reuse)")
    ap.add_argument("--methods", nargs="+", metavar="NAME",
                    help="with --only: evaluate only these methods, e.g. 'ft (a)' 'ft (b)'")
    args = ap.parse_args()
    meths = methods(args.ft)
    unknown = set(args.methods or ()) - {m["name"] for m in meths}
    if unknown or (args.methods and not args.only):
        ap.error(f"--methods {sorted(unknown) or args.methods}: expected names of "
                 f"{[m['name'] for m in meths]}, with --only")
    runs = [*IN_CONTEXT, *OUT_OF_CONTEXT]
    missing = [r for r in runs if not (args.runs / r / "run.json").is_file()]
    if missing:
        print(f"missing runs {missing} under {args.runs}: synth --out {args.runs} --seed 0 "
              "--scenarios 1 2 4 --runs 5, and --scenarios 3 --runs 1", file=sys.stderr)
        return 1
    lat_path = args.work / "latency.json"
    if args.latency_only:
        lat = latency([m for m in meths if "gate_m" not in m], args.runs / IN_CONTEXT[0],
                      args.latency_frames)
        lat_path.parent.mkdir(parents=True, exist_ok=True)
        lat_path.write_text(json.dumps({"latency": lat, "loadavg": os.getloadavg()}, indent=1))
        print(json.dumps(lat, indent=1))
        return 0
    caches: dict[tuple[str, str], dict[int, list[Any]]] = {}
    metrics: dict[str, dict[str, dict[str, Any]]] = {m["name"]: {} for m in meths}
    t0 = time.time()
    for run in args.only or runs:
        for meth in meths:
            if args.methods and meth["name"] not in args.methods:
                continue
            out = args.work / meth["name"].replace(" (", "_").rstrip(")") / run
            if args.reuse and (out / "metrics.json").is_file():
                metrics[meth["name"]][run] = json.loads((out / "metrics.json").read_text())
                continue
            if args.aggregate_only:
                continue
            metrics[meth["name"]][run] = evaluate(meth, args.runs / run, out, caches,
                                                  args.max_frames)
            m = metrics[meth["name"]][run]
            print(f"[{time.time() - t0:6.0f} s] {run} {meth['name']:<12} recall "
                  f"{_f(m['recall'], 3)} precision {_f(m['precision'], 3)} pos median "
                  f"{_f(m['position_error_m']['median'], 3)} m", flush=True)
    if args.only:
        return 0
    cal = load_calibration(args.runs / runs[0] / "calibration.yaml")
    cam = np.asarray(cal.camera_pose.position_m[:2], float)
    results: dict[str, dict[str, Any]] = {}
    used: dict[str, list[str]] = {}
    for meth in meths:
        name = meth["name"]
        res = {}
        for split, all_names in (("in_context", IN_CONTEXT), ("out_of_context", OUT_OF_CONTEXT)):
            # runs every method has (a partial benchmark stays comparable across methods)
            names = [r for r in all_names if all(r in metrics[m["name"]] for m in meths)]
            used[split] = names
            rows = []
            for run in names:
                d = args.work / name.replace(" (", "_").rstrip(")") / run
                rows += _read_matches(d / "matches.csv")
            res[split] = summarize(rows, sum(metrics[name][r]["id_switches"] for r in names),
                                   cam, meth.get("gate_m", GATE_M))
        results[name] = res
    checks = {n: results.pop(n) for n in list(results) if n.startswith("oracle5")}
    lat_note = ""
    if args.reuse and lat_path.is_file():
        doc = json.loads(lat_path.read_text())
        lat, load = doc["latency"], tuple(doc["loadavg"])
        lat_note = doc.get("note", "")   # where a reused measurement came from
    else:
        lat = {} if args.skip_latency else latency([m for m in meths if "gate_m" not in m],
                                                   args.runs / IN_CONTEXT[0],
                                                   args.latency_frames)
        load = os.getloadavg()
    lines = ["# Two-stage vs one-stage (bench_two_stage.py)", "",
             f"Runs: in-context {', '.join(used['in_context']) or '-'} (pooled), "
             f"out-of-context {', '.join(used['out_of_context']) or '-'}; gate {GATE_M} m; "
             f"latency on {IN_CONTEXT[0]}, "
             f"{max((v['frames'] for v in lat.values()), default=0)} frames, 1 thread, load "
             f"average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} ({os.cpu_count()} CPUs)"
             f"{'; ' + lat_note if lat_note else ''}.", ""]
    if args.ft is not None:
        lines += [ft_recipe(args.ft), ""]
    for split, title in (("in_context", "In-context test (runs 5 of s1, s2, s4)"),
                         ("out_of_context", "Out-of-context test (s3_r1)")):
        lines += [f"## {title}", "", *table(results, lat, split), "",
                  "By distance from the camera (truth vehicles in the bin):", "",
                  *distance_table(results, split), ""]
    lines += ["## Geometry check: oracle boxes, 5 m gate", "",
              "The bottom-centre (a) lands about 2 m from the centre, outside the 2 m gate, so "
              "with the oracle's exact boxes both methods are scored again with a 5 m gate:", "",
              "| oracle, 5 m gate | split | recall | pos. median / p95 [m] | pos. p95 all truth |",
              "|---|---|---|---|---|"]
    for name, res in checks.items():
        for split in ("in_context", "out_of_context"):
            c = res[split]
            lines.append(f"| {name.replace('oracle5', 'oracle')} | {split} | "
                         f"{_f(c['recall_2m'], 3)} | {_f(c['pos'][0])} / {_f(c['pos'][1])} | "
                         f"{_f(c['pos_p95_all_truth'])} |")
    lines += [""]
    lines += ["## Latency per frame (interleaved, same frames)", "",
              "| method | CPU ms (median) | wall ms (median) |", "|---|---|---|"]
    lines += [f"| {n} | {v['cpu_ms_median']:.1f} | {v['wall_ms_median']:.1f} |"
              for n, v in lat.items()] or ["| (skipped) | | |"]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_two_stage.md").write_text("\n".join(lines) + "\n")
    (args.out / "bench_two_stage.json").write_text(json.dumps(
        {"results": results, "geometry_check": checks, "latency": lat, "loadavg": load},
        indent=1, default=float) + "\n")
    figure(results, args.out / "bench_two_stage.png")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
