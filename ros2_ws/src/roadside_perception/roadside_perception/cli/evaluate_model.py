"""Evaluate a ground-plane detector on held-out dataset splits, image by image (no tracking).

Every image of the splits is run through GroundPlaneDetector; its detections are matched to the
image's labels (visible, unoccluded vehicles in FoV and grid) by Hungarian assignment on centre
distance with --gate-m. Reports recall within the gate (and at 2 m), precision, position error,
|delta yaw| (wrapped, with heading flips > 90 deg), width/length errors, overall, per split,
scenario and run (vehicles; a dataset made with --road-user-classes adds pedestrian, bicycle and
any-VRU figures, and counts vehicle detections on them), and checks the floors: recall >= 0.90,
median position error <= 0.5 m, median |delta yaw| <= 5 deg. Writes OUT/detection_metrics.json,
OUT/detection_metrics.md and OUT/detection_images.csv; a summary goes to stdout, a progress line
to stderr.

examples:
  ros2 run roadside_perception evaluate_model --data data/dataset
  ros2 run roadside_perception evaluate_model --data data/dataset --model runs/default/best.pt \\
      --splits test_in test_out --gate-m 1.0 --out runs/default/eval
  ros2 run roadside_perception evaluate_model --data data/dataset --model models/default.pt \\
      --backend onnxruntime --threads 1 --max-images 40 --out /tmp/eval_quick
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

from roadside_perception.errors import RoadsideError

PROG = "evaluate_model"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="dataset directory (manifest.json)")
    p.add_argument("--model", type=Path, default=Path("models/default.pt"),
                   help="ground-plane checkpoint (models/default.pt)")
    p.add_argument("--splits", nargs="+", default=["test_in", "test_out"],
                   help="dataset splits to evaluate (test_in test_out)")
    p.add_argument("--gate-m", type=float, default=1.0,
                   help="match gate on centre distance, m (1.0)")
    p.add_argument("--backend", choices=("auto", "torch", "onnxruntime"), default="auto",
                   help="inference backend (auto: onnxruntime on CPU, torch on CUDA)")
    p.add_argument("--device", default="cpu", help="torch device: cpu | cuda | cuda:N (cpu)")
    p.add_argument("--conf", type=float, default=0.25, help="score threshold (0.25)")
    p.add_argument("--batch-size", type=int, default=8, help="images per detect call (8)")
    p.add_argument("--threads", type=int, default=None,
                   help="CPU threads for inference (default: library default)")
    p.add_argument("--max-images", type=int, default=None,
                   help="at most N images per split, evenly spaced (default: all)")
    p.add_argument("--out", type=Path, default=Path("runs/evaluate_model"),
                   help="output directory (runs/evaluate_model)")
    return p


def _write_images_csv(path: Path, report: Any) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["file", "split", "scenario", "run", "n_labels", "n_detections", "tp", "fp",
                    "fn", "mean_position_error_m", "max_abs_yaw_error_deg"])
        for r in report.images:
            pos = f"{r.position_error_m.mean():.4f}" if r.tp else ""
            yaw = f"{math.degrees(float(abs(r.yaw_error_rad).max())):.3f}" if r.tp else ""
            w.writerow([r.file, r.split, r.scenario, r.run, r.n_labels, r.n_detections, r.tp,
                        r.fp, r.fn, pos, yaw])


def _summary(report: Any) -> list[str]:
    def num(v: float | None, spec: str) -> str:
        return "n/a" if v is None else format(v, spec)

    lines = []
    groups = {"overall": report.overall, **report.per_split}
    for name, m in groups.items():
        rec = ", ".join(f"@{k} m {num(v, '.3f')}" for k, v in m.recall_at_m.items())
        lines.append(
            f"{name:>9}: {m.n_images} images, {m.n_labels} labels, recall {rec}, precision "
            f"{num(m.precision, '.3f')}, position median "
            f"{num(m.position_error_m['median'], '.3f')} m (misses at the gate: "
            f"{num(m.position_error_m_ungated['median'], '.3f')} m), |dyaw| median "
            f"{num(m.yaw_error_deg['median'], '.2f')} deg, flips "
            f"{num(m.yaw_error_deg['flipped_fraction'], '.3f')}")
    for name, m in report.per_class.items():
        rec = ", ".join(f"@{k} m {num(v, '.3f')}" for k, v in m.recall_at_m.items())
        lines.append(f"{name:>9}: {m.n_labels} labels, recall {rec}, precision "
                     f"{num(m.precision, '.3f')}, position median "
                     f"{num(m.position_error_m['median'], '.3f')} m")
    if report.per_class:
        lines.append(f"   vehicle detections on pedestrians / cyclists: "
                     f"{report.vehicle_detections_on_vrus}")
    checks = report.floors()["overall"]
    verdict = "; ".join(f"{c['metric']} {num(c['value'], '.3f')} {c['op']} {c['floor']:g} "
                        f"{'ok' if c['passed'] else 'FAIL'}" for c in checks)
    lines.append(f"   floors: {verdict}")
    return lines


def run(data: Path, model: Path = Path("models/default.pt"),
        splits: list[str] | None = None, gate_m: float = 1.0, backend: str = "auto",
        device: str = "cpu", conf: float = 0.25, batch_size: int = 8,
        threads: int | None = None, max_images: int | None = None,
        out: Path = Path("runs/evaluate_model")) -> int:
    """Evaluate ``model`` on ``splits`` of ``data``; write results to ``out``; exit status."""
    from roadside_perception.detector import GroundPlaneDetector
    from roadside_perception.evaluation.detection import evaluate_detections, format_markdown
    from roadside_perception.model.weights import load_checkpoint

    splits = list(splits or ["test_in", "test_out"])
    try:
        ckpt = load_checkpoint(model)
        detector = GroundPlaneDetector(ckpt, device=device, conf_threshold=conf,
                                       backend=backend, num_threads=threads)
        report = evaluate_detections(detector, data, splits, gate_m=gate_m,
                                     batch_size=batch_size, max_images=max_images,
                                     progress=sys.stderr)
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        doc = {"model": {"path": str(model), "epoch": ckpt.epoch, "backend": detector.backend,
                         "device": device, "conf_threshold": conf, "imgsz": detector.imgsz,
                         "grid": detector.grid.to_dict()},
               "max_images_per_split": max_images, **report.to_dict()}
        (out / "detection_metrics.json").write_text(json.dumps(doc, indent=2) + "\n",
                                                    encoding="utf-8")
        title = f"Detector evaluation: {model} (epoch {ckpt.epoch})"
        (out / "detection_metrics.md").write_text(format_markdown(report, title),
                                                  encoding="utf-8")
        _write_images_csv(out / "detection_images.csv", report)
    except (RoadsideError, OSError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    for line in _summary(report):
        print(line)
    print(f"results in {out}/detection_metrics.json, .md, detection_images.csv")
    return 0


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(message)s", datefmt="%H:%M:%S")
    sys.exit(run(**vars(args)))


if __name__ == "__main__":
    main()
