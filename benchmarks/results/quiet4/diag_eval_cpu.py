"""Diagnostic (issue 13, quiet4): CPU per frame of the eval's pipelined model pass
(``offline._predict``) vs bare 2 x 1-thread detection on the reduced frames, with the GIL switch
interval at 5 and 1 ms. Run from the repository root after ``source env.sh``::

    /work/notes/quiet_window.sh python benchmarks/results/quiet4/diag_eval_cpu.py
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from roadside_perception.bag.reader import open_bag
from roadside_perception.calibration import load_calibration
from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic, ordered_map
from roadside_perception.evaluation.offline import EvalConfig, _build_perception, _predict

RUN = Path("/tmp/w13/s1_r5")


def source() -> FrameSource:
    r = open_bag(RUN / "bag")
    return FrameSource(r, find_topic(r, None, IMAGE_TYPES, "image"), 200)


def main() -> None:
    cal = load_calibration(RUN / "calibration.yaml")
    tmp = tempfile.mkdtemp(dir="benchmarks")
    model = Path(tmp) / "default.pt"
    shutil.copyfile("models/default.pt", model)
    cfg = EvalConfig(figures=False)
    p = _build_perception(model, cal, cfg)
    p.detect([np.zeros((240, 320, 3), np.uint8)] * 8)
    ims = [i for _, b in source().images(8, 320) for i in b]
    res: dict[str, list[tuple[float, float]]] = {}
    for _ in range(3):
        for sw in (0.005, 0.001):
            sys.setswitchinterval(sw)
            p.tracker.reset()
            c0, w0 = time.process_time(), time.perf_counter()
            _predict(source(), p, cfg, None)
            c, w = time.process_time() - c0, time.perf_counter() - w0
            res.setdefault(f"eval model pass, switch {sw * 1e3:g} ms", []).append(
                (200 / w, 1e3 * c / 200))
        sys.setswitchinterval(0.005)
        c0, w0 = time.process_time(), time.perf_counter()
        for _ in ordered_map(p.detect, (ims[i:i + 8] for i in range(0, 200, 8)), 2):
            pass
        c, w = time.process_time() - c0, time.perf_counter() - w0
        res.setdefault("bare 2x1 on reduced frames", []).append((200 / w, 1e3 * c / 200))
    print("load", os.getloadavg())
    for k, v in res.items():
        print(f"{k:40s} fps {np.median([a for a, _ in v]):7.1f}  cpu "
              f"{np.median([b for _, b in v]):6.2f} core-ms/frame   {v}")
    shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
