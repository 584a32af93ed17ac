"""Benchmark: CPU per frame of tracking + message building, this checkout vs a git ref.

The offline evaluation and the node track every frame in one Python thread; its CPU counts
against "as fast as the model" (``bench_eval_stages.py``). This replays the bundled model's
detections of each run directory (computed once, here) through
:meth:`rp.pipeline.Perception.process_detections` with the tracker built as
``build_perception`` builds it (the run's calibration: field of view, per-detection noise),
in a subprocess per variant: this checkout and each ``--code REF`` (``git archive`` of the
package sources into a temporary directory, on ``PYTHONPATH``), interleaved over
``--repeats`` rounds. Prints core-ms per frame (``time.process_time``, median) and how every
variant's output messages compare with this checkout's: "identical" (the same JSON), "same
tracks, floats within X" (every non-float field equal, the largest float difference X), or
"DIFFERENT tracks".

Run from the repository root after ``source env.sh``::

    python benchmarks/bench_tracker_cost.py --code main /tmp/w13/s1_r5 bags/sample bags/turns
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PKGS = ("ros2_ws/src/roadside_perception", "ros2_ws/src/roadside_msgs_py")


def worker(dets_file: Path, out_file: Path, repeats: int) -> None:
    """In the variant's interpreter: replay, time, write (times, output JSON texts)."""
    from roadside_perception.calibration import load_calibration
    from roadside_perception.pipeline import Perception
    from roadside_perception.tracking import TrackerConfig, build_tracker

    data = pickle.loads(dets_file.read_bytes())
    cal = load_calibration(Path(data["calibration"]))
    frames = data["frames"]
    times: list[float] = []
    texts: list[str] = []
    for _ in range(repeats):
        tracker = build_tracker(TrackerConfig(on_time_backwards="reset"), cal, grid=data["grid"])
        p = Perception(None, tracker, site_id="bench", sensor_id="bench")  # type: ignore[arg-type]
        t0 = time.process_time()
        out = [p.process_detections(s, d) for s, d in frames]
        times.append((time.process_time() - t0) * 1e3 / len(frames))
        texts = [a.to_json() for a in out]
    out_file.write_bytes(pickle.dumps((times, texts)))


def compare(a: list[str], b: list[str]) -> str:
    """How two variants' output messages (JSON per frame) differ (module docstring)."""
    if a == b:
        return "identical"
    worst = [0.0]

    def walk(x: object, y: object) -> bool:
        if isinstance(x, dict) and isinstance(y, dict):
            return x.keys() == y.keys() and all(walk(x[k], y[k]) for k in x)
        if isinstance(x, list) and isinstance(y, list):
            return len(x) == len(y) and all(walk(u, v) for u, v in zip(x, y, strict=True))
        if isinstance(x, float) and isinstance(y, (int, float)) or \
                isinstance(y, float) and isinstance(x, int):
            worst[0] = max(worst[0], abs(float(x) - float(y)))
            return True
        return x == y

    if len(a) == len(b) and all(walk(json.loads(x), json.loads(y))
                                for x, y in zip(a, b, strict=True)):
        return f"same tracks, floats within {worst[0]:.1e}"
    return "DIFFERENT tracks"


def detections(run: Path, model: Path) -> dict:
    from roadside_perception.bag.reader import open_bag
    from roadside_perception.calibration import load_calibration
    from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic
    from roadside_perception.pipeline import build_perception

    cal = load_calibration(run / "calibration.yaml")
    p = build_perception(model, site_id="bench", sensor_id="bench", calibration=cal)
    reader = open_bag(run / "bag")
    src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"))
    frames = [(s, d) for st, ims in src.images(8, p.jpeg_min_long_side_px)
              for s, d in zip(st, p.detect(ims), strict=True)]
    return {"calibration": str(run / "calibration.yaml"), "grid": p.detector.grid,
            "frames": frames}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", type=Path, nargs="*")
    p.add_argument("--model", type=Path, default=Path("models/default.pt"))
    p.add_argument("--code", nargs="*", default=[], help="git refs to compare")
    p.add_argument("--repeats", type=int, default=3, help="rounds (each variant once a round)")
    p.add_argument("--inner", type=int, default=2, help="replays per variant and round")
    p.add_argument("--worker", nargs=2, type=Path, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        worker(a.worker[0], a.worker[1], a.inner)
        return 0
    print(f"# load average (1 min) before: {os.getloadavg()[0]:.2f}", flush=True)
    with tempfile.TemporaryDirectory(dir=REPO / "benchmarks") as tmp:  # cwd-based pausing
        envs = {"this checkout": os.environ.get("PYTHONPATH", "")}
        for ref in a.code:
            d = Path(tmp) / f"code-{ref.replace('/', '_')}"
            d.mkdir()
            subprocess.run(f"git archive {ref} {' '.join(PKGS)} | tar -x -C {d}", shell=True,
                           check=True, cwd=REPO)
            envs[ref] = os.pathsep.join([str(d / pkg) for pkg in PKGS]
                                        + [envs["this checkout"]])
        for run in a.runs:
            dets = Path(tmp) / f"{run.name}.pkl"
            dets.write_bytes(pickle.dumps(detections(run, a.model)))
            times: dict[str, list[float]] = {k: [] for k in envs}
            outputs: dict[str, list[str]] = {}
            for _ in range(a.repeats):
                for name, path in envs.items():
                    out = Path(tmp) / "out.pkl"
                    subprocess.run([sys.executable, __file__, "--worker", str(dets), str(out),
                                    "--inner", str(a.inner)], check=True, cwd=REPO,
                                   env={**os.environ, "PYTHONPATH": path})
                    t, outputs[name] = pickle.loads(out.read_bytes())
                    times[name].extend(t)
            n = len(pickle.loads(dets.read_bytes())["frames"])
            print(f"{run} ({n} frames): core-ms per frame, median of {len(times[name])} "
                  f"replays (load {os.getloadavg()[0]:.2f})")
            for name, v in times.items():
                print(f"  {name:16s} {np.median(v):7.3f}  (min {min(v):.3f})  output "
                      f"{compare(outputs[name], outputs['this checkout'])}", flush=True)
    print(f"# load average (1 min) after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
